"""``modem``: TD-MPC with demonstrations in three phases (MoDem, Hansen et al., 2023;
the paper's model-based baseline).

1. Behaviour cloning (``pretrain``): the encoder and the policy prior are fit to the
   demo actions (MSE), ``modem.bc_updates`` updates (MoDem: 2 x the demo steps).
2. Seeding: for ``modem.seed_steps`` env steps the BC prior acts (with a little noise)
   and nothing is updated; then the world model gets as many updates at once (the loop's
   ``train.update_burst``).
3. Interaction: one update per env step on sequences of ``modem.horizon`` steps with the
   demos over-sampled, their share decaying linearly (``modem.demo_*``); actions come from
   MPPI planning with the world model (``tdmpc.plan``).

The encoder sees the last ``modem.frame_stack`` frames (MoDem's 2; demo and replay
frames are stacked the same way, ``ReplayBuffer.stacked_frames``), and only the action dims
the task uses are modelled and planned (``modem.plan_used_actions``).

Departures from MoDem's release, each stated: no proprioceptive state input (our tasks
are pixel-only), no action repeat (MoDem repeats each action twice), uniform instead of
prioritised replay, our conv encoder with a
LayerNorm on z, and random crops (our augmentation) instead of random shifts. While the
world model has had no update (phase 2, or evaluation before it), acting uses the BC
prior: planning with an untrained model would be noise.
"""

from __future__ import annotations

import collections
import contextlib
import copy
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F

from latentnn.agent.pretrain import DemoSampler, Progress, pretrain_loop
from latentnn.agent.sac import soft_update
from latentnn.agent.tdmpc import WorldModel, plan, planning_horizon, std_floor
from latentnn.augment import center_crop, random_crop
from latentnn.config import ModemConfig
from latentnn.replay import SeqBatch

TARGET_EVERY = 2  # target network update every this many updates (MoDem's update_freq)
LOSS_CAP = 1e4  # per-sample loss clamp before weighting (TD-MPC's)


class ModemAgent:
    def __init__(
        self,
        cfg: ModemConfig,
        obs_shape: tuple[int, int, int],
        action_dim: int,
        crop_size: int,
        strides: tuple[int, ...],
        gamma: float,
        device: torch.device,
        autocast_dtype: torch.dtype | None = None,
        channels_last: bool = False,
        num_demo_steps: int = 0,
        used_action_dims: int | None = None,
    ) -> None:
        self.cfg, self.gamma, self.crop_size, self.device = cfg, gamma, crop_size, device
        self.autocast_dtype = autocast_dtype
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        self.frame_stack = cfg.frame_stack
        crop_shape = (obs_shape[0] * cfg.frame_stack, crop_size, crop_size)
        self.model = WorldModel(crop_shape, action_dim, strides, cfg, used_action_dims).to(device)
        self.model.encoder.to(memory_format=self.memory_format)
        self.target = copy.deepcopy(self.model).requires_grad_(False)
        fused = device.type in ("cpu", "cuda")
        pi_params = list(self.model.pi.parameters())
        pi_ids = {id(p) for p in pi_params}
        self.optim = torch.optim.Adam(
            [p for p in self.model.parameters() if id(p) not in pi_ids], lr=cfg.lr, fused=fused
        )
        self.pi_optim = torch.optim.Adam(pi_params, lr=cfg.lr, fused=fused)
        bc_params = [*self.model.encoder.parameters(), *pi_params]
        self.bc_optim = torch.optim.Adam(bc_params, lr=cfg.lr, fused=fused)
        self.bc_total = cfg.bc_updates or 2 * num_demo_steps
        self.bc_done = 0
        self.num_updates = 0
        self._prev_mean: torch.Tensor | None = None
        self._frames: collections.deque[np.ndarray] = collections.deque(maxlen=cfg.frame_stack)
        # the env step the planning schedules (horizon, std floor) follow: None = the
        # model's env_step, the step of its last update (sync mode: the acting step);
        # an async actor sets its own step, ahead of the learner's by the policy lag
        self.acting_step: int | None = None

    #: the loop samples sequences of this many steps for ``update``
    @property
    def sequence_horizon(self) -> int:
        return self.cfg.horizon

    #: sequences may start anywhere, their steps past an episode's end masked. MoDem
    #: never starts one in an episode's last H steps; its episodes are 100-500 steps,
    #: ours 40 with the goal steps at the end, which would then be seen mostly deep in
    #: the rollout (the reward head then fails to rank the fake task's goal steps).
    whole_windows = False

    @property
    def pretrain_progress(self) -> tuple[int, int]:
        return self.bc_done, self.bc_total

    def acting_modules(self) -> dict[str, torch.nn.Module]:
        """What an async actor needs to act: the whole world model (it plans)."""
        return {"model": self.model}

    def _autocast(self):
        if self.autocast_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=self.autocast_dtype)

    def _encode(self, model: WorldModel, obs_u8: torch.Tensor) -> torch.Tensor:
        with self._autocast():
            return model.encoder(obs_u8.contiguous(memory_format=self.memory_format)).float()

    def _crop(self, obs_u8: torch.Tensor) -> torch.Tensor:
        return random_crop(obs_u8, self.crop_size, memory_format=self.memory_format)

    # ---- acting -------------------------------------------------------------
    def begin_episode(self) -> None:
        """Forget the last plan (the planner warm-starts within an episode only) and the
        episode's frames."""
        self._prev_mean = None
        self._frames.clear()

    def _stack(self, obs: np.ndarray) -> np.ndarray:
        """The episode's last ``frame_stack`` frames up to ``obs``, oldest first (the first
        frame repeated at the start, as the replay's ``stacked_frames``)."""
        while len(self._frames) < self.frame_stack - 1:
            self._frames.append(obs)
        self._frames.append(obs)
        return np.concatenate(self._frames)

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """obs: uint8 [6, H, W] -> action float32 [A] in [-1, 1] (centre crop)."""
        obs = self._stack(obs)
        x = center_crop(torch.as_tensor(obs, device=self.device)[None], self.crop_size)
        z = self._encode(self.model, x)
        if int(self.model.updates) == 0:  # BC prior: phases 1-2
            a = self.model.policy(z, 0.0 if deterministic else self.cfg.min_std)[0]
        else:
            step = int(self.model.env_step) if self.acting_step is None else self.acting_step
            a, self._prev_mean = plan(
                self.model,
                z,
                self.cfg,
                self.gamma,
                planning_horizon(self.cfg, step),
                std_floor(self.cfg, step),
                self._prev_mean,
                explore=not deterministic,
            )
        return a.float().cpu().numpy()

    # ---- phase 1: behaviour cloning ---------------------------------------------
    def bc_update(self, obs_u8: torch.Tensor, action: torch.Tensor) -> dict[str, float]:
        z = self._encode(self.model, self._crop(obs_u8))
        loss = F.mse_loss(self.model.policy(z), action * self.model.action_mask)
        self.bc_optim.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.bc_optim.param_groups[0]["params"], self.cfg.grad_clip)
        self.bc_optim.step()
        return {"modem/bc_loss": loss.item()}

    def pretrain(
        self,
        sample_demos: DemoSampler,
        rng: np.random.Generator,
        progress: Progress | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> dict[str, float]:
        """Up to ``bc_total`` BC updates on demo (obs, action) batches; resumable."""
        self.bc_done, metrics = pretrain_loop(
            self.bc_update,
            sample_demos,
            self.cfg.batch_size,
            rng,
            self.bc_done,
            self.bc_total,
            progress,
            should_stop,
        )
        return metrics

    # ---- phases 2-3: the world model ----------------------------------------------
    def update(self, batch: SeqBatch, step: int) -> dict[str, float]:
        """One TD-MPC update on a batch of sequences, then the policy prior."""
        c, model = self.cfg, self.model
        horizon, b = batch.action.shape[:2]
        reward = batch.reward * c.reward_scale
        with torch.no_grad():
            nxt = self._crop(batch.obs[1:].flatten(0, 1))
            z_goal = self._encode(self.target, nxt).view(horizon, b, -1)
            # TD target: the online encoder's z', the target Q of the prior's a'
            z_next = self._encode(model, nxt).view(horizon, b, -1)
            a_next = model.policy(z_next, c.min_std)
            q_next = torch.min(*self.target.q(z_next, a_next))
            td = reward + self.gamma * (1.0 - batch.terminated) * q_next
        z = self._encode(model, self._crop(batch.obs[0]))
        zs = [z.detach()]  # the latents the prior learns from: z_0 .. z_H (TD-MPC's)
        consistency = rew_loss = value = 0.0
        for t in range(horizon):
            q1, q2 = model.q(z, batch.action[t])
            z, r_hat = model.next(z, batch.action[t])
            zs.append(z.detach())
            w = (c.rho**t) * batch.mask[t]
            consistency = consistency + w * ((z - z_goal[t]) ** 2).mean(-1).clamp(max=LOSS_CAP)
            rew_loss = rew_loss + w * ((r_hat - reward[t]) ** 2).clamp(max=LOSS_CAP)
            value = value + w * ((q1 - td[t]) ** 2 + (q2 - td[t]) ** 2).clamp(max=LOSS_CAP)
        total = (
            c.consistency_coef * consistency + c.reward_coef * rew_loss + c.value_coef * value
        ).mean() / horizon
        self.optim.zero_grad(set_to_none=True)
        total.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(
            self.optim.param_groups[0]["params"], c.grad_clip
        )
        self.optim.step()
        # z_t is a real, non-goal state when step t-1 exists and did not reach the goal
        real = batch.mask * (1.0 - batch.terminated)
        pi_loss = self._update_policy(zs, torch.cat([torch.ones_like(real[:1]), real]))
        self.num_updates += 1
        model.updates.fill_(self.num_updates)
        model.env_step.fill_(step)
        if self.num_updates % TARGET_EVERY == 0:
            soft_update(model, self.target, c.tau)
        return {
            "modem/consistency_loss": float(consistency.detach().mean()),
            "modem/reward_loss": float(rew_loss.detach().mean()),
            "modem/value_loss": float(value.detach().mean()),
            "modem/pi_loss": pi_loss,
            "modem/grad_norm": float(grad_norm),
            "modem/td_target": float(td.mean()),
            "modem/demo_share": float(batch.is_demo.float().mean()),
        }

    def _update_policy(self, zs: list[torch.Tensor], mask: torch.Tensor) -> float:
        """The prior maximises the (min) Q of its own actions along the rolled-out latents
        ``zs`` [H + 1] (``mask`` [H + 1, B]: which are real states); only its own
        parameters get gradients."""
        loss = 0.0
        for t, z in enumerate(zs):
            q = torch.min(*self.model.q(z, self.model.policy(z, self.cfg.min_std)))
            loss = loss - (self.cfg.rho**t) * (q * mask[t]).mean()
        params = self.pi_optim.param_groups[0]["params"]
        self.pi_optim.zero_grad(set_to_none=True)
        loss.backward(inputs=params)
        torch.nn.utils.clip_grad_norm_(params, self.cfg.grad_clip)
        self.pi_optim.step()
        return float(loss.detach())

    # ---- checkpointing ----------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "model": self.model.state_dict(),
            "target": self.target.state_dict(),
            "optim": self.optim.state_dict(),
            "pi_optim": self.pi_optim.state_dict(),
            "bc_optim": self.bc_optim.state_dict(),
            "bc_done": self.bc_done,
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.target.load_state_dict(state["target"])
        for name in ("optim", "pi_optim", "bc_optim"):
            getattr(self, name).load_state_dict(state[name])
        self.bc_done = int(state["bc_done"])
        self.num_updates = int(state["num_updates"])
