"""CoDER's contrastive objective (InfoNCE with a momentum key encoder, as CURL).

Two random crops of the same observation are a positive pair; the other
observations of the batch are the negatives. The query is the online encoder's
feature of one crop, the key the momentum (slow, EMA) encoder's feature of the
other; the score of a pair is the bilinear form q^T W k. The loss is the
cross-entropy of each query's row of scores against its own key.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from latentnn.augment import random_crop


class BilinearScore(nn.Module):
    """score(q, k) = q^T W k for all pairs: [B, F] x [B, F] -> logits [B, B]."""

    def __init__(self, feature_dim: int) -> None:
        super().__init__()
        self.W = nn.Parameter(torch.eye(feature_dim) + 0.01 * torch.randn(feature_dim, feature_dim))

    def forward(self, q: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        # cross_entropy's log-softmax is stable by itself: no max subtraction needed
        return q @ self.W @ k.t()


def info_nce(
    encoder: nn.Module,
    key_encoder: nn.Module,
    score: BilinearScore,
    obs_u8: torch.Tensor,
    crop_size: int,
    memory_format: torch.memory_format = torch.contiguous_format,
) -> tuple[torch.Tensor, float]:
    """(loss, accuracy) of one InfoNCE step on uint8 ``obs_u8`` [B, 6, H, W].

    accuracy: the fraction of queries whose own key scores highest (1/B by chance).
    The key encoder gets no gradient (it follows the online one by EMA).
    """
    anchor = random_crop(obs_u8, crop_size, memory_format=memory_format)
    positive = random_crop(obs_u8, crop_size, memory_format=memory_format)
    q = encoder(anchor).float()
    with torch.no_grad():
        k = key_encoder(positive).float()
    # scores in fp32 even under bf16 autocast: logits of 10-50 would step by 0.06-0.25
    with torch.autocast(q.device.type, enabled=False):
        logits = score(q, k)
    labels = torch.arange(len(q), device=q.device)
    loss = F.cross_entropy(logits, labels)
    accuracy = (logits.argmax(dim=1) == labels).float().mean().item()
    return loss, accuracy
