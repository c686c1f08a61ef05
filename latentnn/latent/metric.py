"""ADM distance and the nearest-demonstration index (paper Eqs. "distance_metric",
"eps", "dge"; DESIGN.md "ADM distance").

``d(o1, o2) = || mu(f(o1)) - mu(f(o2)) ||_2`` with mu the model encoder's mean of
the centre-cropped observation. The index holds the latents of the demo
observations, a threshold epsilon, and answers exact nearest-neighbour queries.
Call ``refresh()`` after every model update. Two definitions (``match``):

* ``paper`` (the paper's text, the default): all T_i + 1 frames o_0..o_T of every
  demo, ``epsilon = mean_{i,t} d(o_t^i, o_{t+1}^i)`` over every consecutive pair of
  every demo (squared distances if ``squared``), close iff ``d <= epsilon``.
* ``release`` (the authors' LaNE v1.0 code): the frames o_1..o_T of every demo
  (o_0 is left out), squared distances, ``epsilon = mean_i mean_{t=1}^{T_i - 1}
  d^2(o_t^i, o_{t+1}^i)`` (each demo's mean over its pairs within o_1..o_T, then
  the mean over demos), close iff ``d^2 < epsilon`` (strict).
"""

from __future__ import annotations

import numpy as np
import torch

from latentnn.demos.episode import Episode
from latentnn.latent.model import LatentModel

# Demo states per block of the distance matrix: the [B, chunk] temporary (4 MB for
# B = 128) stays near the CPU caches whatever the number of demo states; with d = 16
# the search is bound by memory traffic, not flops (benchmarks/results/explore_cost.md).
DEFAULT_CHUNK = 8192
MATCHES = ("paper", "release")


class DemoIndex:
    """Latents of all demonstration observations and exact nearest-neighbour search.

    After ``refresh()`` (or ``from_latents``):
      latents: float32 [N, d]   one row per indexed demo observation o_t^i
      demo_id: int64   [N]      i
      step:    int64   [N]      t in [0, T_i] (paper) or [1, T_i] (release)
      length:  int64   [N]      T_i of the row's demo
      epsilon: float            the threshold of ``match`` (module docstring)
    ``squared``: (paper) compare squared distances against the mean squared step
    instead of plain L2 (the default). ``match="release"`` implies squared.
    ``strict``: the bonus test is ``dist < epsilon`` (release), not ``<=``.
    """

    def __init__(
        self,
        model: LatentModel | None,
        demos: list[Episode],
        crop_size: int,
        device: str | torch.device = "cpu",
        squared: bool = False,
        chunk: int = DEFAULT_CHUNK,
        match: str = "paper",
    ) -> None:
        if match not in MATCHES:
            raise ValueError(f"match must be one of {MATCHES}, got {match!r}")
        self.model = model
        self.demos = demos
        self.crop_size = int(crop_size)
        self.device = torch.device(device)
        self.match = match
        self.release = match == "release"
        self.squared = bool(squared) or self.release
        self.strict = self.release
        # release: o_0 of every demo is not indexed (rows start at t = 1)
        self.first_step = 1 if self.release else 0
        self.chunk = int(chunk)
        self.latents = torch.zeros(0, 0)
        self.epsilon = float("nan")
        lengths = [ep.length for ep in demos]
        self._set_layout(lengths)
        if model is not None and demos:
            self.refresh()

    @classmethod
    def from_latents(
        cls,
        latents: list[torch.Tensor],
        squared: bool = False,
        chunk: int = DEFAULT_CHUNK,
        match: str = "paper",
    ) -> DemoIndex:
        """An index over given per-demo latent trajectories (each float [T_i + 1, d], the
        latents of o_0..o_T; release mode drops o_0); for tests and analysis, no model."""
        index = cls(
            None,
            [],
            crop_size=8,
            device=latents[0].device,
            squared=squared,
            chunk=chunk,
            match=match,
        )
        index._set_layout([len(z) - 1 for z in latents])
        index._set_latents(torch.cat([z[index.first_step :].float() for z in latents]))
        return index

    # ---- building -------------------------------------------------------------
    def _set_layout(self, lengths: list[int]) -> None:
        dev, first = self.device, self.first_step
        self.num_demos = len(lengths)
        counts = torch.tensor([t + 1 - first for t in lengths], dtype=torch.long)
        self.demo_id = torch.repeat_interleave(torch.arange(len(lengths)), counts).to(dev)
        steps = [torch.arange(first, t + 1) for t in lengths]
        self.step = torch.cat(steps or [torch.zeros(0)]).long().to(dev)
        self.length = torch.repeat_interleave(torch.tensor(lengths, dtype=torch.long), counts)
        self.length = self.length.to(dev)
        # row r and r + 1 are consecutive observations of one demo iff step[r] < T_i
        self._has_next = (self.step < self.length).nonzero().squeeze(-1)

    def _set_latents(self, latents: torch.Tensor) -> None:
        self.latents = latents.to(self.device, torch.float32).contiguous()
        self._sq_norms = self.latents.pow(2).sum(-1)
        # [d, N] copy, so each block of the matmul reads contiguous memory
        self._latents_t = self.latents.T.contiguous()
        r = self._has_next
        steps = (self.latents[r + 1] - self.latents[r]).pow(2).sum(-1)
        if self.release:
            self.epsilon = self._mean_of_demo_means(steps, self.demo_id[r])
            return
        if not self.squared:
            steps = steps.sqrt()
        self.epsilon = float(steps.mean()) if len(r) else float("nan")

    def _mean_of_demo_means(self, steps: torch.Tensor, demo: torch.Tensor) -> float:
        """Mean over demos of each demo's mean of ``steps`` (float64 sums). A demo without
        a pair (T_i = 1: only o_1 is indexed) has no mean and is left out of the outer one."""
        n = self.num_demos
        count = torch.bincount(demo, minlength=n).double()
        total = torch.zeros(n, dtype=torch.float64, device=steps.device)
        total.index_add_(0, demo, steps.double())
        has = count > 0
        return float((total[has] / count[has]).mean()) if bool(has.any()) else float("nan")

    @torch.no_grad()
    def refresh(self) -> None:
        """Re-encode every demo observation with the current encoder (means of the
        centre-cropped obs, batched, no grad, float32) and recompute epsilon."""
        if self.model is None:
            raise RuntimeError("this index was built from fixed latents; there is no model")
        first = self.first_step
        obs = np.concatenate([ep.obs[first:] for ep in self.demos])
        obs = torch.from_numpy(obs).to(self.device)
        # float32 even if the caller runs under autocast: distances near epsilon
        # decide the reward, and bf16 keeps only ~3 significant digits.
        with torch.autocast(self.device.type, enabled=False):
            self._set_latents(self.model.embed(obs))

    # ---- queries ----------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.latents.shape[0])

    @torch.no_grad()
    def nearest(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Exact nearest demo observation of each query.

        z: float [B, d] -> (dist float32 [B] (squared if ``squared``), t_star int64 [B]
        (the matched state's index t in its demo), T_star int64 [B] (that demo's T)).
        Uses ||a||^2 - 2 a.b + ||b||^2 blockwise for the argmin and then recomputes the
        winner's distance directly (no cancellation error).
        """
        idx = self.nearest_rows(z)
        z = z.to(self.latents)
        d2 = (z - self.latents[idx]).pow(2).sum(-1)
        dist = d2 if self.squared else d2.sqrt()
        return dist, self.step[idx], self.length[idx]

    @torch.no_grad()
    def nearest_rows(self, z: torch.Tensor) -> torch.Tensor:
        """Row of ``latents`` nearest to each query: z [B, d] -> int64 [B]."""
        if len(self) == 0:
            raise RuntimeError("the demo index is empty")
        z = z.to(self.latents)
        best_val = torch.full((z.shape[0],), float("inf"), device=z.device)
        best_idx = torch.zeros(z.shape[0], dtype=torch.long, device=z.device)
        for start in range(0, len(self), self.chunk):
            stop = start + self.chunk
            # ||b||^2 - 2 a.b; ||a||^2 is the same for every b and left out
            d2 = torch.addmm(
                self._sq_norms[None, start:stop], z, self._latents_t[:, start:stop], alpha=-2.0
            )
            val, arg = d2.min(dim=1)
            better = val < best_val
            best_val = torch.where(better, val, best_val)
            best_idx = torch.where(better, arg + start, best_idx)
        return best_idx

    def is_close(self, dist: torch.Tensor) -> torch.Tensor:
        """dist (as returned by ``nearest``) <= epsilon (< epsilon if ``strict``) -> bool [B]."""
        return dist < self.epsilon if self.strict else dist <= self.epsilon

    def distance(self, o1: torch.Tensor, o2: torch.Tensor) -> torch.Tensor:
        """ADM between uint8 obs batches with this index's model (squared if ``squared``)."""
        if self.model is None:
            raise RuntimeError("this index was built from fixed latents; there is no model")
        return distance(self.model, o1.to(self.device), o2.to(self.device), self.squared)


@torch.no_grad()
def distance(
    model: LatentModel, o1: torch.Tensor, o2: torch.Tensor, squared: bool = False
) -> torch.Tensor:
    """ADM between uint8 obs batches o1, o2 [B, 6, H, W] -> float32 [B] (centre crop,
    encoder means, float32)."""
    with torch.autocast(o1.device.type, enabled=False):
        d2 = (model.embed(o1) - model.embed(o2)).pow(2).sum(-1)
    return d2 if squared else d2.sqrt()
