"""``dreamerv2``: DreamerV2 (Hafner et al., 2021), the paper's second model-based baseline.

Every ``dreamer.train_every`` env steps, one update on ``batch_size`` sequences of
``seq_len`` steps, each a window inside one episode, uniform over such windows
(``ReplayBuffer.sample_sequence_slots``; DreamerV2's DMC replay does the same for
episodes of one length; the demos are only the replay's initial content, as in the
paper's comparison):

1. World model (``rssm.WorldModel``): the RSSM filters the sequence (posterior), the
   decoder reconstructs each image, heads predict the reward and whether the episode
   continues; the KL between posterior and prior is balanced (``kl_balance``) with free
   nats.
2. Actor-critic in imagination: from every posterior state, the prior rolls the actor's
   actions out for ``imag_horizon`` steps; the actor maximises lambda-returns of the
   predicted rewards and values by back-propagating through the dynamics (DreamerV2's
   choice for continuous actions) plus an entropy bonus; the critic regresses the
   lambda-returns, which use a target critic copied every ``target_every`` updates.

The actor is DreamerV2's truncated normal on [-1, 1] (``dreamer.actor_dist``; the
tanh-squashed Gaussian of DreamerV1 is selectable). Departures from DreamerV2's release,
each stated: a plain GRU cell instead of its LayerNorm GRU, padded convs so any
power-of-two image size works, no random pre-fill (the demos fill the replay) and fp32
throughout.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from latentnn.agent.networks import elu_mlp
from latentnn.agent.rssm import MLP_LAYERS, WorldModel
from latentnn.agent.trunc_normal import TruncatedNormal
from latentnn.config import ACTOR_DISTS, DreamerConfig
from latentnn.replay import SeqBatch

MIN_STD = 0.1  # the actor's smallest std (DreamerV1/V2)
INIT_STD = 5.0  # tanh_normal: softplus(raw + log(e^5 - 1)) = 5 at raw = 0 (DreamerV1)


class Actor(nn.Module):
    """features -> a distribution over actions in [-1, 1]: ``trunc_normal`` (DreamerV2:
    mean tanh(m), std 2 sigmoid(s / 2) + 0.1, truncated to [-1, 1]) or ``tanh_normal``
    (DreamerV1: tanh of a Gaussian with mean 5 tanh(m / 5), std softplus(s + c) + 0.1,
    5 at s = 0)."""

    def __init__(
        self, feat_dim: int, action_dim: int, hidden: int, dist: str = "trunc_normal"
    ) -> None:
        super().__init__()
        if dist not in ACTOR_DISTS:
            raise ValueError(f"actor dist must be one of {ACTOR_DISTS}, got {dist!r}")
        self.dist = dist
        self.net = elu_mlp(feat_dim, hidden, 2 * action_dim, MLP_LAYERS)
        self._raw_init = float(np.log(np.exp(INIT_STD) - 1.0))

    def forward(
        self, feat: torch.Tensor, deterministic: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(action, entropy of the policy at feat; 0 when deterministic). The entropy is
        exact for trunc_normal (DreamerV2 uses the closed form), a one-sample estimate
        -log p(action) for tanh_normal (which has none)."""
        mean, raw = self.net(feat).chunk(2, -1)
        if self.dist == "trunc_normal":
            dist = TruncatedNormal(torch.tanh(mean), 2 * torch.sigmoid(raw / 2) + MIN_STD)
            if deterministic:
                return dist.mode(), torch.zeros(feat.shape[:-1], device=feat.device)
            return dist.rsample(), dist.entropy().sum(-1)
        mean = 5.0 * torch.tanh(mean / 5.0)
        if deterministic:
            return torch.tanh(mean), torch.zeros(feat.shape[:-1], device=feat.device)
        std = F.softplus(raw + self._raw_init) + MIN_STD
        gauss = torch.distributions.Normal(mean, std)
        u = gauss.rsample()
        a = torch.tanh(u)
        logp = (gauss.log_prob(u) - torch.log(1.0 - a.pow(2) + 1e-6)).sum(-1)
        return a, -logp


def lambda_returns(
    reward: torch.Tensor, value: torch.Tensor, discount: torch.Tensor, lam: float
) -> torch.Tensor:
    """reward, discount [T, N] (step t: s_t -> s_{t+1}); value [T + 1, N]. Returns the
    lambda-returns [T, N]: R_t = r_t + d_t ((1 - lam) v_{t+1} + lam R_{t+1}), R_T = v_T."""
    out, nxt = [], value[-1]
    for t in reversed(range(reward.shape[0])):
        nxt = reward[t] + discount[t] * ((1 - lam) * value[t + 1] + lam * nxt)
        out.append(nxt)
    return torch.stack(out[::-1])


class DreamerAgent:
    def __init__(
        self,
        cfg: DreamerConfig,
        obs_shape: tuple[int, int, int],
        action_dim: int,
        gamma: float,
        device: torch.device,
        used_action_dims: int | None = None,
    ) -> None:
        """``used_action_dims``: the world model and the actor see and choose only the
        first this many of the ``action_dim`` dims (the others are acted as 0); None = all."""
        self.cfg, self.gamma, self.device, self.action_dim = cfg, gamma, device, action_dim
        self.used = action_dim if used_action_dims is None else used_action_dims
        self.model = WorldModel(obs_shape, self.used, cfg).to(device)
        f = self.model.rssm.feat_dim
        self.actor = Actor(f, self.used, cfg.mlp_dim, cfg.actor_dist).to(device)
        self.critic = elu_mlp(f, cfg.mlp_dim, 1, MLP_LAYERS).to(device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)

        def adam(params, lr):
            return torch.optim.Adam(params, lr=lr, eps=1e-5)

        self.model_opt = adam(self.model.parameters(), cfg.model_lr)
        self.actor_opt = adam(self.actor.parameters(), cfg.actor_lr)
        self.critic_opt = adam(self.critic.parameters(), cfg.critic_lr)
        self.num_updates = 0
        self._state: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    #: no pre-training: the demos are replay content only
    pretrain_progress: tuple[int, int] = (0, 0)

    @property
    def sequence_horizon(self) -> int:
        return self.cfg.seq_len

    #: sequences are windows inside one episode (DreamerV2's replay): uniform starts
    #: would spend ~40% of a 32-step window on Lift's 40-step episodes on masked steps
    whole_windows = True

    def acting_modules(self) -> dict[str, nn.Module]:
        return {"model": self.model, "actor": self.actor}

    # ---- acting -------------------------------------------------------------
    def begin_episode(self) -> None:
        """A new episode starts from the zero state and a zero previous action."""
        self._state = None

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Filter the observation into the model state, then act from its features."""
        if self._state is None:
            h, z = self.model.rssm.initial(1, self.device)
            self._state = (h, z, torch.zeros(1, self.used, device=self.device))
        h, z, a_prev = self._state
        embed = self.model.encoder(torch.as_tensor(obs, device=self.device)[None])
        h, z, _, _ = self.model.rssm.obs_step(h, z, a_prev, embed)
        a, _ = self.actor(torch.cat([h, z], -1), deterministic)
        self._state = (h, z, a)
        return F.pad(a[0], (0, self.action_dim - self.used)).cpu().numpy().astype(np.float32)

    # ---- learning -----------------------------------------------------------
    def update(self, batch: SeqBatch, step: int) -> dict[str, float]:
        metrics, starts = self._update_model(batch)
        metrics.update(self._update_behaviour(*starts))
        self.num_updates += 1
        if self.num_updates % self.cfg.target_every == 0:
            self.critic_target.load_state_dict(self.critic.state_dict())
        return metrics

    def _update_model(self, batch: SeqBatch):
        c, m = self.cfg, self.model
        steps, b = batch.action.shape[:2]
        frames = batch.obs  # [T + 1, B, C, S, S]
        embed = m.encoder(frames.flatten(0, 1)).view(steps + 1, b, -1)
        # frame 0 is always real; frame t + 1 is real where step t is
        seen = torch.cat([torch.ones(1, b, device=frames.device), batch.mask])
        h, z = m.rssm.initial(b, frames.device)
        hs, zs, kl_prior, kl_post = [], [], [], []
        actions = batch.action[..., : self.used]  # the dims the model takes
        for t in range(steps + 1):
            a = torch.zeros(b, self.used, device=h.device) if t == 0 else actions[t - 1]
            h, z, prior, post = m.rssm.obs_step(h, z, a, embed[t])
            hs.append(h)
            zs.append(z)
            kl_prior.append(m.rssm.kl(post.detach(), prior))
            kl_post.append(m.rssm.kl(post, prior.detach()))
        h_all, z_all = torch.stack(hs), torch.stack(zs)
        feat = torch.cat([h_all, z_all], -1)  # [T + 1, B, F]
        n_seen, n_steps = seen.sum(), batch.mask.sum().clamp(min=1)

        recon = m.decoder(feat.flatten(0, 1)).view_as(frames)
        target = frames.float() / 255.0 - 0.5
        image = (0.5 * (recon - target).pow(2).sum((-1, -2, -3)) * seen).sum() / n_seen
        r_hat = m.reward(feat[1:]).squeeze(-1)
        # unit-variance Gaussian likelihood, as the image's: 0.5 (r_hat - r)^2
        reward_err = (r_hat - batch.reward * c.reward_scale).pow(2)
        reward = (0.5 * reward_err * batch.mask).sum() / n_steps
        cont_logit = m.cont(feat[1:]).squeeze(-1)
        cont = F.binary_cross_entropy_with_logits(
            cont_logit, 1.0 - batch.terminated, reduction="none"
        )
        cont = (cont * batch.mask).sum() / n_steps
        kp = (torch.stack(kl_prior) * seen).sum() / n_seen
        kq = (torch.stack(kl_post) * seen).sum() / n_seen
        kl = c.kl_balance * kp.clamp(min=c.kl_free) + (1 - c.kl_balance) * kq.clamp(min=c.kl_free)
        loss = image + reward + cont + c.kl_scale * kl
        self.model_opt.zero_grad(set_to_none=True)
        loss.backward()
        grad = nn.utils.clip_grad_norm_(m.parameters(), c.grad_clip)
        self.model_opt.step()
        # imagination starts from every real posterior state but goal states (nothing
        # follows a goal; with fixed-length episodes there are none)
        goal = torch.cat([torch.zeros(1, b, device=frames.device), batch.terminated])
        keep = (seen * (1 - goal)).flatten().bool()
        starts = (h_all.flatten(0, 1)[keep].detach(), z_all.flatten(0, 1)[keep].detach())
        metrics = {
            "dreamer/image_loss": float(image.detach()),
            "dreamer/reward_loss": float(reward.detach()),
            "dreamer/cont_loss": float(cont.detach()),
            "dreamer/kl": float(kp.detach()),
            "dreamer/model_grad_norm": float(grad),
        }
        return metrics, starts

    def imagine(self, h: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Roll the actor out in the prior from states (h, z) [N, .] for imag_horizon steps:
        (features [H + 1, N, F] with the starts first, the policy's entropies [H, N])."""
        feats, entropies = [torch.cat([h, z], -1)], []
        for _ in range(self.cfg.imag_horizon):
            a, entropy = self.actor(feats[-1].detach())
            h, z, _ = self.model.rssm.img_step(h, z, a)
            feats.append(torch.cat([h, z], -1))
            entropies.append(entropy)
        return torch.stack(feats), torch.stack(entropies)

    def _update_behaviour(self, h: torch.Tensor, z: torch.Tensor) -> dict[str, float]:
        c, m = self.cfg, self.model
        feat, entropy = self.imagine(h, z)
        reward = m.reward(feat[1:]).squeeze(-1)
        discount = self.gamma * torch.sigmoid(m.cont(feat[1:]).squeeze(-1))
        value = self.critic_target(feat).squeeze(-1)
        ret = lambda_returns(reward, value, discount, c.lam)
        with torch.no_grad():  # weight of step t: the chance the episode got there
            weight = torch.cumprod(torch.cat([torch.ones_like(discount[:1]), discount[:-1]]), 0)
        actor_loss = -(weight * (ret + c.entropy_scale * entropy)).mean()
        actor_params = list(self.actor.parameters())
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward(inputs=actor_params)  # through the dynamics, into the actor alone
        nn.utils.clip_grad_norm_(actor_params, c.grad_clip)
        self.actor_opt.step()
        v = self.critic(feat[:-1].detach()).squeeze(-1)
        critic_loss = 0.5 * (weight * (v - ret.detach()).pow(2)).mean()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        nn.utils.clip_grad_norm_(self.critic.parameters(), c.grad_clip)
        self.critic_opt.step()
        return {
            "dreamer/actor_loss": float(actor_loss.detach()),
            "dreamer/critic_loss": float(critic_loss.detach()),
            "dreamer/imagined_return": float(ret.detach().mean()),
            "dreamer/actor_entropy": float(entropy.detach().mean()),
        }

    # ---- checkpointing ----------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "model": self.model.state_dict(),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "model_opt": self.model_opt.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("model", "actor", "critic", "critic_target"):
            getattr(self, name).load_state_dict(state[name])
        for name in ("model_opt", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        self.num_updates = int(state["num_updates"])
