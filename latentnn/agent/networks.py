"""RL encoder, actor and twin critic (paper appendix "Neural Network Architectures")."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def conv_norm_relu(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    # GroupNorm(1, C) is LayerNorm over (C, H, W) with a per-channel affine; it
    # needs no fixed spatial size, so the same block serves every crop size.
    # Measured (batch 128, 6x112x112, fwd+bwd, bf16, channels_last): 103 ms with
    # GroupNorm vs 199 ms with a per-pixel channel LayerNorm.
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride), nn.GroupNorm(1, c_out), nn.ReLU(inplace=True)
    )


class Encoder(nn.Module):
    """uint8-valued float obs [B, 6, S, S] -> feature [B, feature_dim].

    One 3x3 conv with LayerNorm + ReLU per entry of ``strides``, then Linear +
    LayerNorm (+ tanh when ``tanh``).
    """

    def __init__(
        self,
        obs_shape: tuple[int, int, int],
        channels: int,
        strides: tuple[int, ...],
        feature_dim: int,
        tanh: bool = True,
    ) -> None:
        super().__init__()
        layers, c = [], obs_shape[0]
        for stride in strides:
            layers.append(conv_norm_relu(c, channels, stride))
            c = channels
        self.convs = nn.Sequential(*layers)
        with torch.no_grad():  # infer the flatten size with a dummy pass
            n_flat = self.convs(torch.zeros(1, *obs_shape)).numel()
        head = [nn.Linear(n_flat, feature_dim), nn.LayerNorm(feature_dim)]
        self.head = nn.Sequential(*head, nn.Tanh()) if tanh else nn.Sequential(*head)
        self.feature_dim = feature_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """obs: uint8 [B, 6, S, S] -> float [B, feature_dim]."""
        first = self.convs[0][0]
        # Fold the [0, 255] -> [-0.5, 0.5] scaling into the first conv: one
        # conversion pass instead of three, and uint8 values are exact in bf16.
        w = first.weight / 255.0
        b = first.bias - 0.5 * first.weight.sum(dim=(1, 2, 3))
        x = F.conv2d(
            obs.to(
                torch.get_autocast_dtype("cpu")
                if torch.is_autocast_enabled("cpu")
                else torch.float32
            ),
            w,
            b,
            stride=first.stride,
        )
        for i, block in enumerate(self.convs):
            x = block[1:](x) if i == 0 else block(x)
        return self.head(x.flatten(1))


def elu_mlp(d_in: int, hidden: int, d_out: int, layers: int = 2) -> nn.Sequential:
    """``layers`` hidden Linear + ELU layers of width ``hidden``, then a Linear to ``d_out``
    (the world-model baselines' MLPs: TD-MPC's have 2 hidden layers, DreamerV2's 4)."""
    mods: list[nn.Module] = []
    for i in range(layers):
        mods += [nn.Linear(d_in if i == 0 else hidden, hidden), nn.ELU()]
    return nn.Sequential(*mods, nn.Linear(hidden, d_out))


class Fp32Linear(nn.Linear):
    """A Linear that computes in fp32 even under autocast: with ``agent.mlp_bf16`` the
    hidden layers run in bf16, but Q values and the action mean / log-std keep fp32
    precision (bf16 would give |Q| ~ 30 steps of 0.125-0.25, the size of the -1 per
    step). Without autocast it is a plain Linear (same parameters, same state_dict)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):
            return F.linear(x.float(), self.weight, self.bias)


def mlp(d_in: int, hidden: int, d_out: int, layernorm: bool = False) -> nn.Sequential:
    """Two hidden ReLU layers; ``layernorm`` puts a LayerNorm before each ReLU; an fp32
    output layer (``Fp32Linear``)."""
    layers: list[nn.Module] = []
    for d in (d_in, hidden):
        layers.append(nn.Linear(d, hidden))
        if layernorm:
            layers.append(nn.LayerNorm(hidden))
        layers.append(nn.ReLU())
    return nn.Sequential(*layers, Fp32Linear(hidden, d_out))


class Actor(nn.Module):
    """Tanh-squashed Gaussian policy on encoder features."""

    def __init__(
        self, feature_dim: int, action_dim: int, hidden: int, log_std_min: float, log_std_max: float
    ) -> None:
        super().__init__()
        self.net = mlp(feature_dim, hidden, 2 * action_dim)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def forward(
        self, feat: torch.Tensor, deterministic: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """feat [B, F] -> (action [B, A] in [-1, 1], log_prob [B]) in fp32."""
        mean, log_std = self.net(feat).float().chunk(2, dim=-1)
        # tanh keeps log_std in range with a smooth gradient (SAC-AE)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (
            torch.tanh(log_std) + 1
        )
        if deterministic:
            return torch.tanh(mean), torch.zeros(mean.shape[0], device=mean.device)
        std = log_std.exp()
        noise = torch.randn_like(mean)
        pre = mean + std * noise
        action = torch.tanh(pre)
        log_prob = (
            -0.5 * noise.pow(2) - log_std - 0.5 * torch.log(torch.tensor(2 * torch.pi))
        ).sum(-1)
        # change of variables for tanh, in the numerically stable softplus form
        log_prob = log_prob - (2 * (torch.log(torch.tensor(2.0)) - pre - F.softplus(-2 * pre))).sum(
            -1
        )
        return action, log_prob


class Critic(nn.Module):
    """Twin Q heads: (feat [B, F], action [B, A]) -> (q1 [B], q2 [B])."""

    def __init__(
        self, feature_dim: int, action_dim: int, hidden: int, layernorm: bool = False
    ) -> None:
        super().__init__()
        self.q1 = mlp(feature_dim + action_dim, hidden, 1, layernorm)
        self.q2 = mlp(feature_dim + action_dim, hidden, 1, layernorm)

    def forward(
        self, feat: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([feat, action.to(feat.dtype)], dim=-1)
        return self.q1(x).squeeze(-1).float(), self.q2(x).squeeze(-1).float()
