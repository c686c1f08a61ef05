"""How wide is a `full` run's bonus ball, measured with its last latent model?

Reads a run's checkpoint (its latent model and replay buffer) and the demo file, embeds the
demo frames and the online frames with the checkpoint's model, and prints:

* epsilon (the bonus threshold of that model) and the share of pairs of demo frames within
  it (how much of the demos one ball covers);
* the share of the first and of the last ``--frames`` online frames whose nearest demo frame
  is within epsilon (early frames: the policy before it succeeds; late: after).

    .venv/bin/python benchmarks/bonus_reach.py --run RUN_DIR --demos demos/lift.hdf5
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from latentnn.checkpoint import find_checkpoint
from latentnn.config import from_dict
from latentnn.demos.io import load_demos
from latentnn.latent.stage import LatentStage
from latentnn.runtime import make_runtime


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, required=True)
    p.add_argument("--demos", required=True)
    p.add_argument("--frames", type=int, default=2000)
    args = p.parse_args()
    torch.set_num_threads(1)
    ckpt = find_checkpoint(args.run)
    state = torch.load(ckpt / "state.pt", weights_only=False, map_location="cpu")
    cfg = from_dict(state["config"])
    demos, _ = load_demos(args.demos)
    stage = LatentStage(
        cfg, demos, demos[0].obs.shape[1:], make_runtime(cfg.train), demos[0].actions.shape[1]
    )
    stage.load_state_dict(state["model"])
    z, eps = stage.index.latents, float(stage.index.epsilon)
    d2 = torch.cdist(z, z).pow(2)
    iu = torch.triu_indices(len(z), len(z), 1)
    pairs = d2[iu[0], iu[1]]
    print(
        f"{len(z)} demo frames, epsilon {eps:.4g}; demo-frame pairs within it: "
        f"{float((pairs < eps).float().mean()):.3f} (median pair d^2 {float(pairs.median()):.3g})"
    )
    frames = np.load(ckpt / "replay_frames.npy", mmap_mode="r")
    online = np.flatnonzero(np.load(ckpt / "replay_valid.npy"))[state["replay"]["num_demo_slots"] :]
    for name, idx in (("first", online[: args.frames]), ("last", online[-args.frames :])):
        zo = stage.model.embed(torch.as_tensor(np.asarray(frames[idx])))
        near = stage.index.nearest(zo)[0] < eps  # the index's own distance (d^2 in release)
        print(
            f"{name} {len(idx)} online frames within epsilon of a demo frame: "
            f"{float(near.float().mean()):.3f}"
        )


if __name__ == "__main__":
    main()
