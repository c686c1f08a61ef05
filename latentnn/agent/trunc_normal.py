"""A normal distribution truncated to [low, high], reparameterised: DreamerV2's actor
distribution for continuous actions (``trunc_normal``).

Samples are drawn by the inverse CDF, x = loc + scale * Phi^-1(Phi(alpha) + u Z) with
u ~ U(0, 1), alpha = (low - loc) / scale, beta = (high - loc) / scale and
Z = Phi(beta) - Phi(alpha), so gradients reach loc and scale through the sample. The
CDF arithmetic runs in float64 (loc within 1 of a bound and scale 0.1 put alpha or beta
20 std out). As DreamerV2 does, samples are kept ``clip`` inside the bounds with a
straight-through gradient. The entropy is the closed form
log(sqrt(2 pi e) scale Z) + (alpha phi(alpha) - beta phi(beta)) / (2 Z).
"""

from __future__ import annotations

import math

import torch
from torch.special import ndtr, ndtri

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def _phi(x: torch.Tensor) -> torch.Tensor:
    """Standard normal density."""
    return torch.exp(-0.5 * x * x - _LOG_SQRT_2PI)


class TruncatedNormal:
    def __init__(
        self,
        loc: torch.Tensor,
        scale: torch.Tensor,
        low: float = -1.0,
        high: float = 1.0,
        clip: float = 1e-6,
    ) -> None:
        self.loc, self.low, self.high, self.clip = loc, low, high, clip
        self._loc, self._scale = loc.double(), scale.double()
        self._alpha = (low - self._loc) / self._scale
        self._beta = (high - self._loc) / self._scale
        self._cdf_alpha = ndtr(self._alpha)
        self._z = (ndtr(self._beta) - self._cdf_alpha).clamp_min(1e-300)

    def rsample(self) -> torch.Tensor:
        u = torch.rand(self._loc.shape, dtype=torch.float64, device=self._loc.device)
        p = (self._cdf_alpha + u * self._z).clamp(1e-300, 1.0 - 1e-16)
        x = (self._loc + self._scale * ndtri(p)).to(self.loc.dtype)
        inside = x.clamp(self.low + self.clip, self.high - self.clip)
        return x + (inside - x).detach()

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """Log-density of each coordinate (not summed)."""
        t = (x.double() - self._loc) / self._scale
        out = -0.5 * t * t - _LOG_SQRT_2PI - self._scale.log() - self._z.log()
        return out.to(self.loc.dtype)

    def entropy(self) -> torch.Tensor:
        """Entropy of each coordinate (not summed)."""
        a, b, z = self._alpha, self._beta, self._z
        out = (
            0.5 * math.log(2 * math.pi * math.e)
            + self._scale.log()
            + z.log()
            + (a * _phi(a) - b * _phi(b)) / (2 * z)
        )
        return out.to(self.loc.dtype)

    def mode(self) -> torch.Tensor:
        return self.loc.clamp(self.low, self.high)
