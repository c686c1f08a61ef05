"""`latentnn bench` in quick mode on the fake task and debug sizes: the CSV and markdown
it writes, and figures with known values (replay memory)."""

from __future__ import annotations

import csv

import pytest

from latentnn.cli import main
from latentnn.config import LADDER, make_config
from latentnn.errors import LatentnnError
from latentnn.experiments.bench_output import COLUMNS
from latentnn.experiments.bench_settings import make_settings
from latentnn.runtime import autocast_dtype, cpu_supports_bf16

ARGV = [
    "bench",
    "--quick",
    "--only",
    "env,sac,replay,explore,loop,baselines",
    "--tasks",
    "fake",
    "--image-sizes",
    "32",
    "--presets",
    "debug",
    "--explore-preset",
    "debug",
    "--repeats",
    "2",
    "--threads",
    "1",
]


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "throughput"
    assert main([*ARGV, "--out", str(out)]) == 0
    with open(f"{out}.csv", newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        header = reader.fieldnames
    return out, header, rows


def _rows(rows, section):
    return [r for r in rows if r["section"] == section]


def test_csv_columns_and_sections(bench):
    _, header, rows = bench
    assert tuple(header) == COLUMNS == (
        "section", "name", "setting", "median", "min", "max", "unit", "repeats"
    )  # fmt: skip
    # the sections in --only order, latent left out
    assert list(dict.fromkeys(r["section"] for r in rows)) == [
        "env", "sac", "replay", "explore", "loop", "baselines"
    ]  # fmt: skip
    # env: fake at 32 px, 1 and 2 cameras (no rendering switches)
    assert [r["setting"] for r in _rows(rows, "env")] == [
        "32px, 1 cam, default render",
        "32px, 2 cam, default render",
    ]
    sac = _rows(rows, "sac")
    # the fast path: bf16 + channels_last, or fp32 + channels_last without native bf16
    fast = "cpu bf16+cl" if cpu_supports_bf16() else "cpu fp32+cl"
    assert [r["setting"].split(",")[0] for r in sac][:2] == ["cpu fp32", fast]
    # the debug batch fits in one encoder block, so there is no block comparison
    assert all(r["setting"].endswith("one encoder pass") for r in sac)
    assert {r["unit"] for r in sac} == {"updates/s"}
    # explore: nearest + three hook variants per demo-set size
    explore = _rows(rows, "explore")
    assert len(explore) == 4 * 4
    names = {"nearest", "hook, encode o'", "hook, cached", "hook, 3-step"}
    assert {r["name"] for r in explore} == names
    for n in ("100 ", "1,000 ", "10,000 ", "100,000 "):
        assert sum(f", {n}demo states" in r["setting"] for r in explore) == 4
    # loop: every method of the ladder (the default), plus the initial model fit of full
    loop = _rows(rows, "loop")
    assert [r["name"] for r in loop] == [*LADDER, "full"]
    assert loop[-1]["setting"].endswith("initial model fit") and loop[-1]["unit"] == "s"
    assert {r["unit"] for r in loop[:-1]} == {"env steps/s"}
    # baselines: an update and an act per method and compute path (dreamerv2: fp32 only)
    base = _rows(rows, "baselines")
    names = [(r["name"], r["setting"].split(",")[0]) for r in base]
    expected = []
    for method, paths in (("coder", 2), ("modem", 2), ("dreamerv2", 1)):
        for path in ("cpu fp32", fast)[:paths]:
            expected += [(f"debug {method} update", path), (f"debug {method} act", path)]
    assert names == expected
    assert {r["unit"] for r in base} == {"updates/s", "acts/s"}
    m = make_config("debug", {"train.method": "modem"}).modem
    modem_update = base[4]
    assert modem_update["setting"] == f"cpu fp32, {m.batch_size} x {m.horizon} steps, 32px"
    assert base[5]["setting"].endswith(
        f"MPPI {m.iterations} x {m.num_samples}, horizon {m.horizon}"
    )


def test_figures_are_positive_and_ordered(bench):
    _, _, rows = bench
    for r in rows:
        lo, med, hi = float(r["min"]), float(r["median"]), float(r["max"])
        assert 0 < lo <= med <= hi, r
        timed = r["section"] != "replay"
        assert int(r["repeats"]) == (2 if timed else 1), r


def test_replay_bytes_per_transition(bench):
    _, _, rows = bench
    h = w = make_config("debug").env.image_size
    # one frame stored once (6 x H x W uint8) + action (7 float32) + reward + terminated
    # (float32) + valid (bool)
    expected = 6 * h * w + 7 * 4 + 4 + 4 + 1
    per, gib = _rows(rows, "replay")
    assert per["unit"] == "bytes/transition" and float(per["median"]) == expected
    assert gib["unit"] == "GiB"
    assert float(gib["median"]) == pytest.approx(expected * 100_000 / 2**30, rel=1e-5)


def test_markdown_has_command_and_machine(bench):
    out, _, rows = bench
    md = open(f"{out}.md").read()
    assert "latentnn " + " ".join(ARGV) in md
    assert "torch" in md and "cores:" in md and "date:" in md
    for section in ("env", "sac", "replay", "explore", "loop", "baselines"):
        assert f"## {section}" in md
    assert md.count("\n| ") == len(rows) + 6  # a header row per section


def test_bad_section_is_one_clear_error():
    with pytest.raises(LatentnnError, match="unknown section gpu"):
        make_settings(True, sections=("sac", "gpu"))


def test_fast_path_is_named_by_the_dtype_it_runs(monkeypatch):
    import torch

    import latentnn.runtime as rt
    from latentnn.experiments import bench

    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    for native, name in ((True, "cpu bf16+cl"), (False, "cpu fp32+cl")):
        monkeypatch.setattr(rt, "cpu_supports_bf16", lambda native=native: native)
        assert bench._path_name(cpu, True) == name
        assert autocast_dtype(cpu, True) == (torch.bfloat16 if native else None)
        assert (bench._path_name(cpu, False), autocast_dtype(cpu, False)) == ("cpu fp32", None)
        # CUDA's fast path follows the GPU, whatever the host CPU has (the same choice
        # as training's make_runtime: both ask runtime.autocast_dtype)
        for gpu_bf16, cuda_name in ((True, "cuda bf16+cl"), (False, "cuda fp32+cl")):
            monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda v=gpu_bf16, **kw: v)
            assert bench._path_name(cuda, True) == cuda_name
            assert autocast_dtype(cuda, False) is None  # the plain path is fp32 everywhere
