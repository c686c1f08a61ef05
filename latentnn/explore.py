"""Demonstration-guided dense reward (paper Eq. "demo_reward", DESIGN.md "ADM distance").

For a sampled transition (o, a, o', r, d):

    r_dense = r + alpha^(T_i* - t*) * r_e   if d(o', o_t*^i*) <= epsilon and o' is not a goal
    r_dense = r                             otherwise

with (i*, t*) the nearest demo observation under ADM. The reward depends on the
*current* encoder, so it is computed when the batch is sampled, never stored.

``ExploreConfig.match`` picks the definition of the match (latentnn.latent.metric):
``paper`` embeds o' with the centre crop and tests d <= epsilon; ``release`` (the
authors' LaNE v1.0 code) embeds o' with a RAD random crop, indexes o_1..o_T only and
tests d^2 < epsilon. The release crops o' with the SAC batch's own random crop;
our SAC update crops inside the agent, so here each replay slot gets one fixed
random crop per model version instead (``slot_crop_offsets``: a hash of
(seed, model version, slot)). It depends on nothing else (not on the batch, its
order or its other rows), so the per-slot cache below stays exact: a cached latent
equals re-encoding that frame with that crop under that model.

Encoding o' is the expensive part. Measured at the cpu-preset size (64 px, crop
56, batch 128, 2 shared cores, low load): encoding 128 o' takes 29-34 ms, about
as long as a whole cpu-preset SAC update (32-38 ms, bf16 + channels_last), while
the nearest-neighbour search over 1k demo states takes 0.15 ms (but ~14 ms over
100k). So the latent of o' and its nearest demo state are cached per replay slot
(keyed by ``Batch.index``) and computed lazily: a slot is recomputed only when
the model changed since it was cached (``on_model_update`` bumps a version) or
its frame changed (the ring overwrote it; detected with an exact 64-bit
fingerprint of the frame). A batch whose slots are all cached costs 0.6-0.7 ms;
over a 2500-update model phase the amortised
cost is 0.75 ms (2k transitions in the buffer) to 8.9 ms (100k) per update,
against 34 ms for sample-time encoding. Every frame is encoded at most once per
model version, and the result equals what the current encoder gives
(benchmarks/results/explore_cost.md).
"""

from __future__ import annotations

import numpy as np
import torch

from latentnn.augment import crop_at
from latentnn.config import ExploreConfig
from latentnn.latent.metric import DemoIndex
from latentnn.latent.model import LatentModel
from latentnn.replay import Batch

FINGERPRINT_SEED = 2024
_U64 = (1 << 64) - 1


def _mix64(x: np.ndarray) -> np.ndarray:
    """splitmix64 step on a uint64 array (wrapping arithmetic): a bijective, well-mixed hash."""
    with np.errstate(over="ignore"):
        x = x + np.uint64(0x9E3779B97F4A7C15)
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return x ^ (x >> np.uint64(31))


def slot_crop_offsets(
    slots: torch.Tensor, version: int, seed: int, span_h: int, span_w: int
) -> tuple[list[int], list[int]]:
    """Crop offsets (top in [0, span_h), left in [0, span_w)) of replay ``slots`` (int64
    [B]) under model ``version``: a hash of (seed, version, slot) only, so a slot keeps
    its crop for a whole model version whatever batch it is drawn in."""
    key = _mix64(np.array([seed & _U64], dtype=np.uint64))
    key = _mix64(key ^ np.uint64(int(version) & _U64))
    h = _mix64(key ^ slots.detach().cpu().numpy().astype(np.uint64))
    top = (h % np.uint64(span_h)).astype(np.int64).tolist()
    left = ((h >> np.uint64(32)) % np.uint64(span_w)).astype(np.int64).tolist()
    return top, left


def dense_reward(
    reward: torch.Tensor,
    terminated: torch.Tensor,
    dist: torch.Tensor,
    epsilon: float,
    t_star: torch.Tensor,
    T_star: torch.Tensor,
    alpha: float,
    bonus: float,
    strict: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Paper Eq. "demo_reward". All [B]; returns (r_dense float32 [B], bonus float32 [B]).

    ``strict``: the bonus test is ``dist < epsilon`` (release) instead of ``<=`` (paper).
    """
    inside = within(dist, epsilon, strict)
    # no bonus on goal steps: terminal ones, and those of fixed-length episodes, which do
    # not terminate but earn r_done > 0 (every other step earns r_live < 0)
    close = inside & (terminated == 0) & (reward <= 0)
    # Steps to go T* - t* as in the paper (t* the matched state's index in its demo, T*
    # that demo's length). The release uses the power T - t* + 1 (one extra factor
    # alpha = 0.98 everywhere); we keep the paper's T - t* in both modes.
    scale = demo_value(t_star, T_star, alpha, bonus)
    extra = torch.where(close, scale, torch.zeros_like(scale))
    return reward.to(torch.float32) + extra, extra


def within(dist: torch.Tensor, epsilon: float, strict: bool) -> torch.Tensor:
    """The match test: ``dist < epsilon`` (release, ``strict``) or ``dist <= epsilon``."""
    return dist < epsilon if strict else dist <= epsilon


def demo_value(t_star: torch.Tensor, T_star: torch.Tensor, alpha: float, bonus: float):
    """alpha^(T* - t*) r_e (float32 [B], computed in float64): the bonus of a state matched
    to demo step t* of a demo of length T*."""
    steps_to_go = (T_star - t_star).to(torch.float64)
    scale = torch.pow(torch.tensor(alpha, dtype=torch.float64), steps_to_go) * bonus
    return scale.to(torch.float32)


class FrameFingerprint:
    """Exact-arithmetic 64-bit linear hash of uint8 frames: [B, ...] -> int64 [B].

    The frame bytes are read as int64 words and summed with random odd weights;
    integer arithmetic wraps mod 2^64, so the result does not depend on batch size
    or summation order, and two different frames collide with probability ~2^-63.
    """

    def __init__(self, frame_numel: int, device: torch.device) -> None:
        self.words = frame_numel // 8 if frame_numel % 8 == 0 else 0
        n = self.words or frame_numel
        gen = torch.Generator().manual_seed(FINGERPRINT_SEED)
        w = torch.randint(-(2**62), 2**62, (n,), generator=gen, dtype=torch.int64) | 1
        self.weights = w.to(device)

    def __call__(self, frames: torch.Tensor) -> torch.Tensor:
        flat = frames.contiguous().flatten(1)
        flat = flat.view(torch.int64) if self.words else flat.to(torch.int64)
        return (flat * self.weights).sum(-1)


class SlotCache:
    """Per replay slot of o: the latent of o' and its nearest demo state, valid for
    one model version.

    latents float32 [S, d], dist float32 [S], t_star / T_star int64 [S], version
    int64 [S] (-1 = never filled), fingerprint int64 [S]; grown on demand, so it
    needs no buffer size. The nearest-neighbour result depends only on the latent
    and the demo index, which change together with the model version, so caching
    it is exact and the search runs once per slot and version.
    """

    FIELDS = ("latents", "dist", "t_star", "T_star")

    def __init__(self, latent_dim: int, device: torch.device) -> None:
        self.device = device
        self.version = 0
        self.latents = torch.zeros(0, latent_dim, device=device)
        self.dist = torch.zeros(0, device=device)
        self.t_star = torch.zeros(0, dtype=torch.long, device=device)
        self.T_star = torch.zeros(0, dtype=torch.long, device=device)
        self.slot_version = torch.zeros(0, dtype=torch.long, device=device)
        self.fingerprint = torch.zeros(0, dtype=torch.long, device=device)
        self._fp: FrameFingerprint | None = None
        self.hits = 0
        self.misses = 0

    def invalidate(self) -> None:
        """The encoder changed: every cached entry is stale (hit counters restart)."""
        self.version += 1
        self.hits = self.misses = 0

    def _grow(self, size: int) -> None:
        old = self.slot_version.shape[0]
        if size <= old:
            return
        pad = max(size, 2 * old, 1024) - old

        def grow(t: torch.Tensor, fill: float) -> torch.Tensor:
            return torch.cat([t, t.new_full((pad, *t.shape[1:]), fill)])

        for name in (*self.FIELDS, "fingerprint"):
            setattr(self, name, grow(getattr(self, name), 0))
        self.slot_version = grow(self.slot_version, -1)

    def lookup(self, slots: torch.Tensor, next_obs: torch.Tensor, compute) -> tuple:
        """(latents [B, d], dist [B], t_star [B], T_star [B]) for ``next_obs`` (uint8
        [B, 6, H, W]) of transitions at ``slots`` (int64 [B]); ``compute(obs_u8, slots)``
        returns that tuple for the stale rows only and is called on those alone. The
        result may depend on the slot (release crops) but on nothing else of the batch."""
        if self._fp is None:
            self._fp = FrameFingerprint(next_obs[0].numel(), self.device)
        slots = slots.to(self.device)
        self._grow(int(slots.max()) + 1)
        fp = self._fp(next_obs)
        fresh = (self.slot_version[slots] == self.version) & (self.fingerprint[slots] == fp)
        stale = (~fresh).nonzero().squeeze(-1)
        self.hits += int(fresh.sum())
        self.misses += int(stale.numel())
        if stale.numel():
            rows = slots[stale]
            for name, value in zip(self.FIELDS, compute(next_obs[stale], rows)):
                getattr(self, name)[rows] = value
            self.fingerprint[rows] = fp[stale]
            self.slot_version[rows] = self.version
        return tuple(getattr(self, name)[slots] for name in self.FIELDS)


class ExplorationReward:
    """Reward hook for the SAC update: ``hook(batch) -> (r_dense float32 [B], metrics)``.

    model: the latent model whose encoder defines ADM; index: the demo index built
    on it (its ``match`` must be ``cfg.match``); cache: cache o' latents per slot
    (default ``cfg.cache_latents``) or encode every o' at sample time; crop_seed:
    seeds the per-slot crops of ``match="release"``; gamma: the TD discount (potential
    shaping of 1-step rows). Call ``on_model_update()`` after each model training phase.
    """

    def __init__(
        self,
        model: LatentModel,
        index: DemoIndex,
        cfg: ExploreConfig,
        crop_size: int,
        cache: bool | None = None,
        crop_seed: int = 0,
        gamma: float = 0.99,
    ) -> None:
        if crop_size != model.crop_size:
            raise ValueError(f"crop_size {crop_size} differs from the model's {model.crop_size}")
        if getattr(index, "match", "paper") != cfg.match:
            raise ValueError(f"DemoIndex.match must match ExploreConfig.match ({cfg.match!r})")
        if cfg.match == "paper" and index.squared != cfg.squared:
            raise ValueError("DemoIndex.squared must match ExploreConfig.squared")
        self.model = model
        self.index = index
        self.cfg = cfg
        self.crop_size = int(crop_size)
        self.release = cfg.match == "release"
        self.crop_seed = int(crop_seed)
        # the model version the release crops are drawn for (``on_model_update``)
        self.model_version = 0
        self.use_cache = cfg.cache_latents if cache is None else bool(cache)
        self.cache = SlotCache(model.latent_dim, index.device)
        # shaping "potential" also needs each row's o_t: cached per slot the same way
        self.obs_cache = SlotCache(model.latent_dim, index.device)
        self.gamma = float(gamma)

    def _encode(self, obs_u8: torch.Tensor, offsets=None) -> torch.Tensor:
        # float32 regardless of an enclosing autocast: the demo latents are float32
        with torch.autocast(obs_u8.device.type, enabled=False):
            obs_u8 = obs_u8.to(self.index.device)
            if offsets is None:  # the centre crop
                return self.model.embed(obs_u8)
            return self.model.embed(obs_u8, offsets=offsets)

    def crop_offsets(self, obs_u8: torch.Tensor, slots: torch.Tensor) -> tuple[list, list]:
        """The release's query crop: each row's fixed random crop offsets (tops, lefts)
        for its slot under the current model version."""
        h, w = obs_u8.shape[-2:]
        return slot_crop_offsets(
            slots,
            self.model_version,
            self.crop_seed,
            h - self.crop_size + 1,
            w - self.crop_size + 1,
        )

    def crop(self, obs_u8: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
        """The release's query crops themselves (uint8 [B, 6, H, W] -> [B, 6, crop, crop])."""
        return crop_at(obs_u8, self.crop_size, *self.crop_offsets(obs_u8, slots))

    def _match(self, obs_u8: torch.Tensor, slots: torch.Tensor) -> tuple[torch.Tensor, ...]:
        offsets = self.crop_offsets(obs_u8, slots) if self.release else None
        z = self._encode(obs_u8, offsets)
        return (z, *self.index.nearest(z))

    @torch.no_grad()
    def match(self, batch: Batch) -> tuple[torch.Tensor, ...]:
        """For each o' of the batch, with the current encoder: (latent [B, d], ADM to the
        nearest demo state [B] (squared in release mode), its t* [B], its demo's T* [B])."""
        return self._lookup(batch.index, batch.next_obs)

    def _lookup(
        self, slots: torch.Tensor, frames: torch.Tensor, cache: SlotCache | None = None
    ) -> tuple[torch.Tensor, ...]:
        """``_match`` of ``frames`` stored at ``slots``, through ``cache`` (default the o'
        cache) when caching is on."""
        if self.use_cache:
            return (self.cache if cache is None else cache).lookup(slots, frames, self._match)
        return self._match(frames, slots)

    @torch.no_grad()
    def __call__(self, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        """r_dense [B] of the batch (``cfg.shaping``: ``paper`` or ``potential``, see
        ``_paper`` and ``_potential``) and the bonus metrics."""
        dev = batch.reward.device
        shaped = self._potential if self.cfg.shaping == "potential" else self._paper
        reward, got, extra, dist, t_star, T_star, is_demo = shaped(batch)
        metrics = {
            "explore/bonus_rate": float(got.float().mean()),
            "explore/mean_bonus": float(extra.mean()),
            "explore/epsilon": float(self.index.epsilon),
            # steps to success of the nearest demo state, over the whole batch
            "explore/mean_steps_to_goal": float((T_star - t_star).float().mean()),
            "explore/mean_distance": float(dist.mean()),  # squared in release mode
        }
        # the same rate over the batch's online / demo rows alone (left out of a batch
        # with no such row, so the loop's mean over updates only sees real rates)
        is_demo = is_demo.to(got.device)
        for name, rows in (("online", ~is_demo), ("demo", is_demo)):
            if bool(rows.any()):
                metrics[f"explore/{name}_bonus_rate"] = float(got[rows].float().mean())
        if self.use_cache:
            total = self.cache.hits + self.cache.misses
            metrics["explore/cache_hit_rate"] = self.cache.hits / max(total, 1)
        return reward.to(dev), metrics

    def _potential(self, batch: Batch) -> tuple[torch.Tensor, ...]:
        """Potential-based: r + gamma^k Phi(o_{t+k}) (1 - terminated) - Phi(o_t), Phi(o) =
        alpha^(T* - t*) r_e where o is within epsilon of its nearest demo state, else 0.
        Over any stretch of steps the added terms telescope, so an n-step row needs only
        its first and last state. "Got the bonus" (the rates) = o_{t+k} is matched."""
        w = batch.steps
        if w is None:
            slots, frames = batch.index, batch.next_obs
            gamma_k = torch.full_like(batch.reward, self.gamma)
        else:  # o_{t+k} is the next_obs of the last step the row sums (its cache key)
            last = (w.discount > 0).sum(0).clamp(min=1) - 1
            cols = torch.arange(last.numel(), device=last.device)
            slots, frames = w.index[last, cols], w.next_obs[last, cols]
            gamma_k = batch.discount
        _, dist, t_star, T_star = self._lookup(slots, frames)
        inside = within(dist, self.index.epsilon, self.index.strict)
        phi_next = torch.where(inside, self._value(t_star, T_star), 0.0)  # o_{t+k}
        _, dist_0, t_0, T_0 = self._lookup(batch.index, batch.obs, self.obs_cache)
        inside_0 = within(dist_0, self.index.epsilon, self.index.strict)
        phi_now = torch.where(inside_0, self._value(t_0, T_0), 0.0)
        term = batch.terminated.to(phi_next.device)
        extra = gamma_k.to(phi_next.device) * phi_next * (1 - term) - phi_now
        reward = batch.reward.to(extra.device) + extra
        return reward, inside, extra, dist, t_star, T_star, batch.is_demo

    def _value(self, t_star: torch.Tensor, T_star: torch.Tensor) -> torch.Tensor:
        return demo_value(t_star, T_star, self.cfg.alpha, self.cfg.bonus)

    def _paper(self, batch: Batch) -> tuple[torch.Tensor, ...]:
        """Paper Eq. "demo_reward" on o'; an n-step batch with ``steps`` gets the bonus of
        each step it sums, discounted as its rewards: sum_i gamma^i (r_{t+i} + bonus_i)."""
        w = batch.steps
        if w is None:
            slots, next_obs, is_demo = batch.index, batch.next_obs, batch.is_demo
            reward, terminated = batch.reward, batch.terminated
        else:  # every step of the window, flattened (step-major); a step past a sum's
            # end repeats its last one (a cache hit) and is weighted 0 below
            slots, next_obs = w.index.flatten(), w.next_obs.flatten(0, 1)
            reward, terminated = w.reward.flatten(), w.terminated.flatten()
            is_demo = batch.is_demo.expand_as(w.index).flatten()
        _, dist, t_star, T_star = self._lookup(slots, next_obs)
        step_reward, extra = dense_reward(
            reward.to(dist.device),
            terminated.to(dist.device),
            dist,
            self.index.epsilon,
            t_star,
            T_star,
            self.cfg.alpha,
            self.cfg.bonus,
            strict=self.index.strict,
        )
        if w is None:
            reward = step_reward
        else:
            disc = w.discount.to(extra.device)
            reward = batch.reward.to(extra.device) + (disc * extra.view_as(disc)).sum(0)
            # the figures below count the steps the sums cover, once each
            part = disc.flatten() > 0
            extra, dist, t_star, T_star = extra[part], dist[part], t_star[part], T_star[part]
            is_demo = is_demo.to(part.device)[part]
        return reward, extra != 0, extra, dist, t_star, T_star, is_demo

    def on_model_update(self, version: int | None = None) -> None:
        """Re-encode the demos (new latents and epsilon) and drop cached entries.

        version: the new model version the release crops are drawn for (e.g. the model's
        total update count, which a checkpoint keeps, so a resumed run draws the same
        crops); default: the previous version + 1."""
        self.model_version = self.model_version + 1 if version is None else int(version)
        self.index.refresh()
        self.cache.invalidate()
        self.obs_cache.invalidate()
