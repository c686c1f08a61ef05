"""DreamerV2's world model (Hafner et al., 2021): a recurrent state-space model with
discrete latents, an image encoder and decoder, and reward and continue heads.

A model state is (h, z): h the GRU's deterministic state, z ``stoch_dim`` one-hot
categorical variables of ``classes`` classes each (flattened), sampled with straight-
through gradients. The prior predicts z from h alone; the posterior also sees the image
embedding. ``features(h, z)`` = [h, z] feeds every head and the actor-critic.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from latentnn.agent.networks import elu_mlp
from latentnn.config import DreamerConfig

#: hidden layers of DreamerV2's reward, continue, actor and critic MLPs
MLP_LAYERS = 4


class ConvEncoder(nn.Module):
    """uint8-valued [N, C, S, S] -> embedding [N, E]: 4x4 stride-2 convs (ELU) halving the
    image down to 4 x 4, channels depth, 2 depth, 4 depth, ... (DreamerV2's layers, padded
    so that any power-of-two size works)."""

    def __init__(self, channels: int, size: int, depth: int) -> None:
        super().__init__()
        n = int(math.log2(size // 4))
        layers, c = [], channels
        for i in range(n):
            layers += [nn.Conv2d(c, depth * 2**i, 4, 2, 1), nn.ELU()]
            c = depth * 2**i
        self.net = nn.Sequential(*layers, nn.Flatten())
        self.out_dim = c * 16

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs.float() / 255.0 - 0.5)


class ConvDecoder(nn.Module):
    """features [N, F] -> image mean [N, C, S, S] in the encoder's [-0.5, 0.5] scale."""

    def __init__(self, feat_dim: int, channels: int, size: int, depth: int) -> None:
        super().__init__()
        n = int(math.log2(size // 4))
        self.c0 = depth * 2 ** (n - 1)
        self.fc = nn.Linear(feat_dim, self.c0 * 16)
        layers: list[nn.Module] = []
        c = self.c0
        for i in reversed(range(n)):
            out = channels if i == 0 else depth * 2 ** (i - 1)
            layers.append(nn.ConvTranspose2d(c, out, 4, 2, 1))
            if i:
                layers.append(nn.ELU())
            c = out
        self.net = nn.Sequential(*layers)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        return self.net(self.fc(feat).view(-1, self.c0, 4, 4))


class RSSM(nn.Module):
    def __init__(self, embed_dim: int, action_dim: int, cfg: DreamerConfig) -> None:
        super().__init__()
        self.stoch, self.classes, self.deter = cfg.stoch_dim, cfg.classes, cfg.deter_dim
        z_dim, hid = cfg.stoch_dim * cfg.classes, cfg.hidden_dim
        self.inp = nn.Sequential(nn.Linear(z_dim + action_dim, hid), nn.ELU())
        self.gru = nn.GRUCell(hid, cfg.deter_dim)
        self.prior_net = nn.Sequential(
            nn.Linear(cfg.deter_dim, hid), nn.ELU(), nn.Linear(hid, z_dim)
        )
        self.post_net = nn.Sequential(
            nn.Linear(cfg.deter_dim + embed_dim, hid), nn.ELU(), nn.Linear(hid, z_dim)
        )
        self.feat_dim = cfg.deter_dim + z_dim

    def initial(self, n: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        return (
            torch.zeros(n, self.deter, device=device),
            torch.zeros(n, self.stoch * self.classes, device=device),
        )

    def sample(self, logits: torch.Tensor) -> torch.Tensor:
        """One-hot samples of each categorical, with straight-through gradients."""
        probs = logits.view(-1, self.stoch, self.classes).softmax(-1)
        idx = torch.multinomial(probs.view(-1, self.classes), 1).view(-1, self.stoch)
        onehot = F.one_hot(idx, self.classes).to(probs.dtype)
        return (onehot + probs - probs.detach()).flatten(1)

    def img_step(
        self, h: torch.Tensor, z: torch.Tensor, a: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Prior step: (h', z' ~ prior, prior logits) from (h, z) and action a."""
        h = self.gru(self.inp(torch.cat([z, a], -1)), h)
        logits = self.prior_net(h)
        return h, self.sample(logits), logits

    def obs_step(
        self, h: torch.Tensor, z: torch.Tensor, a: torch.Tensor, embed: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Posterior step: (h', z' ~ posterior, prior logits, posterior logits)."""
        h, _, prior = self.img_step(h, z, a)
        post = self.post_net(torch.cat([h, embed], -1))
        return h, self.sample(post), prior, post

    def kl(self, post: torch.Tensor, prior: torch.Tensor) -> torch.Tensor:
        """KL(post || prior) per row, summed over the categoricals."""
        lp = post.view(-1, self.stoch, self.classes).log_softmax(-1)
        lq = prior.view(-1, self.stoch, self.classes).log_softmax(-1)
        return (lp.exp() * (lp - lq)).sum((-1, -2))


class WorldModel(nn.Module):
    def __init__(
        self, obs_shape: tuple[int, int, int], action_dim: int, cfg: DreamerConfig
    ) -> None:
        super().__init__()
        c, size = obs_shape[0], obs_shape[1]
        self.encoder = ConvEncoder(c, size, cfg.cnn_depth)
        self.rssm = RSSM(self.encoder.out_dim, action_dim, cfg)
        f = self.rssm.feat_dim
        self.decoder = ConvDecoder(f, c, size, cfg.cnn_depth)
        self.reward = elu_mlp(f, cfg.mlp_dim, 1, MLP_LAYERS)
        self.cont = elu_mlp(f, cfg.mlp_dim, 1, MLP_LAYERS)  # logit of "the episode continues"
