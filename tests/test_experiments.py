"""Experiment suite: sweep grid and resumability (real runs on the fake task), statistics
with known answers, plots and the report on synthetic run folders."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from latentnn.cli import main
from latentnn.config import make_config, to_dict
from latentnn.demos.collect import collect_demos
from latentnn.demos.io import load_demos, save_demos
from latentnn.errors import LatentnnError
from latentnn.experiments import stats
from latentnn.experiments.plots import plot_runs
from latentnn.experiments.report import build_report, write_report
from latentnn.experiments.results import load_runs
from latentnn.experiments.status import collect_status
from latentnn.experiments.sweep import (
    expand_grid,
    format_table,
    parse_seeds,
    run_dir_for,
    run_local,
    run_state,
    run_sweep,
)
from latentnn.experiments.sweep_demos import prepare_demos
from latentnn.run import build_trainer
from latentnn.runlock import hold_run
from tests.helpers import train_args

# evaluate after every episode so a 60-step fake run has an eval curve
FAST = {"train.eval_every": "1"}


@pytest.fixture(scope="module")
def demos_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("demos")
    episodes, stats_ = collect_demos("fake", 3, image_size=32, seed=0)
    save_demos(
        d / "fake.hdf5", episodes, task="fake", image_size=32, camera_names=stats_["camera_names"]
    )
    return d


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


# ---- grid -------------------------------------------------------------------------------
def test_parse_seeds():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0,3,7-8") == [0, 3, 7, 8]
    assert parse_seeds("2,2,1-2") == [2, 1]
    for bad in ("a", "3-1", "", "1-"):
        with pytest.raises(LatentnnError, match="seeds"):
            parse_seeds(bad)


def test_expand_grid_names_and_order(tmp_path):
    specs = expand_grid(
        ["fake", "pointmaze"],
        ["rad", "rad+is+vc"],
        [0, 3],
        tmp_path / "sw",
        preset="debug",
        budget=123,
        overrides={"agent.hidden_dim": "64"},
        demos_dir=tmp_path / "demos",
        threads=2,
    )
    assert len(specs) == 8
    cells = [(s.task, s.method, s.seed) for s in specs]
    assert cells[:3] == [("fake", "rad", 0), ("fake", "rad", 3), ("fake", "rad+is+vc", 0)]
    s = specs[2]
    assert Path(s.run_dir) == (tmp_path / "sw" / "fake" / "rad+is+vc" / "seed0").resolve()
    assert Path(s.demos_path) == (tmp_path / "demos" / "fake.hdf5").resolve()
    cfg = s.make_config()
    assert (cfg.env.task, cfg.train.method, cfg.train.seed, cfg.train.steps) == (
        "fake",
        "rad+is+vc",
        0,
        123,
    )
    assert cfg.agent.hidden_dim == 64 and cfg.train.num_threads == 2 and cfg.agent.value_clip
    assert specs[-1].demos_path.endswith("pointmaze.hdf5")
    assert run_dir_for(tmp_path, "a/b", "x y", 1) == tmp_path / "a_b" / "x_y" / "seed1"
    # the preset's budget when none is given
    (d,) = expand_grid(["fake"], ["rad"], [0], tmp_path, preset="debug")
    assert d.budget == make_config("debug", {"env.task": "fake"}).train.steps


def test_expand_grid_rejects_bad_input(tmp_path):
    with pytest.raises(LatentnnError, match="unknown method"):
        expand_grid(["fake"], ["rad", "nope"], [0], tmp_path)
    with pytest.raises(LatentnnError, match="unknown task"):
        expand_grid(["nope"], ["rad"], [0], tmp_path)
    with pytest.raises(LatentnnError, match="set by the sweep grid"):
        expand_grid(["fake"], ["rad"], [0], tmp_path, overrides={"train.seed": "3"})
    with pytest.raises(LatentnnError, match="unknown config key"):
        expand_grid(["fake"], ["rad"], [0], tmp_path, overrides={"agent.nope": "3"})


# ---- sweep execution (real runs) --------------------------------------------------------
def _fake_specs(out: Path, demos_dir: Path, seeds, budget: int = 60):
    return expand_grid(
        ["fake"],
        ["rad+is+vc"],
        seeds,
        out,
        preset="debug",
        budget=budget,
        overrides=FAST,
        demos_dir=demos_dir,
    )


def test_sweep_skips_finished_resumes_partial_reports_crash(tmp_path, demos_dir):
    out = tmp_path / "sw"
    specs = _fake_specs(out, demos_dir, [0, 1, 2])
    prepare_demos(specs, log=lambda s: None)
    assert specs[0].demo_info == {"num_demos": 3, "demo_steps": 15}
    # seed 1: an unfinished run (checkpoint at step 30, no done.json)
    half = dataclasses.replace(specs[1], budget=30)
    build_trainer(
        half.make_config(), Path(half.demos_path), Path(half.run_dir), progress=False
    ).run()
    assert run_state(specs[1]) == "partial"
    # seed 2: crashes (missing demo file); the others must go on
    good_demos = specs[2].demos_path
    specs[2].demos_path = str(tmp_path / "missing.hdf5")
    lines: list[str] = []
    rows = run_sweep(specs, workers=2, log=lines.append)
    assert [r["status"] for r in rows] == ["done", "done", "crashed"]
    assert [r["steps"] for r in rows[:2]] == [60, 60]
    assert "1 to resume" in lines[0]
    run0, run1, run2 = (Path(s.run_dir) for s in specs)
    done0 = json.loads((run0 / "done.json").read_text())
    assert done0["step"] == 60 and done0["num_demos"] == 3 and done0["elapsed"] > 0
    assert len(done0["eval_step"]) >= 3  # eval after each 20-step episode
    assert "resumed" in (run1 / "log.txt").read_text()
    assert "at step 30" in (run1 / "log.txt").read_text()
    steps = [int(r["step"]) for r in read_csv(run1 / "train.csv")]
    assert steps == sorted(set(steps)) and steps[-1] == 60
    assert "does not exist" in (run2 / "error.txt").read_text()
    assert not (run2 / "done.json").exists()
    assert "does not exist" in rows[2]["error"]
    table = format_table(rows)
    assert "crashed" in table and table.count("done") == 2

    # re-run the same sweep with the demo path fixed: finished runs are skipped untouched,
    # the crashed one is retried and its error cleared
    mtime = (run0 / "done.json").stat().st_mtime_ns
    specs[2].demos_path = good_demos
    rows = run_sweep(specs, workers=1, log=lambda s: None)
    assert [r["status"] for r in rows] == ["skipped", "skipped", "done"]
    assert (run0 / "done.json").stat().st_mtime_ns == mtime
    assert not (run2 / "error.txt").exists()
    assert json.loads((run2 / "done.json").read_text())["step"] == 60


def test_train_by_hand_clears_a_sweeps_error_but_not_one_a_person_keeps(tmp_path, demos_dir):
    specs = _fake_specs(tmp_path / "sw", demos_dir, [0], budget=20)
    prepare_demos(specs, log=lambda s: None)
    good_demos, specs[0].demos_path = specs[0].demos_path, str(tmp_path / "missing.hdf5")
    assert [r["status"] for r in run_sweep(specs, workers=1, log=lambda s: None)] == ["crashed"]
    run = Path(specs[0].run_dir)
    assert run_state(specs[0]) == "crashed" and (run / "error.txt").exists()
    # the run resumed by hand with the demos fixed: its sweep's traceback is stale
    assert main(train_args(good_demos, run, "--resume", "--steps", "20")) == 0
    assert not (run / "error.txt").exists()
    assert run_state(specs[0]) == "partial"  # the sweep resumes it (no done.json of its own)
    assert collect_status(tmp_path / "sw")[0].state == "done"
    # a folder that is not a sweep's keeps its error.txt
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "error.txt").write_text("my notes\n")
    assert main(train_args(good_demos, mine, "--steps", "20")) == 0
    assert (mine / "error.txt").read_text() == "my notes\n"


def test_cli_sweep_collects_demos_and_writes_sweep_yaml(tmp_path, capsys):
    out, demos = tmp_path / "sw", tmp_path / "demos"
    argv = [
        "sweep", "--tasks", "fake", "--methods", "rad+is+vc", "--seeds", "0",
        "--preset", "debug", "--budget", "40", "--out", str(out), "--demos-dir", str(demos),
        "--num-demos", "2", "--workers", "1", "--train.eval-every", "1",
    ]  # fmt: skip
    assert main(argv) == 0
    _, meta = load_demos(demos / "fake.hdf5")
    assert meta["num_demos"] == 2
    sweep = yaml.safe_load((out / "sweep.yaml").read_text())
    assert sweep["runs"] == ["fake/rad+is+vc/seed0"]
    assert sweep["budget"] == 40 and sweep["overrides"] == {"train.eval_every": "1"}
    assert sweep["command"].startswith("latentnn sweep --tasks fake")
    printed = capsys.readouterr().out
    assert "status" in printed and "done" in printed
    assert json.loads((out / "fake/rad+is+vc/seed0/done.json").read_text())["step"] == 40
    # nothing left to do: a second call skips the run
    assert main(argv) == 0
    assert "skipped" in capsys.readouterr().out


def die_on_seed_one(spec) -> dict:
    """A sweep job for the workers: seed 1 kills its process (as the OOM killer would)."""
    import os

    if spec.seed == 1:
        os._exit(9)
    Path(spec.run_dir).mkdir(parents=True, exist_ok=True)
    return {"status": "done", "step": spec.seed, "last_success_rate": 1.0, "error": None}


def test_dead_worker_marks_its_run_crashed_and_the_pool_restarts(tmp_path):
    specs = expand_grid(["fake"], ["rad"], [1, 0, 2], tmp_path / "sw", preset="debug")
    seen: list[tuple[int, str]] = []
    results = run_local(
        specs, 1, lambda spec, res: seen.append((spec.seed, res["status"])), die_on_seed_one
    )
    assert seen == [(1, "crashed"), (0, "done"), (2, "done")]
    assert "died" in results[specs[0].run_dir]["error"]
    assert "died" in (Path(specs[0].run_dir) / "error.txt").read_text()
    assert run_state(specs[0]) == "crashed"


@pytest.mark.parametrize("command", ["sweep", "plot", "report", "train"])
def test_help_prints(command, capsys):
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0 and "--" in capsys.readouterr().out


def test_sweep_on_local_ray(tmp_path, demos_dir):
    pytest.importorskip("ray", reason="ray is not installed: pip install 'latentnn[ray]'")
    specs = _fake_specs(tmp_path / "sw", demos_dir, [0, 1], budget=40)
    rows = run_sweep(specs, ray_address="local", log=lambda s: None)
    assert [r["status"] for r in rows] == ["done", "done"]
    for s in specs:
        assert json.loads((Path(s.run_dir) / "done.json").read_text())["step"] == 40


def test_sweep_without_a_ray_cluster_is_one_clear_error(tmp_path, demos_dir, monkeypatch):
    pytest.importorskip("ray", reason="ray is not installed: pip install 'latentnn[ray]'")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    specs = _fake_specs(tmp_path / "sw", demos_dir, [0], budget=40)
    with pytest.raises(LatentnnError, match="no Ray cluster reachable at --ray-address auto") as e:
        run_sweep(specs, ray_address="auto", log=lambda s: None)
    assert "\n" not in str(e.value) and "ray start --head" in str(e.value)


# ---- statistics ---------------------------------------------------------------------------
def test_iqm_known_values():
    assert stats.iqm(np.arange(1, 9)) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    x = np.random.default_rng(0).permutation(100).astype(float)
    assert stats.iqm(x) == pytest.approx(np.sort(x)[25:75].mean())
    assert stats.iqm([0, 0, 1, 1, 1, 1, 100, 100]) == pytest.approx(1.0)  # outliers trimmed


def test_bootstrap_ci_contains_true_mean_and_is_stratified():
    rng = np.random.default_rng(1)
    scores = {"a": rng.normal(0.5, 0.1, 1000), "b": rng.normal(0.5, 0.1, 1000)}
    point, lo, hi = stats.aggregate_ci(scores, "mean", num_bootstrap=500)
    assert lo < 0.5 < hi and hi - lo < 0.03
    assert point == pytest.approx(np.concatenate(list(scores.values())).mean())
    point, lo, hi = stats.aggregate_ci(scores, "iqm", num_bootstrap=500)
    assert lo < 0.5 < hi
    # stratified: each resample keeps 2 runs of task a and 6 of task b, so the mean of
    # every resample is 6/8 (an unstratified bootstrap would vary)
    strat = {"a": [0.0, 0.0], "b": [1.0] * 6}
    assert stats.aggregate_ci(strat, "mean", num_bootstrap=200) == pytest.approx((0.75, 0.75, 0.75))
    # NaN scores (runs without an evaluation) are left out
    assert stats.aggregate_ci({"a": [1.0, np.nan]}, "mean")[0] == 1.0


def test_probability_of_improvement():
    x, y = {"a": [0.8, 0.9, 1.0], "b": [0.5, 0.6]}, {"a": [0.1, 0.2], "b": [0.0, 0.1, 0.4]}
    assert stats.probability_of_improvement(x, y) == 1.0
    assert stats.probability_of_improvement_ci(x, y, 300) == (1.0, 1.0, 1.0)
    assert stats.probability_of_improvement(y, x) == 0.0
    same = {"a": [0.3, 0.5, 0.7]}
    assert stats.probability_of_improvement(same, same) == pytest.approx(0.5)
    # a task each way averages to 1/2; ties count half
    assert stats.probability_of_improvement({"a": [1], "b": [0]}, {"a": [0], "b": [1]}) == 0.5
    assert stats.probability_of_improvement({"a": [1, 2]}, {"a": [1.5]}) == 0.5
    assert stats.probability_of_improvement({"a": [1.0, 1.0]}, {"a": [1.0, 0.0]}) == 0.75
    # tasks only one method has are ignored
    assert stats.probability_of_improvement({"a": [1], "c": [0]}, {"a": [0]}) == 1.0
    p, lo, hi = stats.probability_of_improvement_ci({"a": [0.2, 0.6, 0.9]}, {"a": [0.5]}, 500)
    assert p == pytest.approx(2 / 3) and 0.0 <= lo < p < hi <= 1.0


def test_rliable_computes_the_aggregates_where_its_layout_holds():
    """Equal runs per task: rliable (point estimates = ours, known answers); unequal: ours."""
    equal = {"a": [0.0, 0.2, 1.0, 1.0], "b": [0.4, 0.4, 0.6, 0.6]}
    assert stats.backend(equal) == stats.RLIABLE
    assert stats.backend({"a": [0.0], "b": [1.0, 1.0]}) == stats.OURS
    assert stats.backend({}) == stats.backend({"a": [float("nan")]}) == "-"  # nothing computed
    point, lo, hi = stats.aggregate_ci(equal, "iqm", num_bootstrap=300)
    # pooled 0, .2, .4, .4, .6, .6, 1, 1 -> middle four .4, .4, .6, .6
    assert point == pytest.approx(0.5) and lo <= 0.5 <= hi
    assert stats.aggregate_ci(equal, "mean", num_bootstrap=300)[0] == pytest.approx(4.2 / 8)
    # every resample of a constant task is that constant: the CI collapses
    assert stats.aggregate_ci({"a": [0.0] * 3, "b": [1.0] * 3}, "mean", 200) == (0.5, 0.5, 0.5)
    x, y = {"a": [1.0, 2.0], "b": [0.0, 0.0]}, {"a": [1.5, 1.5], "b": [0.0, 1.0]}
    assert stats.backend(x, y) == stats.RLIABLE
    # task a: 1/2 (one above, one below); task b: ties 1/2 and below -> 1/4; mean 3/8
    assert stats.probability_of_improvement(x, y) == pytest.approx(0.375)
    p, lo, hi = stats.probability_of_improvement_ci(x, y, 300)
    assert p == pytest.approx(0.375) and 0.0 <= lo <= p <= hi <= 1.0
    # the same CI width from both libraries on the same scores (within bootstrap noise)
    rng = np.random.default_rng(3)
    big = {"a": rng.normal(0.5, 0.2, 60), "b": rng.normal(0.3, 0.2, 60)}
    ours = stats.aggregate_ci({**big, "c": rng.normal(0.4, 0.2, 61)}, "mean", 2000)
    theirs = stats.aggregate_ci({**big, "c": rng.normal(0.4, 0.2, 60)}, "mean", 2000)
    assert (ours[2] - ours[1]) == pytest.approx(theirs[2] - theirs[1], rel=0.25)


def test_curve_area_known_answers():
    # 0 -> 0 at 100 -> 1 at 200, held to 400: (0 + 50 + 200) / 400
    assert stats.curve_area([100, 200], [0.0, 1.0], 400) == pytest.approx(0.625)
    assert stats.curve_area([100, 200], [1.0, 1.0], 200) == pytest.approx(0.75)
    # the same final success, success 1000 steps sooner: a larger area
    late = stats.curve_area([1000, 2000, 3000], [0.0, 0.0, 1.0], 4000)
    soon = stats.curve_area([1000, 2000, 3000], [0.0, 1.0, 1.0], 4000)
    assert (late, soon) == pytest.approx((0.375, 0.625))
    # in any order (steps are sorted first)
    assert stats.curve_area([300, 100, 200], [1.0, 0.0, 1.0], 400) == pytest.approx(0.625)
    # evaluations past the budget are left out; none: NaN
    assert stats.curve_area([100, 500], [1.0, 0.0], 200) == pytest.approx(0.75)
    assert math.isnan(stats.curve_area([], [], 100))


def test_steps_to_first_success_and_convergence():
    steps = np.arange(1, 9) * 100
    curve = [0.0, 0.0, 0.3, 0.8, 0.9, 0.6, 0.8, 1.0]
    assert stats.steps_to_first_success(steps, curve) == 300
    assert math.isnan(stats.steps_to_first_success(steps, np.zeros(8)))
    assert stats.steps_to_threshold(steps, curve) == 400  # first eval >= 0.8
    assert stats.steps_to_threshold(steps, curve, 0.9) == 500
    assert math.isnan(stats.steps_to_threshold(steps, [0.5] * 8))
    # 0.6 at step 600 breaks the first stretch; from 700 on only 2 evals remain (< 3)
    assert math.isnan(stats.steps_to_convergence(steps, curve))
    assert stats.steps_to_convergence(steps, curve, min_evals=2) == 700
    assert stats.steps_to_convergence(steps, [0, 0.9, 0.5, 0.8, 0.9, 1.0, 0.8, 0.9]) == 400
    assert stats.steps_to_convergence(steps, np.ones(8)) == 100
    assert math.isnan(stats.steps_to_convergence(steps, [0] * 7 + [1]))  # one lucky eval
    assert math.isnan(stats.steps_to_convergence(steps, [1] * 7 + [0.5]))  # falls off at the end
    # does success hold: the lowest eval after the first >= 0.8 (0.8 at step 400)
    assert stats.lowest_after_threshold(curve) == 0.6
    assert stats.lowest_after_threshold([0.0, 1.0, 0.0, 0.9]) == 0.0  # the Lift collapse
    assert math.isnan(stats.lowest_after_threshold([0.2, 0.5]))  # never reached
    assert math.isnan(stats.lowest_after_threshold([0.2, 0.9]))  # nothing after it


def test_interpolation_onto_common_grid():
    out = stats.interpolate([0, 10], [0.0, 1.0], [5, 10, 15])
    assert out[:2] == pytest.approx([0.5, 1.0]) and math.isnan(out[2])
    assert stats.common_grid([[10, 20, 30], [10, 20, 30]]).tolist() == [10, 20, 30]
    grid = stats.common_grid([[10, 20, 30], [15, 25, 40]])
    assert grid[0] == 10 and grid[-1] == 40 and len(grid) == 3
    mean, std, n = stats.curve_band([([0, 10], [0.0, 1.0]), ([0, 20], [0.0, 0.0])], [0, 10, 20])
    assert mean.tolist() == pytest.approx([0.0, 0.5, 0.0])
    assert std.tolist() == pytest.approx([0.0, 0.5, 0.0])
    assert n.tolist() == [2, 2, 1]


# ---- plots and report on synthetic run folders ------------------------------------------
def write_run(
    root: Path,
    task: str,
    method: str,
    seed: int,
    success: list[float],
    *,
    every: int = 100,
    budget: int | None = None,
    finished: bool = True,
    elapsed: float = 120.0,
    crashed: bool = False,
    clock: list[float] | None = None,
    bonus: list[float] | None = None,
    model_phases: dict[int, float] | None = None,
) -> Path:
    """A run folder as `latentnn sweep` leaves it, with eval success ``success`` every
    ``every`` steps (and ``eval/wall_clock_s`` ``clock``, train.csv's
    ``explore/online_bonus_rate`` ``bonus`` at the same steps, and model.csv with
    ``model_phases`` {env step: seconds}, when given)."""
    run = run_dir_for(root, task, method, seed)
    run.mkdir(parents=True)
    steps = [every * (k + 1) for k in range(len(success))]
    budget = budget or steps[-1]
    cfg = make_config("debug", {"env.task": "fake", "train.method": method})
    cfg.env.task, cfg.train.seed, cfg.train.steps = task, seed, budget  # tasks need no sim here
    (run / "config.yaml").write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
    with (run / "eval.csv").open("w", newline="") as f:
        w = csv.writer(f)
        head = ["step", "eval/success_rate", "eval/return", "eval/episode_length"]
        w.writerow(head + ["eval/wall_clock_s"] * (clock is not None))
        for k, (s, p) in enumerate(zip(steps, success)):
            w.writerow([s, p, 0.0, 10] + ([clock[k]] if clock is not None else []))
    with (run / "train.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "time/steps_per_sec"] + ["explore/online_bonus_rate"] * bool(bonus))
        for k, s in enumerate(steps):  # 10 steps/s -> every/10 s per row
            w.writerow([s, 10.0] + ([bonus[k]] if bonus else []))
    if model_phases:
        with (run / "model.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["step", "model/updates", "model/seconds"])
            w.writerows([s, 100, sec] for s, sec in model_phases.items())
    if finished:
        done = {"step": budget, "elapsed": elapsed, "num_demos": 5, "demo_steps": 94}
        (run / "done.json").write_text(json.dumps(done))
    if crashed:
        (run / "error.txt").write_text("Traceback...\nRuntimeError: boom\n")
    return run


def test_plot_writes_png_and_csv_with_mean_std(tmp_path):
    write_run(tmp_path, "lift", "full", 0, [0.0, 0.5, 1.0])
    write_run(tmp_path, "lift", "full", 1, [0.0, 1.0, 1.0])
    write_run(tmp_path, "lift", "rad", 0, [0.0, 0.0, 0.2])
    write_run(tmp_path, "door", "rad", 0, [0.1, 0.3])
    written = plot_runs(tmp_path, tmp_path / "plots")
    assert {p.name for p in written} == {"lift.png", "lift.csv", "door.png", "door.csv"}
    png = (tmp_path / "plots" / "lift.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    rows = read_csv(tmp_path / "plots" / "lift.csv")
    full = [r for r in rows if r["method"] == "full"]
    assert [int(r["step"]) for r in full] == [100, 200, 300]
    assert [float(r["mean"]) for r in full] == pytest.approx([0.0, 0.75, 1.0])
    assert [float(r["std"]) for r in full] == pytest.approx([0.0, 0.25, 0.0])
    assert {r["n"] for r in full} == {"2"}
    rad = [r for r in rows if r["method"] == "rad"]
    assert [float(r["mean"]) for r in rad] == pytest.approx([0.0, 0.0, 0.2])
    assert [r["method"] for r in rows[:1]] == ["rad"]  # ablation-ladder order


def test_report_numbers_on_synthetic_sweep(tmp_path):
    root = tmp_path / "sw"
    for task in ("lift", "door"):
        for seed, final in enumerate([1.0, 0.9, 0.8]):
            write_run(root, task, "full", seed, [0.0, 0.5, 0.9, 0.9, final], elapsed=600)
        for seed, final in enumerate([0.1, 0.2, 0.3]):
            write_run(root, task, "rad", seed, [0.0, 0.0, 0.0, 0.1, final], elapsed=300)
    write_run(root, "lift", "rad", 7, [0.0, 0.5], budget=500, finished=False)
    write_run(root, "lift", "rad", 8, [0.0], budget=500, finished=False, crashed=True)

    rep = build_report(root, num_bootstrap=300)
    final = {(r["task"], r["method"]): r for r in rep["final_success"]}
    # a run's final success: mean of its last 3 evals, e.g. (0.9 + 0.9 + 1.0) / 3
    full_finals = [(1.8 + f) / 3 for f in (1.0, 0.9, 0.8)]
    assert final["lift", "full"]["mean"] == pytest.approx(0.9)
    assert final["lift", "full"]["std"] == pytest.approx(np.std(full_finals))
    assert final["lift", "rad"]["mean"] == pytest.approx(0.1)  # unfinished runs left out
    assert (final["lift", "rad"]["n_finished"], final["lift", "rad"]["n_runs"]) == (3, 5)
    agg = {r["method"]: r for r in rep["aggregate"]}
    assert agg["full"]["mean"] == pytest.approx(0.9) and agg["full"]["n_runs"] == 6
    assert agg["full"]["iqm"] == pytest.approx(0.9)  # middle of [.8 .8 .9 .9 1 1]
    assert agg["full"]["iqm_lo"] <= 0.9 <= agg["full"]["iqm_hi"]
    (poi,) = rep["improvement"]
    assert (poi["y"], poi["p"], poi["lo"], poi["hi"], poi["n_tasks"]) == ("rad", 1.0, 1.0, 1.0, 2)
    eff = {(r["task"], r["method"]): r for r in rep["efficiency"]}
    # full: first success at 200 (0.5), converged from 300 (0.9 0.9 >=0.8 to the end)
    assert eff["lift", "full"]["first_success"] == "200 ± 0 (3/3)"
    assert eff["lift", "full"]["convergence"] == "300 ± 0 (3/3)"
    assert eff["lift", "full"]["first_80"] == "300 ± 0 (3/3)"
    assert eff["lift", "rad"]["first_80"] == "not reached (0/3)"
    assert eff["lift", "rad"]["first_success"] == "400 ± 0 (3/3)"
    assert eff["lift", "rad"]["convergence"] == "not reached (0/3)"
    assert eff["lift", "full"]["wall_clock_min"] == "10.0 ± 0.0"
    assert (eff["lift", "full"]["num_demos"], eff["lift", "full"]["demo_steps"]) == ("5", "94")
    # after the first 0.9 (step 300): 0.9 then the final 1.0 / 0.9 / 0.8, all >= 0.6
    assert (eff["lift", "full"]["held"], eff["lift", "full"]["lowest_after_80"]) == (
        "3/3",
        "0.90/0.90/0.80",
    )
    assert (eff["lift", "rad"]["held"], eff["lift", "rad"]["lowest_after_80"]) == ("-", "-")

    md = rep["markdown"]
    assert "14 runs: 12 finished, 1 unfinished, 1 crashed" in md
    assert "| lift | rad | 3/5 | 0.10 ± 0.03 |" in md
    assert "full > rad | 1.00 [1.00, 1.00] | 1.00 [1.00, 1.00] | 2 |" in md
    # area under the curve (trapezoids from (0, 0), budget 500): full 0.46 + 0.1 * final,
    # rad 0.02 + 0.1 * final
    assert final["lift", "full"]["area_mean"] == pytest.approx(0.55)
    assert final["lift", "rad"]["area_mean"] == pytest.approx(0.04)
    assert "| lift | full | 3/3 | 0.90 ± 0.03 | 0.55 ± 0.01 |" in md
    (area,) = rep["improvement_area"]
    assert (area["y"], area["p"], area["n_tasks"]) == ("rad", 1.0, 2)
    assert "| 200/500 | 0.50 |" in md and "RuntimeError: boom" in md
    assert "| lift | full | 3/3 | 0.90/0.90/0.80 |" in md

    # the CLI writes the report and every CSV; plot from the CLI too
    assert main(["report", "--runs", str(root), "--out", str(tmp_path / "rep")]) == 0
    for name in ("report.md", "runs.csv", "final_success.csv", "aggregate.csv",
                 "improvement.csv", "improvement_area.csv", "efficiency.csv"):  # fmt: skip
        assert (tmp_path / "rep" / name).exists()
    runs_csv = read_csv(tmp_path / "rep" / "runs.csv")
    assert len(runs_csv) == 14 and {r["status"] for r in runs_csv} == {
        "done",
        "unfinished",
        "crashed",
    }
    path = write_report(root, tmp_path / "rep2", num_bootstrap=100)
    assert path.read_text().startswith("# Sweep report")
    assert main(["plot", "--runs", str(root)]) == 0
    assert (root / "plots" / "lift.png").exists() and (root / "plots" / "door.csv").exists()


def test_report_and_plot_at_a_common_budget(tmp_path):
    # full ran 300 steps, rad 600: cut at 300 both count as finished, rad's curve ends at 300
    write_run(tmp_path, "lift", "full", 0, [0.0, 0.5, 1.0], elapsed=300)
    write_run(tmp_path, "lift", "rad", 0, [0.0, 0.2, 0.4, 1.0, 1.0, 1.0], elapsed=600)
    write_run(tmp_path, "lift", "rad", 1, [0.0, 0.0], budget=600, finished=False)
    rep = build_report(tmp_path, num_bootstrap=50, max_step=300)
    final = {(r["task"], r["method"]): r for r in rep["final_success"]}
    assert final["lift", "rad"]["mean"] == pytest.approx((0.0 + 0.2 + 0.4) / 3)
    assert (final["lift", "rad"]["n_finished"], final["lift", "rad"]["n_runs"]) == (1, 2)
    eff = {(r["task"], r["method"]): r for r in rep["efficiency"]}
    assert eff["lift", "rad"]["first_80"] == "not reached (0/1)"  # 1.0 only after 300
    assert eff["lift", "rad"]["wall_clock_min"] == "5.0 ± 0.0"  # 600 s pro rata
    uncut = build_report(tmp_path, num_bootstrap=50)
    assert {(r["method"], r["n_finished"]) for r in uncut["final_success"]} == {
        ("full", 1),
        ("rad", 1),
    }
    assert {r["first_80"] for r in uncut["efficiency"]} == {"300 ± 0 (1/1)", "400 ± 0 (1/1)"}
    plot_runs(tmp_path, tmp_path / "plots", max_step=300)
    rows = read_csv(tmp_path / "plots" / "lift.csv")
    assert max(int(r["step"]) for r in rows) == 300


def test_runs_of_one_method_in_different_folders_are_told_apart(tmp_path):
    # two sweeps of rad+is+vc with different settings under one report root
    for seed in (0, 1):
        write_run(tmp_path / "lr3e-4", "lift", "rad+is+vc", seed, [0.0, 1.0, 1.0])
        write_run(tmp_path / "base", "lift", "rad+is+vc", seed, [0.0, 0.0, 0.5])
    write_run(tmp_path, "lift", "rad", 0, [0.0, 0.0, 0.0])  # a sweep at the root itself
    runs = load_runs(tmp_path)
    assert [(r.label, r.seed) for r in runs] == [
        ("rad", 0),
        ("rad+is+vc [base]", 0),
        ("rad+is+vc [base]", 1),
        ("rad+is+vc [lr3e-4]", 0),
        ("rad+is+vc [lr3e-4]", 1),
    ]
    assert {r.method for r in runs} == {"rad", "rad+is+vc"}
    final = {r["method"]: r["mean"] for r in build_report(tmp_path, 50)["final_success"]}
    assert final == pytest.approx(
        {"rad": 0.0, "rad+is+vc [base]": 0.5 / 3, "rad+is+vc [lr3e-4]": 2 / 3}
    )
    (poi,) = build_report(tmp_path, 50, target="rad+is+vc [lr3e-4]")["improvement"][1:]
    assert (poi["y"], poi["p"]) == ("rad+is+vc [base]", 1.0)
    # their curves: a variant alone keeps its method's colour, two of one method take
    # colours no method has, so no two curves look alike
    from latentnn.experiments.plots import COLORS, style

    labels = list(dict.fromkeys(r.label for r in runs))
    assert style("rad", labels) == ("tab:gray", "RAD")
    assert style("rad+is+vc [base]", labels) == ("tab:purple", "RAD+IS+VC [base]")
    assert style("rad+is+vc [lr3e-4]", labels) == ("tab:brown", "RAD+IS+VC [lr3e-4]")
    assert style("full [fresh]", ["rad", "full [fresh]"]) == ("tab:red", "Ours (full) [fresh]")
    mixed = ["rad+is+vc [base]", "full [a]", "full [b]", "dreamerv2"]
    colors = [style(m, mixed)[0] for m in mixed]
    assert colors[0] == COLORS["rad+is+vc"] and len(set(colors)) == 4
    assert not set(colors[1:]) & set(COLORS.values())
    # one sweep as the root: no variant
    assert {r.label for r in load_runs(tmp_path / "base")} == {"rad+is+vc"}


def test_minutes_to_first_80_from_the_eval_clock(tmp_path):
    write_run(tmp_path, "lift", "full", 0, [0.0, 0.9, 1.0], clock=[60.0, 300.0, 420.0])
    write_run(tmp_path, "lift", "full", 1, [0.0, 0.5, 0.8], clock=[60.0, 300.0, 900.0])
    write_run(tmp_path, "lift", "rad", 0, [0.0, 0.0, 0.2])  # no clock logged
    runs = {(r.method, r.seed): r for r in load_runs(tmp_path)}
    assert runs["full", 0].first_80_minutes == pytest.approx(5.0)
    assert runs["full", 1].first_80_minutes == pytest.approx(15.0)
    assert math.isnan(runs["rad", 0].first_80_minutes)
    eff = {r["method"]: r for r in build_report(tmp_path, 50)["efficiency"]}
    assert eff["full"]["first_80_min"] == "10.0 ± 5.0 (2/2)"
    assert eff["rad"]["first_80_min"] == "-"
    # cut at 200 steps, seed 1 never reached 0.8
    cut = {r["method"]: r for r in build_report(tmp_path, 50, max_step=200)["efficiency"]}
    assert cut["full"]["first_80_min"] == "5.0 ± 0.0 (1/2)"


def test_status_tells_done_running_stopped_and_crashed_runs_apart(tmp_path, capsys):
    root = tmp_path / "sw"
    write_run(root, "lift", "full", 0, [0.0, 0.9, 1.0])
    held = write_run(root, "lift", "full", 1, [0.0, 0.5], budget=1000, finished=False)
    write_run(root, "lift", "rad", 0, [0.0, 0.0], budget=400, finished=False)
    write_run(root, "lift", "rad", 1, [0.0], budget=400, finished=False, crashed=True)
    with (held / "eval.csv").open("a") as f:  # a row cut short: the file is being rewritten
        f.write("300,0.9")
    # a run that ended at its train.stop_at_success (the main job's 0.8)
    target = write_run(root, "lift", "rad", 2, [0.0, 0.9], budget=400, finished=False)
    cfg = yaml.safe_load((target / "config.yaml").read_text())
    cfg["train"]["stop_at_success"] = 0.8
    (target / "config.yaml").write_text(yaml.safe_dump(cfg))
    with hold_run(held):
        rows = {(st.run.method, st.run.seed): st for st in collect_status(root)}
        assert main(["status", "--runs", str(root)]) == 0
    assert {k: st.state for k, st in rows.items()} == {
        ("full", 0): "done", ("full", 1): "running", ("rad", 0): "stopped",
        ("rad", 1): "crashed", ("rad", 2): "reached",
    }  # fmt: skip
    running = rows[("full", 1)]
    assert running.pid == os.getpid()
    # write_run logs 10 env steps/s: 800 steps left at step 200 of 1000
    assert running.steps_per_sec == 10.0 and running.eta_s == pytest.approx(80.0)
    assert math.isnan(rows[("rad", 0)].eta_s)  # nobody is training it
    assert 0 <= running.logged_s_ago < 600
    out = capsys.readouterr().out.splitlines()
    line = next(x for x in out if x.startswith("lift") and f"pid {os.getpid()}" in x)
    assert "200/1000 (20%)" in line and "80 s" in line and "0.50" in line
    done = next(x for x in out if "done" in x and "300/300" in x)
    assert done.split()[6:9] == ["1.00", "1.00", "200"]  # last, best, first >= 0.8
    # 300 + 200 + 200 + 100 + 200 of 300 + 1000 + 400 + 400 + 400 env steps
    assert out[-1] == (
        "5 runs: 1 done, 1 reached, 1 running, 1 stopped, 1 crashed; 40% of their env steps"
    )
    # nothing to show: one line, non-zero
    assert main(["status", "--runs", str(tmp_path / "none")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["status", "--runs", str(tmp_path / "empty")]) == 2
    assert "no runs under" in capsys.readouterr().err


def test_bonus_selectivity_before_the_first_success_and_over_the_run(tmp_path):
    # seed 0 first succeeds at step 300: rows 100-300 before it; seed 1 never succeeds
    # and the latent model's phases took 30 s + 18 s of seed 0's 120 s, 24 s of seed 1's
    phases = {0: {0: 30.0, 200: 18.0}, 1: {0: 24.0}}
    for seed, success, bonus in (
        (0, [0.0, 0.0, 0.5, 1.0], [0.9, 0.7, 0.5, 0.1]),
        (1, [0.0, 0.0, 0.0, 0.0], [0.4, 0.4, 0.2, 0.2]),
    ):
        write_run(tmp_path, "maze", "full", seed, success, bonus=bonus, model_phases=phases[seed])
    write_run(tmp_path, "maze", "rad", 0, [0.0, 0.0, 0.0, 1.0])  # logs no bonus
    runs = {(r.method, r.seed): r for r in load_runs(tmp_path)}
    assert runs["full", 0].online_bonus_before_success == pytest.approx(0.7)
    assert runs["full", 0].online_bonus_overall == pytest.approx(0.55)
    assert runs["full", 1].online_bonus_before_success == pytest.approx(0.3)
    assert math.isnan(runs["rad", 0].online_bonus_before_success)
    assert runs["full", 0].model_share == pytest.approx(0.4)
    assert runs["full", 1].model_share == pytest.approx(0.2)
    assert math.isnan(runs["rad", 0].model_share)
    rep = build_report(tmp_path, 50)
    eff = {r["method"]: r for r in rep["efficiency"]}
    assert eff["full"]["model_share"] == "0.30 ± 0.10"
    assert eff["rad"]["model_share"] == "-"
    assert "| 2.0 ± 0.0 | 0.30 ± 0.10 |" in rep["markdown"]  # beside the wall clock
    overall = f"{np.mean([0.55, 0.3]):.2f} ± {np.std([0.55, 0.3]):.2f}"
    assert eff["full"]["online_bonus_before_success"] == "0.50 ± 0.20"
    assert eff["full"]["online_bonus_overall"] == overall
    assert eff["rad"]["online_bonus_overall"] == "-"
    assert f"| maze | full | 0.50 ± 0.20 | {overall} |" in rep["markdown"]
    assert "| maze | rad |" not in rep["markdown"].split("How selective")[1]
    # cut at 200 steps: seed 0 has not succeeded yet, both its rows count
    cut = {(r.method, r.seed): r for r in load_runs(tmp_path, max_step=200)}
    assert cut["full", 0].online_bonus_before_success == pytest.approx(0.8)
    assert cut["full", 0].online_bonus_overall == pytest.approx(0.8)
    # the phase at step 200 ran after step 200: 30 s of the first 200 steps' 60 s
    assert cut["full", 0].model_share == pytest.approx(0.5)
    # the rate over training: a figure beside the eval curve, full's seeds only
    written = {p.name for p in plot_runs(tmp_path, tmp_path / "plots")}
    assert {"maze.png", "maze_bonus.png", "maze_bonus.csv"} <= written
    rows = read_csv(tmp_path / "plots" / "maze_bonus.csv")
    assert {r["method"] for r in rows} == {"full"}
    assert [float(r["mean"]) for r in rows] == pytest.approx([0.65, 0.55, 0.35, 0.15])
    assert {r["n"] for r in rows} == {"2"}


def _alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie waiting to be reaped counts as gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return not any(line.startswith("State:") and "Z" in line for line in f)
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("job", ["record_pid_and_sleep", "record_pid_and_stop_on_sigterm"])
def test_sweep_worker_does_not_outlive_a_killed_sweep(tmp_path, job):
    """A job that ignores SIGTERM's default (a training run checkpoints and returns) must not
    keep its orphaned worker waiting for the watchdog's grace (ORPHAN_GRACE_S = 120 s)."""
    import signal
    import subprocess
    import sys
    import time

    from latentnn.experiments.runner import ORPHAN_GRACE_S

    assert ORPHAN_GRACE_S > 60
    pid_file = tmp_path / "worker.pid"
    code = (
        "import multiprocessing, os, time\n"
        "from concurrent.futures import ProcessPoolExecutor\n"
        "from latentnn.experiments.runner import init_worker\n"
        f"from tests.helpers import {job}\n"
        "pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context('spawn'),\n"
        "    initializer=init_worker, initargs=(1, os.getpid(), 0.2))\n"
        f"pool.submit({job}, {str(pid_file)!r}, 120.0)\n"
        "time.sleep(120)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code], cwd=Path(__file__).parent.parent)
    try:
        deadline = time.monotonic() + 60
        while not (pid_file.exists() and pid_file.read_text()) and time.monotonic() < deadline:
            time.sleep(0.2)
        worker = int(pid_file.read_text())
        assert _alive(worker)
        parent.send_signal(signal.SIGKILL)  # the sweep dies without shutting its pool down
        parent.wait(timeout=10)
        deadline = time.monotonic() + 20
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _alive(worker)  # the watchdog's SIGTERM ended it, or its run stopped
    finally:
        parent.kill()
        if pid_file.exists() and pid_file.read_text():
            with contextlib.suppress(ProcessLookupError):
                os.kill(int(pid_file.read_text()), signal.SIGKILL)


def test_default_workers_leave_a_core_for_each_async_actor(monkeypatch):
    from latentnn.experiments import sweep

    monkeypatch.setattr(sweep.os, "sched_getaffinity", lambda pid: set(range(4)))
    assert sweep.default_workers(1) == 4
    assert sweep.default_workers(1, async_mode=True) == 2
    assert sweep.default_workers(2, async_mode=True) == 1
