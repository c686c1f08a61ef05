"""Update time with and without ``train.heap_reuse`` (glibc keeps freed memory for reuse).

    nice .venv/bin/python benchmarks/heap_reuse.py [--rounds 4] [--repeats 10] [--threads 1]

The setting is process-wide and cannot be undone inside a process, so each measurement is
its own process: per round, one process per (update, setting), the settings in alternating
order, so a change in machine load hits both alike. Each process builds the cpu preset's
latent model (``ModelTrainer.update``, batch from the preset) or its ``rad+is+vc`` SAC
agent, runs 3 warm-up updates, then times ``--repeats`` updates and counts the minor page
faults they take. Prints, per update and setting, the median over processes of their
median ms and of their faults per update, and writes benchmarks/results/heap_reuse.{csv,md}.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

RESULTS = Path(__file__).parent / "results"
UPDATES = ("latent", "sac")


def child(update: str, keep: bool, repeats: int, threads: int) -> dict:
    from latentnn.config import make_config
    from latentnn.runtime import keep_heap

    torch.set_num_threads(threads)
    if keep:
        keep_heap()
    cfg = make_config("cpu", {"env.task": "fake"})
    if update == "latent":
        sys.path.insert(0, str(Path(__file__).parent))
        from latent_speed import random_buffer

        from latentnn.latent.model import LatentModel
        from latentnn.latent.trainer import ModelTrainer

        size = cfg.env.image_size
        torch.manual_seed(0)
        model = LatentModel(cfg.latent, (6, size, size), cfg.env.crop_size)
        trainer = ModelTrainer(model, cfg.latent, "cpu", None, channels_last=True)
        buf = random_buffer(size)
        rng = np.random.default_rng(1)
        valid = np.flatnonzero(buf.valid)

        def step(i: int) -> None:
            trainer.update(buf, valid[rng.integers(0, len(valid), cfg.latent.batch_size)])

    else:
        from latentnn.experiments.bench import random_batch, sac_agent

        agent = sac_agent("cpu", torch.device("cpu"), True)
        batches = [
            random_batch(cfg.replay.batch_size, cfg.env.image_size, torch.device("cpu"), k)
            for k in range(4)
        ]

        def step(i: int) -> None:
            agent.update(batches[i % 4], i)

    for i in range(3):
        step(i)
    times = []
    faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for i in range(repeats):
        t = time.perf_counter()
        step(i)
        times.append(1000 * (time.perf_counter() - t))
    faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0) / repeats
    return {"ms": statistics.median(times), "min_ms": min(times), "faults": faults}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--updates", default=",".join(UPDATES))
    p.add_argument("--out", default=str(RESULTS / "heap_reuse"))
    p.add_argument("--note", default="", help="a line on the machine's load, for the markdown")
    p.add_argument("--child", nargs=2, metavar=("UPDATE", "KEEP"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        res = child(args.child[0], args.child[1] == "1", args.repeats, args.threads)
        print(json.dumps(res))
        return
    results: dict[tuple[str, bool], list[dict]] = {}
    for r in range(args.rounds):
        for update in args.updates.split(","):
            for keep in (False, True) if r % 2 == 0 else (True, False):
                cmd = [sys.executable, __file__, "--child", update, str(int(keep))]
                cmd += ["--repeats", str(args.repeats), "--threads", str(args.threads)]
                out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
                res = json.loads(out.strip().splitlines()[-1])
                results.setdefault((update, keep), []).append(res)
                print(f"round {r} {update} heap_reuse={keep}: {res}", flush=True)
    rows = []
    for (update, keep), runs in results.items():
        rows.append(
            {
                "update": update,
                "heap_reuse": keep,
                "processes": len(runs),
                "median_ms": round(statistics.median(x["ms"] for x in runs), 1),
                "min_ms": round(min(x["min_ms"] for x in runs), 1),
                "faults_per_update": round(statistics.median(x["faults"] for x in runs)),
                "process_medians_ms": " ".join(f"{x['ms']:.0f}" for x in runs),
            }
        )
    from latentnn.experiments.bench_output import machine_lines, write_dict_rows
    from latentnn.experiments.report import markdown_table

    out = Path(args.out)
    write_dict_rows(out.with_suffix(".csv"), rows)
    cols = list(rows[0])
    lines = [
        "# Update time with and without `train.heap_reuse`",
        "",
        f"Command: `nice .venv/bin/python benchmarks/heap_reuse.py --rounds {args.rounds} "
        f"--repeats {args.repeats} --threads {args.threads}`",
        "",
        *machine_lines(args.threads),
        "",
        "cpu preset (latent model: `ModelTrainer.update`, fp32 + channels_last, batch 64; SAC: "
        "`rad+is+vc` on the fast path, batch 128); one process per measurement, 3 warm-up "
        f"updates then {args.repeats} timed; medians over the processes.",
        *([args.note] if args.note else []),
        "",
        *markdown_table(cols, [[r[c] for c in cols] for r in rows]),
    ]
    out.with_suffix(".md").write_text("\n".join(lines))
    for row in rows:
        print(row)


if __name__ == "__main__":
    main()
