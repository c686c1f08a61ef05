"""TD-MPC's task-oriented latent dynamics model and its MPPI planner (Hansen et al., 2022).

The world model maps an image to a latent state z and predicts, for an action a, the
next latent state, the reward, two Q-values and (a policy prior) an action:

    z = h(o)   z' = d(z, a)   r = R(z, a)   Q1, Q2 = Q(z, a)   a = pi(z)

It is learned from sequences only through the task (latent consistency with a target
encoder, reward and TD errors): there is no decoder. ``plan`` picks an action by model
predictive path integral control: Gaussian action sequences (plus a few rolled out by
the prior) are scored by the model's predicted return, and the Gaussian is refit to the
best of them a few times.
"""

from __future__ import annotations

import torch
from torch import nn

from latentnn.agent.networks import Encoder, elu_mlp
from latentnn.config import ModemConfig, linear_schedule


def q_head(d_in: int, hidden: int) -> nn.Sequential:
    """A Q-function with LayerNorm + tanh on its first layer (TD-MPC's)."""
    return nn.Sequential(
        nn.Linear(d_in, hidden),
        nn.LayerNorm(hidden),
        nn.Tanh(),
        nn.Linear(hidden, hidden),
        nn.ELU(),
        nn.Linear(hidden, 1),
    )


def noisy(mu: torch.Tensor, std: float, clip: float = 0.3) -> torch.Tensor:
    """``mu`` plus Gaussian noise of ``std`` clipped to +-``clip``, kept in [-1, 1]. The
    bound passes gradients straight through (as MoDem's truncated normal): a hard clamp
    would stop the policy loss's gradient on every action component at a bound."""
    if std <= 0:
        return mu
    eps = (torch.randn_like(mu) * std).clamp(-clip, clip)
    x = mu + eps
    return x + (x.clamp(-1.0, 1.0) - x).detach()


class WorldModel(nn.Module):
    def __init__(
        self,
        crop_shape: tuple[int, int, int],
        action_dim: int,
        strides: tuple[int, ...],
        cfg: ModemConfig,
        used_action_dims: int | None = None,
    ) -> None:
        """``used_action_dims``: only the first this many action dims are modelled, planned
        and acted (the rest are 0 everywhere); None = all."""
        super().__init__()
        z, a, hid = cfg.latent_dim, action_dim, cfg.mlp_dim
        # our RL encoder's conv stack; z = Linear + LayerNorm (TD-MPC: Linear alone)
        self.encoder = Encoder(crop_shape, cfg.encoder_channels, strides, z, tanh=False)
        self.dynamics = elu_mlp(z + a, hid, z)
        self.reward = elu_mlp(z + a, hid, 1)
        self.pi = elu_mlp(z, hid, a)
        self.q1, self.q2 = q_head(z + a, hid), q_head(z + a, hid)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.orthogonal_(m.weight)
                nn.init.zeros_(m.bias)
        for head in (self.reward, self.q1, self.q2):  # predictions start at 0
            nn.init.zeros_(head[-1].weight)
        # travel with the weights to an async actor: updates done, env step of the last
        self.register_buffer("updates", torch.zeros((), dtype=torch.int64))
        self.register_buffer("env_step", torch.zeros((), dtype=torch.int64))
        mask = torch.zeros(a)
        mask[: a if used_action_dims is None else used_action_dims] = 1.0
        # not in the state dict: it follows from the task and the config, as the shapes do
        self.register_buffer("action_mask", mask, persistent=False)

    def next(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(z', r) for batched z [N, Z] and a [N, A]; r is [N]."""
        x = torch.cat([z, a * self.action_mask], dim=-1)
        return self.dynamics(x), self.reward(x).squeeze(-1)

    def q(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([z, a * self.action_mask], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)

    def policy(self, z: torch.Tensor, std: float = 0.0) -> torch.Tensor:
        return noisy(torch.tanh(self.pi(z)), std) * self.action_mask


def planning_horizon(cfg: ModemConfig, env_step: int) -> int:
    """1 at the start of interaction, growing linearly to ``cfg.horizon``."""
    h = linear_schedule(1, cfg.horizon, cfg.horizon_ramp_steps, env_step)
    return max(1, min(cfg.horizon, int(h)))


def std_floor(cfg: ModemConfig, env_step: int) -> float:
    """The planner's smallest std: ``std_start`` decaying linearly to ``min_std``."""
    return linear_schedule(cfg.std_start, cfg.min_std, cfg.std_decay_steps, env_step)


@torch.no_grad()
def rollout_value(
    model: WorldModel, z: torch.Tensor, actions: torch.Tensor, gamma: float, min_std: float
) -> torch.Tensor:
    """Predicted return of action sequences ``actions`` [T, N, A] from latent states
    z [N, Z]: discounted model rewards, then the smaller Q of the prior's action."""
    ret = torch.zeros(z.shape[0], device=z.device)
    disc = 1.0
    for a in actions:
        z, r = model.next(z, a)
        ret += disc * r
        disc *= gamma
    return ret + disc * torch.min(*model.q(z, model.policy(z, min_std)))


@torch.no_grad()
def plan(
    model: WorldModel,
    z0: torch.Tensor,
    cfg: ModemConfig,
    gamma: float,
    horizon: int,
    std_min: float,
    prev_mean: torch.Tensor | None = None,
    explore: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One MPPI planning call from latent state z0 [1, Z].

    Returns (action [A] in [-1, 1], mean [horizon, A] to warm-start the next step's call).
    ``prev_mean``: the last call's mean in this episode (shifted by one step here).
    ``explore``: add the elite's std as noise to the action (off when evaluating).
    """
    a_dim = model.pi[-1].out_features
    dev = z0.device
    n_pi = int(cfg.mixture_coef * cfg.num_samples)
    pi_actions = torch.empty(horizon, n_pi, a_dim, device=dev)
    z = z0.expand(n_pi, -1)
    for t in range(horizon):
        pi_actions[t] = model.policy(z, cfg.min_std)
        z, _ = model.next(z, pi_actions[t])
    mean = torch.zeros(horizon, a_dim, device=dev)
    if prev_mean is not None:
        shifted = prev_mean[1:horizon]
        mean[: len(shifted)] = shifted
    std = torch.full((horizon, a_dim), 2.0, device=dev)
    z = z0.expand(cfg.num_samples + n_pi, -1)
    for _ in range(cfg.iterations):
        noise = torch.randn(horizon, cfg.num_samples, a_dim, device=dev)
        sampled = (mean[:, None] + std[:, None] * noise).clamp(-1.0, 1.0)
        actions = torch.cat([sampled, pi_actions], dim=1)
        value = rollout_value(model, z, actions, gamma, cfg.min_std).nan_to_num(0.0)
        elite_value, elite_idx = torch.topk(value, cfg.num_elites)
        elites = actions[:, elite_idx]  # [T, E, A]
        score = torch.exp(cfg.temperature * (elite_value - elite_value.max()))
        score = score / score.sum()
        new_mean = (score[None, :, None] * elites).sum(1)
        new_std = (score[None, :, None] * (elites - new_mean[:, None]) ** 2).sum(1).sqrt()
        mean = cfg.momentum * mean + (1 - cfg.momentum) * new_mean
        std = new_std.clamp(std_min, 2.0)
    pick = torch.multinomial(score, 1).item()
    action = elites[0, pick]
    if explore:
        action = action + std[0] * torch.randn(a_dim, device=dev)
    # the model ignores the dims its task does not use (``WorldModel.action_mask``), so
    # they rank nothing; the action leaves them at 0
    return action.clamp(-1.0, 1.0) * model.action_mask, mean
