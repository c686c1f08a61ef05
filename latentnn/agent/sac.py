"""Soft actor-critic on a shared conv encoder (RAD), with value clipping.

``update(batch, step)`` returns a metrics dict and never logs; ``act(obs)`` is
the only thing the acting side needs, so acting and learning can run apart.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Callable

import numpy as np
import torch

from latentnn.agent.networks import Actor, Critic, Encoder
from latentnn.augment import center_crop, random_crop
from latentnn.config import AgentConfig, strides
from latentnn.replay import Batch

# (batch) -> (reward [B], metrics); the exploration reward plugs in here
RewardHook = Callable[[Batch], tuple[torch.Tensor, dict[str, float]]]


# Rows per encoder block in a CPU update (agent.encoder_chunk = 0); blocks of 16-128
# timed in benchmarks/results/update_speed.md
CPU_ENCODER_CHUNK = 64


def identity_reward(batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
    return batch.reward, {}


def compile_encoders(modules: list[torch.nn.Module]) -> None:
    """torch.compile ``modules`` in place (their state_dict keys stay the same); with a
    note, leaves them eager where compiling is not possible here."""
    import os
    import shutil
    import sys

    if shutil.which(os.environ.get("CXX", "g++")) is None and shutil.which("c++") is None:
        print(
            "latentnn: note: agent.compile needs a C++ compiler (g++); running eager",
            file=sys.stderr,
        )
        return
    os.environ.setdefault(
        "TORCHINDUCTOR_CACHE_DIR", os.path.expanduser("~/.cache/latentnn/inductor")
    )
    # a graph the compiler fails on runs eager (torch logs why) instead of ending the run
    torch._dynamo.config.suppress_errors = True
    for m in modules:
        m.compile(dynamic=False)


@torch.no_grad()
def soft_update(net: torch.nn.Module, target: torch.nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau net, parameter by parameter (Polyak)."""
    for p, tp in zip(net.parameters(), target.parameters()):
        tp.lerp_(p, tau)


class SACAgent:
    def __init__(
        self,
        cfg: AgentConfig,
        obs_shape: tuple[int, int, int],
        action_dim: int,
        crop_size: int,
        value_bounds: tuple[float, float] | None,
        device: torch.device,
        autocast_dtype: torch.dtype | None = None,
        channels_last: bool = False,
        reward_hook: RewardHook = identity_reward,
        used_action_dims: int | None = None,
    ) -> None:
        """``value_bounds``: TD-target clip range, or None for no clipping.
        ``used_action_dims``: the actor and critic see and choose only the first this
        many of the ``action_dim`` dims (the env gets 0 in the others), and the entropy
        target is minus that count; None: all of them."""
        self.cfg = cfg
        self.action_dim = action_dim
        self.used = action_dim if used_action_dims is None else used_action_dims
        if not 1 <= self.used <= action_dim:
            raise ValueError(f"used_action_dims {used_action_dims} not in 1..{action_dim}")
        self.crop_size = crop_size
        self.value_bounds = value_bounds
        self.device = device
        self.autocast_dtype = autocast_dtype
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        self.reward_hook = reward_hook
        crop_shape = (obs_shape[0], crop_size, crop_size)
        self.encoder = Encoder(
            crop_shape,
            cfg.encoder_channels,
            strides(cfg.encoder_strides),
            cfg.feature_dim,
            cfg.feature_tanh,
        )
        self.encoder = self.encoder.to(device, memory_format=self.memory_format)
        # Without a slow target encoder, every encoder step moves the TD target
        # too; on Lift the batch-mean Q (85% failed online transitions) then reached
        # +70 by step 2000, the value of a state a few steps from success.
        self.encoder_target = (
            copy.deepcopy(self.encoder).requires_grad_(False) if cfg.target_encoder else None
        )
        if cfg.compile:
            compile_encoders([m for m in (self.encoder, self.encoder_target) if m is not None])
        self.actor = Actor(
            cfg.feature_dim, self.used, cfg.hidden_dim, cfg.log_std_min, cfg.log_std_max
        ).to(device)
        self.critic = Critic(cfg.feature_dim, self.used, cfg.hidden_dim, cfg.critic_layernorm).to(
            device
        )
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        # agent.eval_average_tau: the averaged pair that evaluations act with (once
        # there has been an update)
        self.eval_encoder = self.eval_actor = None
        self.eval_averaged = True  # deterministic acts use the pair (train.eval_average_beside)
        if cfg.eval_average_tau > 0:
            self.eval_encoder = copy.deepcopy(self.encoder).requires_grad_(False)
            self.eval_actor = copy.deepcopy(self.actor).requires_grad_(False)
        self.log_alpha = torch.tensor(
            np.log(cfg.init_temperature), device=device, requires_grad=True
        )
        self.target_entropy = -float(self.used)
        # fused Adam: 1.4 ms vs 9.8 ms (foreach) per step for 3M params on 2 cores
        fused = device.type in ("cpu", "cuda")
        self.critic_opt = torch.optim.Adam(
            [*self.encoder.parameters(), *self.critic.parameters()], lr=cfg.critic_lr, fused=fused
        )
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, fused=fused)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.temperature_lr)
        self.num_updates = 0

    #: pre-training updates before RL: (done, total); plain SAC has none (CoderAgent does)
    pretrain_progress: tuple[int, int] = (0, 0)

    def acting_modules(self) -> dict[str, torch.nn.Module]:
        """The networks an async actor needs (their weights go to it after updates)."""
        nets = {"encoder": self.encoder, "actor": self.actor}
        if self.eval_actor is not None:
            nets.update(eval_encoder=self.eval_encoder, eval_actor=self.eval_actor)
        return nets

    def begin_episode(self) -> None:
        """Called at every episode start; SAC keeps no per-episode state."""

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    def _autocast(self, heads: bool = False):
        """Autocast for the conv encoder; for the MLP heads only if ``mlp_bf16``.

        fp32 heads by default; with ``mlp_bf16`` the hidden layers run in bf16 and the
        output layers in fp32 (``networks.Fp32Linear``): a bf16 Q would have ~3
        significant digits, steps of 0.125-0.25 at |Q| ~ 30, the size of the -1 per step.
        """
        if self.autocast_dtype is None or (heads and not self.cfg.mlp_bf16):
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=self.autocast_dtype)

    def _prep(self, obs_u8: torch.Tensor) -> torch.Tensor:
        return obs_u8.contiguous(memory_format=self.memory_format)

    # ---- acting -------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """obs: uint8 [6, H, W] -> action float32 [A] in [-1, 1] (centre crop).
        ``deterministic`` (evaluation): the mean action, of the averaged networks when
        ``eval_average_tau`` > 0 (and ``eval_averaged``)."""
        encoder, actor = self.encoder, self.actor
        averaged = self.eval_averaged and self.eval_actor is not None
        if deterministic and averaged and self.num_updates > 0:
            encoder, actor = self.eval_encoder, self.eval_actor
        x = torch.as_tensor(obs, device=self.device)[None]
        x = self._prep(center_crop(x, self.crop_size))
        with self._autocast():
            feat = encoder(x).float()
        with self._autocast(heads=True):
            action, _ = actor(feat, deterministic=deterministic)
        out = np.zeros(self.action_dim, np.float32)
        out[: self.used] = action[0].float().cpu().numpy()
        return out

    # ---- learning -----------------------------------------------------------
    def td_target(
        self,
        reward: torch.Tensor,
        terminated: torch.Tensor,
        next_feat: torch.Tensor,
        discount: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """r + gamma (1 - d) (min Q'(o', a') - alpha log pi(a'|o')), clipped (VC).

        ``discount``: per-sample gamma^k of an n-step batch (r is then the k-step sum)."""
        with torch.no_grad(), self._autocast(heads=True):
            next_action, next_logp = self.actor(next_feat)
            tq1, tq2 = self.critic_target(next_feat, next_action)
        soft_v = torch.min(tq1, tq2) - self.alpha.detach() * next_logp
        gamma = self.cfg.gamma if discount is None else discount
        target = reward + gamma * (1.0 - terminated) * soft_v
        if self.value_bounds is not None:
            target = target.clamp(*self.value_bounds)
        return target

    def encoder_blocks(self, n: int) -> list[slice]:
        """Row slices in which the encoder runs during an update (``encoder_chunk``)."""
        size = self.cfg.encoder_chunk
        if size == 0:  # auto: cache-sized blocks on CPU, the whole batch on a GPU
            size = CPU_ENCODER_CHUNK if self.device.type == "cpu" else n
        return [slice(i, min(i + size, n)) for i in range(0, n, size)]

    def update(self, batch: Batch, step: int) -> dict[str, float]:
        """One SAC update on ``batch`` (random crop of o and o').

        The encoder runs on blocks of rows (``encoder_blocks``) and the critic loss is
        back-propagated block by block, its gradients summed: the same step as one
        pass over the batch, but each block's activations stay in the CPU cache.
        """
        metrics: dict[str, float] = {}
        obs = random_crop(batch.obs, self.crop_size, memory_format=self.memory_format)
        next_obs = random_crop(batch.next_obs, self.crop_size, memory_format=self.memory_format)
        reward, hook_metrics = self.reward_hook(batch)
        metrics.update(hook_metrics)
        chunks = self.encoder_blocks(obs.shape[0])

        target_encoder = self.encoder if self.encoder_target is None else self.encoder_target
        with torch.no_grad(), self._autocast():
            next_feat = torch.cat([target_encoder(next_obs[c]) for c in chunks])
        target = self.td_target(reward, batch.terminated, next_feat.float(), batch.discount)

        self.critic_opt.zero_grad(set_to_none=True)
        feats, q1s, losses = [], [], []
        for c in chunks:
            with self._autocast():
                feat = self.encoder(obs[c]).float()
            with self._autocast(heads=True):
                q1, q2 = self.critic(feat, batch.action[c, : self.used])
            # sum of squares / B per block: the blocks add up to the batch's MSE
            loss = ((q1 - target[c]).pow(2).sum() + (q2 - target[c]).pow(2).sum()) / len(target)
            loss.backward()
            losses.append(loss.detach())
            feats.append(feat.detach())
            q1s.append(q1.detach())
        self.critic_opt.step()
        feat, q = torch.cat(feats), torch.cat(q1s)
        metrics.update(
            critic_loss=torch.stack(losses).sum().item(),
            q_mean=q.mean().item(),
            target_mean=target.mean().item(),
            reward_mean=reward.mean().item(),
        )
        # Q on demo vs online transitions: online Q far above the online returns
        # is the overestimation that stalls learning from demonstrations
        for name, mask in (("q_demo", batch.is_demo), ("q_online", ~batch.is_demo)):
            if mask.any():
                metrics[name] = q[mask].mean().item()

        if self.num_updates % self.cfg.actor_update_every == 0:
            # feat is detached: the actor loss does not train the encoder (RAD / SAC-AE)
            metrics.update(self._update_actor(feat))
        if self.num_updates % self.cfg.target_update_every == 0:
            self._soft_update()
        self.num_updates += 1
        return metrics

    def _update_actor(self, feat: torch.Tensor) -> dict[str, float]:
        with self._autocast(heads=True):
            action, logp = self.actor(feat)
            q1, q2 = self.critic(feat, action)
        actor_loss = (self.alpha.detach() * logp - torch.min(q1, q2)).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        # the critic received gradients from the actor loss; they are dropped
        # by zero_grad before its next step
        alpha_loss = (self.alpha * (-logp.detach() - self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        if self.eval_actor is not None:
            # the average starts from the first actor update's networks (after any
            # pre-training of the encoder, e.g. coder's), not from the random init
            tau = 1.0 if self.num_updates == 0 else self.cfg.eval_average_tau
            soft_update(self.encoder, self.eval_encoder, tau)
            soft_update(self.actor, self.eval_actor, tau)
        return {
            "actor_loss": actor_loss.item(),
            "alpha_loss": alpha_loss.item(),
            "alpha": self.alpha.item(),
            "entropy": -logp.mean().item(),
        }

    @torch.no_grad()
    def _soft_update(self) -> None:
        pairs = [(self.critic, self.critic_target, self.cfg.critic_tau)]
        if self.encoder_target is not None:
            pairs.append((self.encoder, self.encoder_target, self.cfg.encoder_tau))
        for net, target, tau in pairs:
            soft_update(net, target, tau)

    # ---- checkpointing --------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "encoder": self.encoder.state_dict(),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "encoder_target": (
                None if self.encoder_target is None else self.encoder_target.state_dict()
            ),
            **{
                name: getattr(self, name).state_dict()
                for name in ("eval_encoder", "eval_actor")
                if getattr(self, name) is not None
            },
            "log_alpha": self.log_alpha.detach().cpu(),
            "critic_opt": self.critic_opt.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "alpha_opt": self.alpha_opt.state_dict(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("encoder", "actor", "critic", "critic_target"):
            getattr(self, name).load_state_dict(state[name])
        if self.encoder_target is not None:
            self.encoder_target.load_state_dict(state["encoder_target"])
        if self.eval_actor is not None:
            self.eval_encoder.load_state_dict(state["eval_encoder"])
            self.eval_actor.load_state_dict(state["eval_actor"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        for name in ("critic_opt", "actor_opt", "alpha_opt"):
            getattr(self, name).load_state_dict(state[name])
        self.num_updates = int(state["num_updates"])
