"""The decoders' last layer as one sub-pixel conv (``upsample_conv``) vs nearest upsampling
then the conv: fwd + bwd per layer shape, and whole latent-model updates A/B, interleaved.

Both compute the same function (tests/test_latent.py); this measures what the sub-pixel
form saves. Whole updates use ``ModelTrainer.update`` at the cpu preset (batch 128, fp32 +
channels_last as on a CPU without native bf16; ``--bf16`` for AMX machines).

    nice .venv/bin/python benchmarks/decoder_upsample.py --threads 1
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from latent_speed import random_buffer, time_updates

import latentnn.latent.model as model_module
from latentnn.config import make_config
from latentnn.experiments.bench_output import machine_lines, write_dict_rows
from latentnn.latent.trainer import ModelTrainer

RESULTS = Path(__file__).parent / "results"
FAST = model_module.upsample_conv


def upsample_then_conv(x: torch.Tensor, conv: torch.nn.Conv2d) -> torch.Tensor:
    return conv(F.interpolate(x, scale_factor=2, mode="nearest"))


FORMS = {"upsample+conv": upsample_then_conv, "sub-pixel": FAST}
# (preset, batch, c_in, c_out, low-res side): every decoder conv that follows an upsampling
LAYERS = [
    ("cpu", 128, 32, 32, 16),
    ("cpu", 128, 32, 6, 32),
    ("paper", 8, 128, 128, 32),
    ("paper", 8, 128, 6, 64),
]


def layer_ms(form, batch, c_in, c_out, side, repeats) -> float:
    torch.manual_seed(0)
    conv = torch.nn.Conv2d(c_in, c_out, 3, padding=1)
    x = torch.randn(batch, c_in, side, side).contiguous(memory_format=torch.channels_last)
    x.requires_grad_(True)
    times = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        form(x, conv).square().sum().backward()
        times.append(time.perf_counter() - t0)
    return 1000 * min(times[1:])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=6, help="interleaved rounds")
    p.add_argument("--bf16", action="store_true", help="bf16 autocast for the whole updates")
    p.add_argument("--out", default=str(RESULTS / "decoder_upsample"))
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    for preset, batch, c_in, c_out, side in LAYERS:
        ms = {
            name: layer_ms(f, batch, c_in, c_out, side, args.repeats) for name, f in FORMS.items()
        }
        rows.append(
            {"what": f"{preset} layer {c_in}->{c_out} at {2 * side} px, batch {batch}", **ms}
        )
        print(rows[-1], flush=True)
    cfg = make_config("cpu").latent
    buf = random_buffer(64)
    trainer = ModelTrainer(
        model_module.LatentModel(cfg, (6, 64, 64), 56),
        cfg,
        "cpu",
        torch.bfloat16 if args.bf16 else None,
        channels_last=True,
    )
    times: dict[str, list[float]] = {name: [] for name in FORMS}
    for _ in range(args.repeats):  # interleaved, so drift on a shared machine hits both
        for name, form in FORMS.items():
            model_module.upsample_conv = form
            times[name] += time_updates(trainer, buf, 128, warmup=1, repeats=2)
    model_module.upsample_conv = FAST
    rows.append(
        {
            "what": "cpu preset latent update, batch 128 (min / median)",
            **{
                n: f"{1e3 * min(t):.0f} / {1e3 * statistics.median(t):.0f}"
                for n, t in times.items()
            },
        }
    )
    print(rows[-1])
    out = Path(args.out)
    write_dict_rows(out.with_suffix(".csv"), rows)
    speedup = statistics.median(times["upsample+conv"]) / statistics.median(times["sub-pixel"])
    lines = [
        "# The decoders' last layer as a sub-pixel conv",
        "",
        f"Command: `nice .venv/bin/python {' '.join(sys.argv)}`",
        "",
        *machine_lines(args.threads),
        "",
        "fwd + bwd ms, channels_last, min over the repeats:",
        "",
        "| what | upsample + conv | sub-pixel |",
        "|---|---|---|",
        *(f"| {r['what']} | {_fmt(r['upsample+conv'])} | {_fmt(r['sub-pixel'])} |" for r in rows),
        "",
        f"Whole update, median: {speedup:.2f}x faster with the sub-pixel last layer.",
    ]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out.with_suffix('.md')}")


def _fmt(v) -> str:
    return f"{v:.1f}" if isinstance(v, float) else str(v)


if __name__ == "__main__":
    main()
