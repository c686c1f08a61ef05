"""The decoders' upsampling layers (nearest x2 + conv3x3) in three forms: fwd + bwd per layer
shape, and whole latent-model updates A/B, interleaved.

Forms (the same function and gradients; tests/test_latent.py checks the library's):
``upsample+conv`` (build the upsampled map, then the conv), ``sub-pixel`` (one 3x3 conv
to 4 x C_out channels and a pixel shuffle: the library's last decoder layer until
2026-12-22) and ``transposed`` (one 4x4 stride-2 transposed conv: the library's
``upsample_conv`` for every upsampling layer since). Whole updates use
``ModelTrainer.update`` at the cpu preset (fp32 + channels_last, as on a CPU without native
bf16), with the decoder as before (``upsample+conv`` inner layers, ``sub-pixel`` last) and
as now (``transposed`` everywhere); with ``--baseline PATH`` also the model of another
checkout (its ``latentnn/latent/model.py``, e.g. the commit before the change) in the same
interleaved rounds.

    nice .venv/bin/python benchmarks/decoder_upsample.py --threads 1
"""

from __future__ import annotations

import argparse
import importlib.util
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
TRANSPOSED = model_module.upsample_conv

# which 3x3 taps read the same source pixel, per output row parity (even: r = -1, 0, 0;
# odd: r = 0, 0, +1), for the sub-pixel form
_PHASE_TAPS = torch.tensor(
    [
        [[1.0, 0.0, 0.0], [0.0, 1.0, 1.0], [0.0, 0.0, 0.0]],
        [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    ]
)


def upsample_then_conv(x: torch.Tensor, conv: torch.nn.Conv2d) -> torch.Tensor:
    return conv(F.interpolate(x, scale_factor=2, mode="nearest"))


def sub_pixel(x: torch.Tensor, conv: torch.nn.Conv2d) -> torch.Tensor:
    m = _PHASE_TAPS.to(conv.weight)
    kernel = torch.einsum("prd,ocde,qse->opqcrs", m, conv.weight, m).flatten(0, 2)
    y = F.conv2d(x, kernel, conv.bias.repeat_interleave(4), padding=1)
    b, c4, h, w = y.shape
    return (
        y.view(b, c4 // 4, 2, 2, h, w).permute(0, 1, 4, 2, 5, 3).reshape(b, c4 // 4, 2 * h, 2 * w)
    )


FORMS = {"upsample+conv": upsample_then_conv, "sub-pixel": sub_pixel, "transposed": TRANSPOSED}


def decoder_before(x: torch.Tensor, conv: torch.nn.Conv2d) -> torch.Tensor:
    """The decoder before 2026-12-22: sub-pixel for the layer that outputs the image's 6
    channels, upsampling + conv for the others."""
    return sub_pixel(x, conv) if conv.out_channels == 6 else upsample_then_conv(x, conv)


DECODERS = {"before": decoder_before, "now": TRANSPOSED}
# (preset, batch, c_in, c_out, low-res side): every decoder layer that upsamples
LAYERS = [
    ("cpu", 64, 16, 16, 8),
    ("cpu", 64, 16, 16, 16),
    ("cpu", 64, 16, 6, 32),
    ("paper", 8, 128, 128, 16),
    ("paper", 8, 128, 128, 32),
    ("paper", 8, 128, 6, 64),
]


def layer_ms(form, batch, c_in, c_out, side, repeats) -> float:
    torch.manual_seed(0)
    conv = torch.nn.Conv2d(c_in, c_out, 3, padding=1).to(memory_format=torch.channels_last)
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
    p.add_argument("--out", default=str(RESULTS / "decoder_upsample"))
    p.add_argument("--baseline", help="another checkout's latentnn/latent/model.py to time too")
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
        model_module.LatentModel(cfg, (6, 64, 64), 56), cfg, "cpu", None, channels_last=True
    )
    baseline = None
    if args.baseline:
        spec = importlib.util.spec_from_file_location("baseline_model", args.baseline)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        model = module.LatentModel(cfg, (6, 64, 64), 56)
        baseline = ModelTrainer(model, cfg, "cpu", None, channels_last=True)
    times: dict[str, list[float]] = {name: [] for name in DECODERS}
    if baseline is not None:
        times["baseline"] = []
    for _ in range(args.repeats):  # interleaved, so drift on a shared machine hits all
        for name, form in DECODERS.items():
            model_module.upsample_conv = form
            times[name] += time_updates(trainer, buf, cfg.batch_size, warmup=1, repeats=3)
        if baseline is not None:
            times["baseline"] += time_updates(baseline, buf, cfg.batch_size, 1, 3)
    model_module.upsample_conv = TRANSPOSED
    update = {n: (1e3 * min(t), 1e3 * statistics.median(t)) for n, t in times.items()}
    print({n: f"min {a:.0f} / median {b:.0f} ms" for n, (a, b) in update.items()})
    out = Path(args.out)
    write_dict_rows(out.with_suffix(".csv"), rows)
    speedup = update["before"][1] / update["now"][1]
    lines = [
        "# The decoders' upsampling layers: upsampling + conv, sub-pixel, transposed conv",
        "",
        f"Command: `nice .venv/bin/python {' '.join(sys.argv)}`",
        "",
        *machine_lines(args.threads),
        "",
        "fwd + bwd ms per layer, channels_last, min over the repeats:",
        "",
        "| what | " + " | ".join(FORMS) + " |",
        "|---|" + "---|" * len(FORMS),
        *(f"| {r['what']} | " + " | ".join(f"{r[n]:.1f}" for n in FORMS) + " |" for r in rows),
        "",
        f"Whole cpu-preset latent update (batch {cfg.batch_size}, fp32 + channels_last), "
        f"{3 * args.repeats} updates each, interleaved:",
        "",
        "| decoder | min ms | median ms |",
        "|---|---|---|",
        *(f"| {n} | {a:.0f} | {b:.0f} |" for n, (a, b) in update.items()),
        "",
        f"Median: {speedup:.2f}x faster now (both with the loss's targets in channels_last).",
    ]
    if baseline is not None:
        lines.append(
            f"Baseline (`{args.baseline}`, its own decoder and loss) against now: "
            f"{update['baseline'][1] / update['now'][1]:.2f}x."
        )
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out.with_suffix('.md')}")


if __name__ == "__main__":
    main()
