"""Can a plain conv autoencoder learn the PointMaze ball? A control for the latent probes.

latentnn's VAE and ADM do not draw the ball of the distance table's pictures (3 x 72 x 72,
the ball ~26 of 5,184 pixels) within the budgets tried (``latent_levers.py``). This trains
the simplest model that could: a deterministic autoencoder (3 stride-2 convs, an MLP, a
``--zdim`` code; mirrored decoder with nearest upsampling; sum-of-squares loss, Adam), no
KL and no dynamics, on the same data (``latent_levers.load_data``), and every ``--every``
updates prints the decoder's error on the ball's pixels (``ball``; drawing no ball scores
~0.045), elsewhere (``bg``), and the spread of the codes over 128 probe frames (``zstd``).
If this model does not learn the ball either, the obstacle is the optimisation of a small
object's reconstruction, not latentnn's model or recipe.

    nice .venv/bin/python benchmarks/ae_ball_probe.py --zdim 8 --lr 1e-3 --act elu
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).parent))
from latent_levers import load_data  # noqa: E402

ACTIVATIONS = {"relu": nn.ReLU, "elu": nn.ELU}


class Broadcast(nn.Module):
    """Spatial-broadcast decoder: the code tiled over the image with x, y coordinate
    channels, then stride-1 convs (rendering an object at a coded position is local)."""

    def __init__(self, zdim: int, act: type[nn.Module], size: int) -> None:
        super().__init__()
        self.size = size
        lin = torch.linspace(-1, 1, size)
        self.register_buffer("coords", torch.stack(torch.meshgrid(lin, lin, indexing="ij")))
        self.convs = nn.Sequential(
            nn.Conv2d(zdim + 2, 32, 3, padding=1), act(), nn.Conv2d(32, 32, 3, padding=1),
            act(), nn.Conv2d(32, 32, 3, padding=1), act(), nn.Conv2d(32, 3, 3, padding=1),
        )  # fmt: skip

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        tiled = z[:, :, None, None].expand(-1, -1, self.size, self.size)
        return self.convs(torch.cat([tiled, self.coords.expand(len(z), -1, -1, -1)], 1))


class SpatialSoftmax(nn.Module):
    """Deep spatial autoencoder head (Finn et al. 2016, arXiv:1509.06113): each feature
    map [B, C, H, W] becomes its softmax-weighted mean (x, y) -> [B, 2C], with a learned
    temperature (``--temperature`` at the start). A small object that one channel
    responds to moves that channel's keypoint with it, so the code carries its position
    from the first update on."""

    def __init__(self, temperature: float = 1.0) -> None:
        super().__init__()
        self.log_temp = nn.Parameter(torch.tensor(float(temperature)).log())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        # each map standardised over its positions first: a random conv's maps vary by only
        # ~0.03, far too little for a softmax to single out a 27-pixel ball
        f = x.flatten(2)
        f = (f - f.mean(-1, keepdim=True)) / (f.std(-1, keepdim=True) + 1e-6)
        attn = torch.softmax(f / self.log_temp.exp(), -1).view(b, c, h, w)
        ys = torch.linspace(-1, 1, h, device=x.device)
        xs = torch.linspace(-1, 1, w, device=x.device)
        return torch.cat([(attn.sum(3) * ys).sum(-1), (attn.sum(2) * xs).sum(-1)], 1)


def autoencoder(
    zdim: int,
    act: type[nn.Module],
    size: int,
    znorm: bool = False,
    broadcast: bool = False,
    keypoints: bool = False,
    temperature: float = 1.0,
) -> tuple[nn.Module, nn.Module]:
    """``znorm``: the code batch-normalised (no affine), so its spread cannot vanish;
    ``broadcast``: the spatial-broadcast decoder; ``keypoints``: a spatial-softmax encoder
    (convs of strides 2, 1, 1, then keypoints and a linear map to the code)."""
    side = size // 8

    def up(c_out: int, last: bool = False) -> list[nn.Module]:
        return [nn.Upsample(scale_factor=2), nn.Conv2d(32, c_out, 3, padding=1)] + (
            [] if last else [act()]
        )

    norm = [nn.BatchNorm1d(zdim, affine=False)] if znorm else []
    if keypoints:
        enc = nn.Sequential(
            nn.Conv2d(3, 32, 3, 2), act(), nn.Conv2d(32, 32, 3, 1), act(),
            nn.Conv2d(32, 32, 3, 1), SpatialSoftmax(temperature), nn.Linear(64, zdim), *norm,
        )  # fmt: skip
    else:
        enc = nn.Sequential(
            nn.Conv2d(3, 32, 3, 2), act(), nn.Conv2d(32, 32, 3, 2), act(),
            nn.Conv2d(32, 32, 3, 2), act(), nn.Flatten(), nn.LazyLinear(256), act(),
            nn.Linear(256, zdim), *norm,
        )  # fmt: skip
    if broadcast:
        return enc, Broadcast(zdim, act, size)
    dec = nn.Sequential(
        nn.Linear(zdim, 256), act(), nn.Linear(256, 32 * side * side), act(),
        nn.Unflatten(1, (32, side, side)), *up(32), *up(32), *up(3, last=True),
    )  # fmt: skip
    return enc, dec


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--zdim", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--act", choices=tuple(ACTIVATIONS), default="elu")
    p.add_argument("--znorm", action="store_true", help="batch-normalise the code")
    p.add_argument("--broadcast", action="store_true", help="spatial-broadcast decoder")
    p.add_argument("--keypoints", action="store_true", help="spatial-softmax encoder")
    p.add_argument("--temperature", type=float, default=1.0, help="keypoints' initial one")
    p.add_argument(
        "--mean-image",
        action="store_true",
        help="the mean image subtracted at the input and added to the output (the ball alone)",
    )
    p.add_argument(
        "--fg-weight",
        type=float,
        default=0.0,
        help="K: each pixel's squared error weighted by 1 + K x its distance from the data's "
        "median image (summed over channels): the moving ball's pixels count K-fold more",
    )
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--updates", type=int, default=3000)
    p.add_argument("--every", type=int, default=250)
    p.add_argument("--image-size", type=int, default=72)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-random", type=int, default=20_000)
    p.add_argument("--num-pairs", type=int, default=300)
    p.add_argument("--data-dir", type=Path, default=Path("/tmp/latentnn_levers"))
    args = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    buf, _, _, pair_obs = load_data(args)
    frames = buf.gather(np.flatnonzero(buf.valid)).obs  # uint8 [N, 3, S, S]
    median = (frames[:512].float() / 255).median(0).values
    probe = pair_obs.flatten(0, 1)[:128].float() / 255
    mean = frames[:2048].float().mean(0) / 255 if args.mean_image else torch.zeros_like(median)
    ball = ((probe - median).abs().sum(1, keepdim=True) > 0.1).expand_as(probe)
    enc, dec = autoencoder(
        args.zdim,
        ACTIVATIONS[args.act],
        args.image_size,
        args.znorm,
        args.broadcast,
        args.keypoints,
    )
    enc(probe[:2])  # shape the lazy layer
    opt = torch.optim.Adam([*enc.parameters(), *dec.parameters()], lr=args.lr)
    rng = np.random.default_rng(args.seed)
    print(f"{len(frames)} frames; {vars(args)}", flush=True)
    start = time.perf_counter()
    for u in range(1, args.updates + 1):
        x = frames[rng.integers(0, len(frames), args.batch)].float() / 255
        weight = 1 + args.fg_weight * (x - median).abs().sum(1, keepdim=True)
        loss = (weight * (dec(enc(x - mean)) + mean - x).pow(2)).sum((1, 2, 3)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if u % args.every == 0:
            with torch.no_grad():  # batch norm (--znorm) with the 128 probe frames' statistics
                z = enc(probe - mean)
                err = (dec(z) + mean - probe).pow(2)
            print(
                f"updates {u} loss {loss.item():.2f} ball {err[ball].mean():.4f} "
                f"bg {err[~ball].mean():.5f} zstd {z.std(0).mean():.4f} "
                f"seconds {time.perf_counter() - start:.0f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
