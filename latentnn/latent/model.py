"""E2C-style latent model: encoder E_phi, decoder D_theta, locally-linear dynamics M_psi.

Paper section "Augmentation-invariant Distance Metric" and the appendix network
listings; DESIGN.md "Latent model" fixes the loss:

    recon(o | z) + recon(o' | z'_hat) + KL(q(z|f(o)) || N(0, I))
        + lambda * KL(N(A mu + B a + c, A Sigma A^T) || q(z'|f(o')))

with f a random crop, z = mu + sigma * eps (reparameterisation), A = I + u v^T
and z'_hat = A z + B a + c. The decoder always predicts the *un-augmented* full
image, so the encoder learns to ignore where the crop was taken.

Decoder likelihood: a Gaussian on pixels scaled to [0, 1] with one standard
deviation shared by all pixels: fixed at ``cfg.decoder_std`` (NLL
``sum((x_hat - x)^2) / (2 std^2)`` per image, constant dropped), or learned when
``cfg.decoder_std <= 0`` (a trainable scalar log-std, NLL adds ``P log std``;
its optimum is std^2 = the per-pixel MSE, so small objects such as the
PointMaze ball still carry weight once the background is reconstructed).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from latentnn.augment import center_offsets, crop_at, random_offsets
from latentnn.config import LOG_STD_MAX, LOG_STD_MIN, LatentConfig, strides

# |det A| = |1 + v.u| is floored here so a (rare) near-singular A cannot make the
# dynamics KL infinite; the floor is far below any value seen in training.
DET_FLOOR = 1e-6


# ---- closed-form Gaussian KLs ---------------------------------------------
def kl_std_normal(mu: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, diag(exp(log_std)^2)) || N(0, I)), summed over the last dim -> [B]."""
    return 0.5 * (mu.pow(2) + torch.exp(2 * log_std) - 1.0 - 2 * log_std).sum(-1)


def kl_diag(
    mu1: torch.Tensor, log_std1: torch.Tensor, mu2: torch.Tensor, log_std2: torch.Tensor
) -> torch.Tensor:
    """KL(N(mu1, diag s1^2) || N(mu2, diag s2^2)) for [B, d] inputs -> [B]."""
    var_ratio = torch.exp(2 * (log_std1 - log_std2))
    maha = (mu2 - mu1).pow(2) * torch.exp(-2 * log_std2)
    return 0.5 * (var_ratio + maha - 1.0 - 2 * (log_std1 - log_std2)).sum(-1)


def kl_full_diag(
    mean1: torch.Tensor, cov1: torch.Tensor, mu2: torch.Tensor, log_std2: torch.Tensor
) -> torch.Tensor:
    """KL(N(mean1, cov1) || N(mu2, diag s2^2)) for any SPD cov1 [B, d, d] -> [B].

    General reference (log det via Cholesky); the model uses the O(d) low-rank
    form ``kl_lowrank_diag`` below, which this function checks in the tests.
    """
    d = mean1.shape[-1]
    inv_var2 = torch.exp(-2 * log_std2)
    trace = (torch.diagonal(cov1, dim1=-2, dim2=-1) * inv_var2).sum(-1)
    maha = ((mu2 - mean1).pow(2) * inv_var2).sum(-1)
    chol = torch.linalg.cholesky(cov1)
    logdet1 = 2 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    logdet2 = 2 * log_std2.sum(-1)
    return 0.5 * (trace + maha - d + logdet2 - logdet1)


def kl_lowrank_diag(
    mean1: torch.Tensor,
    log_std1: torch.Tensor,
    u: torch.Tensor,
    v: torch.Tensor,
    mu2: torch.Tensor,
    log_std2: torch.Tensor,
) -> torch.Tensor:
    """KL(N(mean1, A Sigma A^T) || N(mu2, diag s2^2)), A = I + u v^T, Sigma = diag s1^2.

    All inputs [B, d] -> [B]. Closed form in O(d), no d x d matrix:
      diag(A Sigma A^T)_i = s1_i^2 + 2 u_i v_i s1_i^2 + u_i^2 sum_j v_j^2 s1_j^2
      log det(A Sigma A^T) = 2 log|1 + v.u| + 2 sum_i log s1_i   (matrix determinant lemma)
    """
    d = mean1.shape[-1]
    var1 = torch.exp(2 * log_std1)
    inv_var2 = torch.exp(-2 * log_std2)
    vsv = (v.pow(2) * var1).sum(-1, keepdim=True)  # [B, 1]
    diag_cov1 = var1 + 2 * u * v * var1 + u.pow(2) * vsv
    trace = (diag_cov1 * inv_var2).sum(-1)
    maha = ((mu2 - mean1).pow(2) * inv_var2).sum(-1)
    det_a = 1.0 + (u * v).sum(-1)
    logdet1 = 2 * torch.log(det_a.abs().clamp_min(DET_FLOOR)) + 2 * log_std1.sum(-1)
    logdet2 = 2 * log_std2.sum(-1)
    return 0.5 * (trace + maha - d + logdet2 - logdet1)


def kl_lowrank_noise_diag(
    mean1: torch.Tensor,
    log_std1: torch.Tensor,
    u: torch.Tensor,
    v: torch.Tensor,
    noise: float,
    mu2: torch.Tensor,
    log_std2: torch.Tensor,
) -> torch.Tensor:
    """KL(N(mean1, A Sigma A^T + noise I) || N(mu2, diag s2^2)), the release's predicted
    covariance. [B, d] inputs -> [B]; forms the d x d covariance (d = 16: cheap) and
    takes its log det by Cholesky, which the added ``noise I`` keeps well conditioned."""
    cov = predicted_cov(u, v, log_std1)
    cov = cov + noise * torch.eye(cov.shape[-1], dtype=cov.dtype, device=cov.device)
    return kl_full_diag(mean1, cov, mu2, log_std2)


class _SquaredError(torch.autograd.Function):
    """sum((pred - scale * target)^2) per sample [B] with one saved difference: forward
    is a subtraction and a dot product, backward one multiply (autograd's pow and sum
    take two more passes over the image and two more image-sized allocations)."""

    @staticmethod
    def forward(ctx, pred: torch.Tensor, target: torch.Tensor, scale: float) -> torch.Tensor:
        diff = torch.sub(pred, target, alpha=scale)
        ctx.save_for_backward(diff)
        ctx.scale = scale
        b = diff.shape[0]
        if diff.dim() == 4 and not diff.is_contiguous():  # channels_last: a view as NHWC
            flat = diff.permute(0, 2, 3, 1).reshape(b, -1)
        else:
            flat = diff.reshape(b, -1)
        return torch.linalg.vecdot(flat, flat)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        (diff,) = ctx.saved_tensors
        g = diff * (2 * grad).view(-1, *[1] * (diff.dim() - 1))
        g_target = -ctx.scale * g if ctx.needs_input_grad[1] else None
        return g, g_target, None


def squared_error(pred: torch.Tensor, target: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """Per-sample sum of squared errors of float ``pred`` [B, ...] against ``scale *
    target`` (any dtype, e.g. uint8 frames with scale 1/255) -> [B]; see ``_SquaredError``."""
    return _SquaredError.apply(pred, target, scale)


def transition_matrix(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """A = I + u v^T: u, v [B, d] -> [B, d, d] (for tests and analysis; the loss never
    materialises A)."""
    eye = torch.eye(u.shape[-1], dtype=u.dtype, device=u.device)
    return eye + u.unsqueeze(-1) * v.unsqueeze(-2)


def predicted_cov(u: torch.Tensor, v: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """Sigma' = A diag(exp(log_std)^2) A^T -> [B, d, d]."""
    a = transition_matrix(u, v)
    return a @ torch.diag_embed(torch.exp(2 * log_std)) @ a.transpose(-1, -2)


def apply_transition(
    z: torch.Tensor, u: torch.Tensor, v: torch.Tensor, b: torch.Tensor, c: torch.Tensor, a
) -> torch.Tensor:
    """A z + B a + c with A = I + u v^T, without forming A.

    z, u, v, c: [N, d]; b: [N, d, action_dim]; a: [N, action_dim] -> [N, d].
    """
    return z + u * (v * z).sum(-1, keepdim=True) + (b @ a.unsqueeze(-1)).squeeze(-1) + c


# ---- networks -----------------------------------------------------------------
# Nearest x2 upsampling then a 3x3 conv (padding 1) is a transposed conv of the
# low-resolution map (kernel 4, stride 2, padding 1). Along one axis, output 2i reads
# upsampled rows 2i-1, 2i, 2i+1 = source rows i-1, i, i with conv taps W0, W1, W2, and
# output 2i+1 reads source rows i, i, i+1: so source row i reaches output 2i with W1+W2,
# 2i+1 with W0+W1, 2i-1 with W2 (tap 0 of the transposed kernel) and 2i+2 with W0.
# Row k of _TRANSPOSED_TAPS says which 3x3 taps add up to tap k of the 4x4 kernel.
_TRANSPOSED_TAPS = torch.tensor(
    [[0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0]]
)


def upsample_conv(x: torch.Tensor, conv: nn.Conv2d) -> torch.Tensor:
    """``conv(interpolate(x, scale_factor=2, mode="nearest"))`` for a 3x3, padding-1
    ``conv``, computed as one transposed conv of ``x`` (kernel 4x4, stride 2).

    The same function and gradients (to float rounding; ``conv`` keeps its parameters, so
    checkpoints are unchanged), without building the upsampled map: each output pixel
    reads 2 x 2 source pixels instead of 3 x 3 upsampled ones (4/9 of the multiply-adds).
    Per layer, fwd + bwd, 1.1-1.6x faster than the upsampling + conv at the cpu preset's
    sizes and 2.1x at the paper's 128-channel ones; a whole cpu-preset latent-model update
    1.19x (benchmarks/results/decoder_upsample_2026-12-22.md).
    """
    if conv.kernel_size != (3, 3) or conv.padding != (1, 1) or conv.stride != (1, 1):
        raise ValueError("upsample_conv needs a 3x3 conv with stride 1 and padding 1")
    taps = _TRANSPOSED_TAPS.to(conv.weight)
    kernel = torch.einsum("kd,oide,le->iokl", taps, conv.weight, taps)  # [C_in, C_out, 4, 4]
    if x.is_contiguous(memory_format=torch.channels_last) and not x.is_contiguous():
        kernel = kernel.contiguous(memory_format=torch.channels_last)
    return F.conv_transpose2d(x, kernel, conv.bias, stride=2, padding=1)


def _conv_block(c_in: int, c_out: int, stride: int) -> list[nn.Module]:
    # GroupNorm(1, C) is LayerNorm over (C, H, W) per image with a per-channel
    # affine: the appendix's "LayerNorm(Conv2D)", independent of the crop size
    # and fast in channels_last.
    return [nn.Conv2d(c_in, c_out, 3, stride=stride), nn.GroupNorm(1, c_out), nn.ReLU()]


class Encoder(nn.Module):
    """E_phi: float [B, 6, S, S] in [0, 1] -> (mu, log_std), each float [B, latent_dim]."""

    def __init__(self, in_channels: int, crop_size: int, cfg: LatentConfig) -> None:
        super().__init__()
        ch = cfg.encoder_channels
        s1, s2, s3 = strides(cfg.encoder_strides)
        self.convs = nn.Sequential(
            *_conv_block(in_channels, ch, s1), *_conv_block(ch, ch, s2), *_conv_block(ch, ch, s3)
        )
        with torch.no_grad():  # infer the flatten size instead of hard-coding it
            flat = self.convs(torch.zeros(1, in_channels, crop_size, crop_size)).numel()
        h = cfg.encoder_hidden
        # LayerNorm after the wide first Linear (fan-in 32 x 23 x 23 at crop 56): at
        # the paper's lr 4e-3, Adam moves its pre-activations by tens per step and
        # every ReLU unit died within 15 updates (z constant for all images); with
        # the norm about half the units stay active whatever the shift.
        first = [nn.Linear(flat, h)] + ([nn.LayerNorm(h)] if cfg.encoder_layernorm else [])
        self.mlp = nn.Sequential(
            *first,
            nn.ReLU(),
            nn.Linear(h, h),
            nn.ReLU(),
            nn.Linear(h, 2 * cfg.latent_dim),
        )
        if cfg.posterior_init_std > 0:
            with torch.no_grad():  # the second half of the last Linear's outputs is log_std
                self.mlp[-1].bias[cfg.latent_dim :].fill_(math.log(cfg.posterior_init_std))
        # BN-VAE (Zhu et al. 2020, arXiv:2004.12585): the posterior means pass a
        # BatchNorm without affine terms, times a fixed scale gamma, so over a batch every
        # latent dimension has mean 0 and std gamma: the prior KL is at least
        # d gamma^2 / 2 and the means must vary from image to image (no collapse). At
        # embedding time the running statistics are used (LatentModel.embed).
        self.mean_scale = float(cfg.mean_batchnorm)
        self.mean_bn = (
            nn.BatchNorm1d(cfg.latent_dim, affine=False) if cfg.mean_batchnorm > 0 else None
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.mlp(self.convs(x).flatten(1))
        mu, log_std = out.chunk(2, dim=-1)
        if self.mean_bn is not None:
            mu = self.mean_scale * self.mean_bn(mu.float())
        return mu, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)


class Decoder(nn.Module):
    """D_theta: float [B, latent_dim] -> float [B, 6, H, W] (mean image, [0, 1] scale).

    MLP to ``decoder_channels x H/8 x W/8``, then 3 x (nearest upsample x2 + conv3x3)
    with ReLU between, each computed by ``upsample_conv``; the last conv outputs the 6
    image channels.
    """

    def __init__(self, out_shape: tuple[int, int, int], cfg: LatentConfig) -> None:
        super().__init__()
        c_out, h, w = out_shape
        if h % 8 or w % 8:
            raise ValueError(f"decoder needs H and W divisible by 8, got {h}x{w}")
        ch, hid = cfg.decoder_channels, cfg.decoder_hidden
        self.base_shape = (ch, h // 8, w // 8)
        self.mlp = nn.Sequential(
            nn.Linear(cfg.latent_dim, hid),
            nn.ReLU(),
            nn.Linear(hid, hid),
            nn.ReLU(),
            nn.Linear(hid, math.prod(self.base_shape)),
            nn.ReLU(),
        )
        self.conv1 = nn.Conv2d(ch, ch, 3, padding=1)
        self.conv2 = nn.Conv2d(ch, ch, 3, padding=1)
        self.conv3 = nn.Conv2d(ch, c_out, 3, padding=1)
        self.channels_last = False

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        x = self.mlp(z).view(-1, *self.base_shape)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        x = F.relu(upsample_conv(x, self.conv1))
        x = F.relu(upsample_conv(x, self.conv2))
        return upsample_conv(x, self.conv3)


class BroadcastDecoder(nn.Module):
    """Spatial-broadcast decoder (Watters et al. 2019, arXiv:1901.07017): float [B, d] ->
    float [B, C, H, W].

    z is tiled over an H/4 x W/4 grid with two coordinate channels (x, y in [-1, 1])
    appended, then 2 x conv3x3 (stride 1), then 2 x (nearest upsample x2 + conv3x3), ReLU
    between; the last conv outputs the image channels. Where an object is becomes a
    function of z and the coordinates a conv can read off directly, instead of a pattern
    an MLP must learn to lay out; this is the fix its authors give for VAEs that do not
    encode the position of small objects.
    """

    def __init__(self, out_shape: tuple[int, int, int], cfg: LatentConfig) -> None:
        super().__init__()
        c_out, h, w = out_shape
        if h % 8 or w % 8:
            raise ValueError(f"decoder needs H and W divisible by 8, got {h}x{w}")
        ch = cfg.decoder_channels
        self.base_hw = (h // 4, w // 4)
        ys = torch.linspace(-1, 1, h // 4).view(1, 1, -1, 1).expand(1, 1, h // 4, w // 4)
        xs = torch.linspace(-1, 1, w // 4).view(1, 1, 1, -1).expand(1, 1, h // 4, w // 4)
        self.register_buffer("coords", torch.cat([xs, ys], 1), persistent=False)
        self.conv0 = nn.Conv2d(cfg.latent_dim + 2, ch, 3, padding=1)
        self.conv1 = nn.Conv2d(ch, ch, 3, padding=1)
        self.conv2 = nn.Conv2d(ch, ch, 3, padding=1)
        self.conv3 = nn.Conv2d(ch, c_out, 3, padding=1)
        self.channels_last = False

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        b = z.shape[0]
        tiled = z.view(b, -1, 1, 1).expand(b, z.shape[1], *self.base_hw)
        x = torch.cat([tiled, self.coords.to(z.dtype).expand(b, -1, -1, -1)], 1)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        x = F.relu(self.conv1(F.relu(self.conv0(x))))
        x = F.relu(upsample_conv(x, self.conv2))
        return upsample_conv(x, self.conv3)


class Dynamics(nn.Module):
    """M_psi: z [B, d] -> (u [B, d], v [B, d], B [B, d, action_dim], c [B, d])."""

    def __init__(self, latent_dim: int, action_dim: int, hidden: int) -> None:
        super().__init__()
        self.d, self.k = latent_dim, action_dim
        out = latent_dim * (3 + action_dim)
        self.mlp = nn.Sequential(
            nn.Linear(latent_dim, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, out),
        )
        # Start near A = I, B = 0, c = 0 (identity dynamics) so the first updates are
        # stable; small, not zero, so u and v do not sit at the u = v = 0 saddle.
        last = self.mlp[-1]
        with torch.no_grad():
            last.weight.mul_(0.1)
            last.bias.zero_()

    def forward(self, z: torch.Tensor):
        out = self.mlp(z)
        d, k = self.d, self.k
        u, v, c = out[:, :d], out[:, d : 2 * d], out[:, 2 * d : 3 * d]
        b = out[:, 3 * d :].reshape(-1, d, k)
        return u, v, b, c


DECODERS = {"upsample": Decoder, "broadcast": BroadcastDecoder}


class LatentModel(nn.Module):
    """Encoder + decoder + locally-linear dynamics, trained on (o, a, o') transitions.

    obs_shape: (6, H, W) of the full uint8 observation; the encoder sees
    ``crop_size x crop_size`` crops, the decoder predicts the full H x W image.
    """

    def __init__(
        self,
        cfg: LatentConfig,
        obs_shape: tuple[int, int, int] = (6, 128, 128),
        crop_size: int = 112,
        action_dim: int = 7,
    ) -> None:
        super().__init__()
        c, h, w = obs_shape
        if not 8 <= crop_size <= min(h, w):
            raise ValueError(f"crop_size {crop_size} must be in [8, {min(h, w)}]")
        self.cfg = cfg
        self.obs_shape = tuple(obs_shape)
        self.crop_size = int(crop_size)
        self.action_dim = int(action_dim)
        self.latent_dim = cfg.latent_dim
        self.encoder = Encoder(c, crop_size, cfg)
        if cfg.decoder not in DECODERS:
            raise ValueError(
                f"latent.decoder must be one of {sorted(DECODERS)}, got {cfg.decoder!r}"
            )
        self.decoder = DECODERS[cfg.decoder](self.obs_shape, cfg)
        self.dynamics = Dynamics(cfg.latent_dim, action_dim, cfg.dynamics_hidden)
        self.channels_last = False
        # learned decoder log-std (a scalar) when decoder_std <= 0, else fixed
        self.learn_std = cfg.decoder_std <= 0
        init = 0.0 if self.learn_std else math.log(cfg.decoder_std)
        self.decoder_log_std = nn.Parameter(torch.tensor(init), requires_grad=self.learn_std)
        # mean training image [C, H, W] in [0, 1] (``set_image_mean``; zeros until then):
        # with cfg.mean_image the encoder sees, and the decoder predicts, differences from it
        self.register_buffer("image_mean", torch.zeros(self.obs_shape))

    def set_channels_last(self, enabled: bool = True) -> LatentModel:
        """Use the channels_last memory format for the convs (faster with oneDNN on CPU)."""
        self.channels_last = self.decoder.channels_last = bool(enabled)
        fmt = torch.channels_last if enabled else torch.contiguous_format
        return self.to(memory_format=fmt)

    @torch.no_grad()
    def set_image_mean(self, obs_u8: torch.Tensor) -> None:
        """Set the mean image to that of uint8 frames [N, C, H, W]. On PointMaze it is
        the maze itself: with ``cfg.mean_image`` the encoder's input is then the ball
        alone (a randomly initialised encoder's means already vary with it, instead of
        by ~1e-3 around the static maze), and from the first update the reconstruction
        error is about the ball instead of the background."""
        self.image_mean.copy_(obs_u8.float().mean(0).div_(255.0).to(self.image_mean))

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Decoder mean image float [B, C, H, W] ([0, 1] scale) of latents z [B, d]."""
        out = self.decoder(z)
        return out + self.image_mean if self.cfg.mean_image else out

    def encoder_input(self, obs_u8: torch.Tensor, top: list[int], left: list[int]) -> torch.Tensor:
        """The encoder's input: uint8 obs [B, C, H, W] cropped at the given offsets to
        float [B, C, S, S] in [0, 1], less the mean image's same crop if ``mean_image``."""
        x = crop_at(obs_u8, self.crop_size, top, left).float().div_(255.0)
        if self.cfg.mean_image:
            mean = self.image_mean.expand(x.shape[0], *self.image_mean.shape)
            x = x - crop_at(mean, self.crop_size, top, left)
        return x

    # ---- encoding -------------------------------------------------------------
    def encode(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs: float [B, 6, S, S] in [0, 1] (already cropped) -> (mu, log_std), float32
        [B, latent_dim] even under autocast."""
        if self.channels_last:
            obs = obs.contiguous(memory_format=torch.channels_last)
        mu, log_std = self.encoder(obs)
        return mu.float(), log_std.float()

    @torch.no_grad()
    def embed(
        self,
        obs_u8: torch.Tensor,
        batch_size: int = 512,
        offsets: tuple[list[int], list[int]] | None = None,
    ) -> torch.Tensor:
        """ADM embedding: encoder means of uint8 obs [N, 6, H, W], centre-cropped (or
        cropped at ``offsets`` = (tops, lefts), one per image) -> float32 [N, latent_dim],
        in chunks of ``batch_size``, no grad (DESIGN.md "ADM distance")."""
        out = []
        n, _, h, w = obs_u8.shape
        top, left = offsets or center_offsets(n, h, w, self.crop_size)
        # eval mode: a mean BatchNorm uses its running statistics, so an embedding
        # depends on its image alone, never on the rest of the batch
        was_training = self.training
        self.eval()
        for start in range(0, n, batch_size):
            stop = start + batch_size
            x = self.encoder_input(obs_u8[start:stop], top[start:stop], left[start:stop])
            out.append(self.encode(x)[0])
        self.train(was_training)
        if not out:
            return torch.zeros(0, self.latent_dim, device=obs_u8.device)
        return torch.cat(out)

    # ---- training loss ----------------------------------------------------------
    def pixel_weights(self, target: torch.Tensor) -> torch.Tensor | None:
        """``cfg.fg_weight``'s per-pixel weights [B, C, H, W] for target images [B, C, H, W]
        in [0, 1]: 1 + K x |target - mean image| summed over each camera's 3 colour
        channels (the same weight on the 3); None when the weighting is off."""
        k = self.cfg.fg_weight
        if k <= 0:
            return None
        b, c, h, w = target.shape
        group = 3 if c % 3 == 0 else 1
        dev = (target - self.image_mean).abs().view(b, c // group, group, h, w).sum(2, True)
        return (1 + k * dev).expand(-1, -1, group, -1, -1).reshape(b, c, h, w)

    def _recon_nll(
        self, pred: torch.Tensor, target: torch.Tensor, scale: float = 1.0
    ) -> tuple[torch.Tensor, float]:
        """(Gaussian NLL (0.5 log 2 pi dropped) summed per image [B], mean squared error
        per pixel over the batch) of ``pred`` against ``scale * target`` (e.g. uint8
        frames with scale 1/255: never converted to a float image of their own). With
        ``cfg.fg_weight`` the NLL's squared errors are weighted (``pixel_weights``); the
        MSE is not. ``target`` is put in the decoder output's memory format (channels_last
        when the model is), so the elementwise passes read both operands in order."""
        log_std = self.decoder_log_std
        pred = pred.float()
        if self.channels_last:
            target = target.contiguous(memory_format=torch.channels_last)
        if self.cfg.fg_weight > 0:
            err = torch.sub(pred, target, alpha=scale).pow(2)
            dims = tuple(range(1, err.dim()))
            sq = err.sum(dims)
            weighted = (self.pixel_weights(target.float() * scale) * err).sum(dims)
        else:
            sq = weighted = squared_error(pred, target, scale)
        nll = 0.5 * torch.exp(-2 * log_std) * weighted
        if self.learn_std:
            nll = nll + target[0].numel() * log_std
        return nll, float(sq.detach().mean()) / target[0].numel()

    def loss(
        self,
        obs_u8: torch.Tensor,
        action: torch.Tensor,
        next_obs_u8: torch.Tensor,
        generator: torch.Generator | None = None,
        kl_weight: float = 1.0,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Negative ELBO + lambda * dynamics KL, averaged over the batch.

        obs_u8, next_obs_u8: uint8 [B, 6, H, W]; action: float32 [B, action_dim].
        ``generator`` (CPU) fixes the crops and the reparameterisation noise, so
        held-out losses are comparable between evaluations. ``kl_weight`` scales the
        prior KL term and the sampling noise (a warm-up; the trainer sets it from
        ``cfg.kl_warmup``).
        Returns (scalar loss, metrics with float values).
        """
        cfg = self.cfg
        use_dyn = cfg.dynamics_weight > 0 or cfg.next_recon_weight > 0
        # random crop f(.) on the encoder inputs only; targets are the full images
        b, _, h, w = obs_u8.shape
        x = self.encoder_input(obs_u8, *random_offsets(b, h, w, self.crop_size, generator))
        mu, log_std = self.encode(x)
        eps = torch.randn(mu.shape, generator=generator, device="cpu").to(mu.device)
        # during a KL warm-up the sampling noise is scaled like the KL: at weight 0 the
        # model is a deterministic autoencoder, so the decoder cannot learn to ignore z as
        # noise before the encoder has learned to put information into it
        z = mu + kl_weight * torch.exp(log_std) * eps

        recon, recon_mse = self._recon_nll(self.decode(z), obs_u8, 1 / 255)
        kl = kl_std_normal(mu, log_std)
        # free nats: a prior KL below cfg.kl_free_nats per image costs nothing, so the
        # encoder may spend that much information on small objects (the PointMaze ball)
        # without the KL pulling it back to the prior (posterior collapse)
        kl_term = kl.clamp_min(cfg.kl_free_nats) if cfg.kl_free_nats > 0 else kl
        total = recon + kl_weight * kl_term
        metrics = {"recon_mse": recon_mse}
        if use_dyn:
            x2 = self.encoder_input(
                next_obs_u8, *random_offsets(b, h, w, self.crop_size, generator)
            )
            mu2, log_std2 = self.encode(x2)
            u, v, b, c = (t.float() for t in self.dynamics(z))
            action = action.float()
            z_next = apply_transition(z, u, v, b, c, action)  # z'_hat = A z + B a + c
            mean_next = apply_transition(mu, u, v, b, c, action)  # A mu + B a + c
            next_recon, metrics["next_mse"] = self._recon_nll(
                self.decode(z_next), next_obs_u8, 1 / 255
            )
            if cfg.cov_noise > 0:
                dyn_kl = kl_lowrank_noise_diag(
                    mean_next, log_std, u, v, cfg.cov_noise, mu2, log_std2
                )
            else:
                dyn_kl = kl_lowrank_diag(mean_next, log_std, u, v, mu2, log_std2)
            total = total + cfg.next_recon_weight * next_recon + cfg.dynamics_weight * dyn_kl
            metrics["next_recon_loss"] = next_recon.mean().item()
            metrics["dynamics_kl"] = dyn_kl.mean().item()
        loss = total.mean()
        metrics.update(loss=loss.item(), recon_loss=recon.mean().item(), kl_loss=kl.mean().item())
        # the release's stopping statistic 0.5 MSE(o) + 0.5 MSE(o') (per pixel, [0, 1]
        # scale); a plain VAE has no o' term and counts MSE(o) twice
        mse_next = metrics.get("next_mse", metrics["recon_mse"])
        metrics["mse"] = 0.5 * metrics["recon_mse"] + 0.5 * mse_next
        if self.learn_std:
            metrics["decoder_std"] = float(self.decoder_log_std.detach().exp())
        return loss, metrics
