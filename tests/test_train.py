import copy
import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from latentnn.checkpoint import find_checkpoint, load_state
from latentnn.errors import LatentnnError
from latentnn.run import build_trainer
from tests.helpers import cli_train_args, debug_config

CLI = [sys.executable, "-m", "latentnn.cli"]


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_loop_reaches_success_on_fake_env(tmp_path, fake_demos):
    cfg = debug_config(**{"train.method": "rad+is+vc", "train.steps": 400})
    trainer = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False)
    summary = trainer.run()
    assert summary["step"] == 400
    assert max(summary["eval_success"]) >= 0.5  # the fake task is learnable in 400 steps
    evals = read_csv(tmp_path / "run" / "eval.csv")
    assert [float(r["eval/success_rate"]) for r in evals] == summary["eval_success"]
    # wall-clock of each eval: increasing, and within the run's elapsed time
    clock = [float(r["eval/wall_clock_s"]) for r in evals]
    assert all(0 < a < b for a, b in zip(clock, clock[1:])) and clock[-1] <= summary["elapsed"]
    assert (tmp_path / "run" / "config.yaml").exists()
    import json

    demo_info = json.loads((tmp_path / "run" / "demos.json").read_text())
    assert demo_info["num_demos"] == 5 and demo_info["demo_steps"] == 25
    assert any((tmp_path / "run" / "tb").iterdir())


def test_full_trains_end_to_end_with_model_phases(tmp_path, fake_demos):
    cfg = debug_config(**{"train.method": "full", "train.steps": 400})
    assert cfg.latent.model_every == 200
    summary = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False).run()
    assert summary["step"] == 400
    assert max(summary["eval_success"]) >= 0.5
    phases = read_csv(tmp_path / "run" / "model.csv")
    # demos only before RL, then every model_every steps, none at the end of the budget
    assert [int(r["step"]) for r in phases] == [0, 200]
    assert float(phases[0]["model/num_train"]) + float(phases[0]["model/num_val"]) == 25
    rows = read_csv(tmp_path / "run" / "train.csv")
    rates = [float(r["explore/bonus_rate"]) for r in rows if r.get("explore/bonus_rate")]
    assert rates and all(0.0 <= x <= 1.0 for x in rates) and max(rates) > 0
    assert all(float(r["explore/epsilon"]) > 0 for r in rows if r.get("explore/epsilon"))


def test_the_second_phase_comes_second_phase_after_steps_after_the_first(tmp_path, fake_demos):
    cfg = debug_config(
        **{"train.method": "full", "train.steps": 300, "latent.second_phase_after": 50}
    )
    trainer = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False)
    trainer.run()
    phases = read_csv(tmp_path / "run" / "model.csv")
    # demos only, then the first online phase after 50 steps, then every model_every (200)
    assert [int(r["step"]) for r in phases] == [0, 50, 250]
    assert trainer.counters.model_phases == 3
    assert trainer.counters.last_phase_steps == 0  # the sync loop does not act in a phase


@pytest.mark.parametrize(
    "step, last_phase_steps, expected",
    [(980, 0, True), (980, 19, True), (980, 20, False), (980, 300, False), (1000, 0, False)],
)
def test_a_phase_expected_to_end_past_the_budget_is_skipped(
    tmp_path, fake_demos, step, last_phase_steps, expected
):
    cfg = debug_config(**{"train.method": "full", "train.steps": 1000})
    trainer = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False)
    c = trainer.counters
    c.step, c.last_model_step, c.model_phases = step, 500, 3  # due: 480 >= model_every 200
    c.last_phase_steps = last_phase_steps
    fitted = []
    trainer._fit_model = lambda: fitted.append(c.step)
    trainer._maybe_fit_model()
    assert fitted == ([step] if expected else [])


def test_resume_continues_counters_and_buffer(tmp_path, fake_demos):
    run = tmp_path / "run"
    cfg = debug_config(**{"train.steps": 150})
    first = build_trainer(cfg, fake_demos, run, progress=False)
    first.run()
    saved = load_state(find_checkpoint(run))
    # a second start without --resume refuses, loses nothing
    with pytest.raises(LatentnnError, match="--resume"):
        build_trainer(cfg, fake_demos, run, progress=False)
    cfg2 = debug_config(**{"train.steps": 300})
    second = build_trainer(cfg2, fake_demos, run, resume=True, progress=False)
    assert second.counters.step == saved["counters"]["step"] == 150
    assert second.counters.episode == first.counters.episode
    assert second.agent.num_updates == first.agent.num_updates
    n = second.buffer.num_demo_slots + second.buffer._filled
    assert np.array_equal(second.buffer.frames[:n], first.buffer.frames[:n])
    assert np.array_equal(second.buffer.valid, first.buffer.valid)
    for a, b in zip(second.agent.critic.parameters(), first.agent.critic.parameters()):
        assert np.array_equal(a.detach().numpy(), b.detach().numpy())
    second.run()
    assert second.counters.step == 300
    steps = [int(r["step"]) for r in read_csv(run / "train.csv")]
    assert steps == sorted(set(steps))  # no duplicated rows after the resume


def test_incompatible_checkpoint_refused(tmp_path, fake_demos):
    run = tmp_path / "run"
    build_trainer(debug_config(**{"train.steps": 30}), fake_demos, run, progress=False).run()
    other = debug_config(**{"train.steps": 60, "agent.hidden_dim": 64})
    with pytest.raises(LatentnnError, match="agent.hidden_dim"):
        build_trainer(other, fake_demos, run, resume=True, progress=False)


def test_config_diff_reads_fields_an_older_checkpoint_lacks_as_defaults():
    from latentnn.config import to_dict
    from latentnn.run import config_diff

    cfg = to_dict(debug_config())
    old = copy.deepcopy(cfg)
    del old["agent"]["critic_layernorm"], old["agent"]["encoder_chunk"]  # older release
    assert config_diff(old, cfg) == []  # plain Q heads then and now
    cfg["agent"]["critic_layernorm"] = True
    cfg["agent"]["encoder_chunk"] = 7  # a performance knob: resumable
    assert config_diff(old, cfg) == ["agent.critic_layernorm: checkpoint False vs now True"]


def test_a_config_saved_before_a_behaviour_field_reads_as_it_ran():
    """modem's frame stack, the used action dims (world models and SAC) and dreamerv2's actor
    distribution arrived with defaults that change what a run of that method does: an
    older run's config (without them) reads as it ran, so it re-reads correctly and cannot
    resume into the new behaviour unnoticed; runs of the other methods, which ignore these
    fields, still resume."""
    from latentnn.config import from_dict, make_config, to_dict
    from latentnn.run import config_diff

    now = to_dict(make_config("debug", {"env.task": "fake", "train.method": "modem"}))
    old = copy.deepcopy(now)
    del old["modem"]["frame_stack"], old["modem"]["plan_used_actions"]
    del old["dreamer"]["act_used_actions"]
    cfg = from_dict(old)
    assert cfg.modem.frame_stack == 1 and cfg.modem.plan_used_actions is False
    assert from_dict(now).modem.frame_stack == 2  # a config that has the field keeps it
    assert config_diff(old, now) == [
        "modem.frame_stack: checkpoint 1 vs now 2",
        "modem.plan_used_actions: checkpoint False vs now True",
    ]
    assert from_dict(old).dreamer.act_used_actions is True  # another method's field
    # a run of another method (here SAC's rad+is+vc) is unaffected: it still resumes
    sac_now = to_dict(make_config("debug", {"env.task": "fake"}))
    sac_old = copy.deepcopy(sac_now)
    del sac_old["modem"]["frame_stack"], sac_old["dreamer"]["act_used_actions"]
    assert config_diff(sac_old, sac_now) == []
    # SAC's used action dims: a SAC method's older run acted in all 7; a modem run's
    # config, whose agent section SAC fields do not drive, is unaffected
    del sac_old["agent"]["act_used_actions"]
    assert from_dict(sac_old).agent.act_used_actions is False
    assert config_diff(sac_old, sac_now) == ["agent.act_used_actions: checkpoint False vs now True"]
    modem_old = copy.deepcopy(now)
    del modem_old["agent"]["act_used_actions"]
    assert from_dict(modem_old).agent.act_used_actions is True
    dreamer_old = to_dict(make_config("debug", {"env.task": "fake", "train.method": "dreamerv2"}))
    del dreamer_old["dreamer"]["act_used_actions"], dreamer_old["modem"]["frame_stack"]
    del dreamer_old["dreamer"]["actor_dist"]
    assert from_dict(dreamer_old).dreamer.act_used_actions is False
    assert from_dict(dreamer_old).dreamer.actor_dist == "tanh_normal"  # DreamerV1's, as it ran
    dreamer_now = to_dict(make_config("debug", {"env.task": "fake", "train.method": "dreamerv2"}))
    assert "dreamer.actor_dist: checkpoint 'tanh_normal' vs now 'trunc_normal'" in config_diff(
        dreamer_old, dreamer_now
    )
    assert from_dict(dreamer_old).modem.frame_stack == 2


def test_cli_trains_in_subprocess_and_survives_sigterm(tmp_path, fake_demos):
    run = tmp_path / "cli-run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    args = cli_train_args(fake_demos, run, "--steps", "250")
    done = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "eval success" in done.stderr + done.stdout
    assert find_checkpoint(run) is not None
    assert int(read_csv(run / "train.csv")[-1]["step"]) == 250
    assert len(read_csv(run / "eval.csv")) >= 1

    video = tmp_path / "eval.mp4"
    res = subprocess.run(
        [*CLI, "eval", "--run-dir", str(run), "--episodes", "2", "--video", str(video)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert "success rate" in res.stdout
    import imageio.v2 as imageio

    frames = imageio.mimread(video)
    # both cameras side by side, drawn again at train.video_size (the agent saw 32 px)
    assert frames[0].shape == (256, 512, 3)
    assert len(frames) >= 2

    # a longer run stopped by SIGTERM checkpoints where it was and resumes from there
    proc = subprocess.Popen(
        cli_train_args(fake_demos, run, "--steps", "100000", "--resume"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    deadline = time.time() + 180
    while time.time() < deadline and int(read_csv(run / "train.csv")[-1]["step"]) <= 300:
        time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    step = load_state(find_checkpoint(run))["counters"]["step"]
    assert step > 250
    assert f"{step} env steps" in out


def test_cli_bad_input_one_line(tmp_path):
    bad = tmp_path / "bad.hdf5"
    bad.write_bytes(b"not an hdf5 file")
    for argv in (
        ["train", "--task", "nope", "--run-dir", str(tmp_path / "a")],
        [
            "train",
            "--task",
            "fake",
            "--preset",
            "debug",
            "--demos",
            str(bad),
            "--run-dir",
            str(tmp_path / "b"),
        ],
        [
            "collect",
            "--task",
            "fake",
            "--num-demos",
            "1",
            "--out",
            str(tmp_path / "c.hdf5"),
            "--image-size",
            "30",
        ],
    ):
        res = subprocess.run([*CLI, *argv], capture_output=True, text=True, timeout=120)
        assert res.returncode == 2
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("latentnn: error:"), res.stderr


def _phase_config(**extra):
    """``full`` whose first phase (demos only) runs exactly 30 updates."""
    cfg = debug_config(**{"train.method": "full", "train.steps": 400, "latent.max_updates": 30})
    cfg.latent.min_updates = 100_000  # no plateau stop
    for key, value in extra.items():
        setattr(cfg.train, key, value)
    return cfg


def _interrupt_phase_at(trainer, update: int, how) -> None:
    """Make ``trainer``'s model phases call ``how()`` after their update ``update``."""
    fit = trainer.model_stage.trainer.fit

    def fit_and_stop(buffer, rng, progress=None, should_stop=None, **resumable):
        def progress_and_stop(updates, m):
            progress(updates, m)
            if updates == update:
                how()

        return fit(buffer, rng, progress_and_stop, should_stop, **resumable)

    trainer.model_stage.trainer.fit = fit_and_stop


def _model_weights(trainer) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in trainer.model_stage.model.state_dict().items()}


def test_a_model_phase_stopped_by_sigterm_or_a_crash_goes_on_where_it_was_on_resume(
    tmp_path, fake_demos
):
    # the reference: the first phase uninterrupted
    ref = build_trainer(_phase_config(), fake_demos, tmp_path / "ref", progress=False)
    ref._maybe_fit_model()
    want, want_updates = _model_weights(ref), ref.model_stage.trainer.total_updates
    assert want_updates == 30

    # SIGTERM after update 5: the phase ends at once and the run checkpoints where it was
    run = tmp_path / "term"
    trainer = build_trainer(_phase_config(), fake_demos, run, progress=False)
    _interrupt_phase_at(trainer, 5, lambda: os.kill(os.getpid(), signal.SIGTERM))
    start = time.perf_counter()
    summary = trainer.run()
    assert time.perf_counter() - start < 60
    assert summary["interrupted"] and summary["step"] == 0
    assert not (run / "model.csv").exists()  # its row is written once it has ended
    assert load_state(find_checkpoint(run))["latent_phase"]["phase"]["updates"] == 5

    # a crash (no checkpoint at the end) after update 25, with a checkpoint due at every
    # offer (each 10 updates): the newest checkpoint is the one at update 20
    crash = tmp_path / "crash"
    trainer = build_trainer(
        _phase_config(checkpoint_minutes=1e-9), fake_demos, crash, progress=False
    )

    def boom():
        raise RuntimeError("power cut")

    _interrupt_phase_at(trainer, 25, boom)
    with pytest.raises(RuntimeError, match="power cut"):
        trainer.run()
    assert load_state(find_checkpoint(crash))["latent_phase"]["phase"]["updates"] == 20

    # a crash at the third env step, just after the phase ended and wrote its row: the
    # newest checkpoint is the one at its last offer (update 30, its last), so the resumed
    # run ends the phase again and writes the row once more, in place of the first
    late = tmp_path / "late"
    trainer = build_trainer(
        _phase_config(checkpoint_minutes=1e-9), fake_demos, late, progress=False
    )
    step, calls = trainer.env.step, []

    def step_then_crash(action):
        calls.append(1)
        if len(calls) == 3:
            boom()
        return step(action)

    trainer.env.step = step_then_crash
    with pytest.raises(RuntimeError, match="power cut"):
        trainer.run()
    assert len(read_csv(late / "model.csv")) == 1
    assert load_state(find_checkpoint(late))["latent_phase"]["phase"]["updates"] == 30

    for folder, done in ((run, 5), (crash, 20), (late, 30)):
        resumed = build_trainer(_phase_config(), fake_demos, folder, resume=True, progress=False)
        assert resumed.counters.last_model_step < 0 and resumed.counters.step == 0
        assert resumed.model_stage.trainer.total_updates == done
        resumed._maybe_fit_model()  # goes on from `done`: the same model as uninterrupted
        assert resumed.model_stage.trainer.total_updates == want_updates
        got = _model_weights(resumed)
        assert all(torch.equal(got[k], want[k]) for k in want)
        assert resumed.counters.last_model_step == 0 and resumed._phase is None
        resumed.logger.close()
        phases = read_csv(folder / "model.csv")
        assert [(r["step"], float(r["model/updates"])) for r in phases] == [("0", 30.0)]
        assert phases[0]["model/stop_reason"] == "0.0"  # max_updates


def test_full_with_the_release_recipe_end_to_end(tmp_path, fake_demos):
    cfg = debug_config(
        **{
            "train.method": "full",
            "train.steps": 300,
            "latent.recipe": "release",
            # the recipe's 300 / 5000 are for real runs; keep the test short
            "latent.model_every": 150,
            "latent.max_updates": 40,
        }
    )
    assert cfg.explore.match == "release" and cfg.latent.stop_mse == 0.01
    summary = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False).run()
    assert summary["step"] == 300
    phases = read_csv(tmp_path / "run" / "model.csv")
    assert [int(r["step"]) for r in phases] == [0, 150]
    # each phase ended by the MSE rule (index 2) or the cap (index 0), never by a plateau
    assert {r["model/stop_reason"] for r in phases} <= {"0.0", "2.0"}
    assert all(1 <= float(r["model/updates"]) <= 40 for r in phases)
    rows = read_csv(tmp_path / "run" / "train.csv")
    online = [
        float(r["explore/online_bonus_rate"]) for r in rows if r.get("explore/online_bonus_rate")
    ]
    demo = [float(r["explore/demo_bonus_rate"]) for r in rows if r.get("explore/demo_bonus_rate")]
    assert online and demo and all(0.0 <= x <= 1.0 for x in online + demo)


def test_an_evaluation_is_abandoned_between_episodes_when_asked_to_stop():
    from latentnn.envs import make_env
    from latentnn.train import evaluate
    from tests.helpers import make_agent

    cfg = debug_config()
    env, agent = make_env("fake", image_size=32, seed=0), make_agent(cfg)
    asked = []

    def should_stop() -> bool:
        asked.append(1)
        return len(asked) > 3  # stop before the 4th of 100 episodes

    done = []
    assert evaluate(env, agent, 100, 0, progress=done.append, should_stop=should_stop) is None
    assert done == [1, 2, 3]  # three whole episodes ran, then nothing was recorded
    full = evaluate(env, agent, 3, 0, should_stop=lambda: False)
    assert full is not None and 0.0 <= full["eval/success_rate"] <= 1.0


def test_checkpoint_minutes_bounds_the_wall_clock_a_crash_can_lose(
    tmp_path, fake_demos, monkeypatch
):
    trainers, saved_at = {}, {}
    for minutes in (1e-9, 0.0):  # at every episode end / never by time
        cfg = debug_config(
            **{
                "train.steps": 120,
                "train.checkpoint_every": 10**6,  # never by steps
                "train.checkpoint_minutes": minutes,
            }
        )
        run = tmp_path / f"run{minutes}"
        trainer = trainers[minutes] = build_trainer(cfg, fake_demos, run, progress=False)
        steps, save = saved_at.setdefault(minutes, []), trainer.checkpoint

        def counting_checkpoint(steps=steps, save=save, trainer=trainer):
            steps.append(trainer.counters.step)
            save()

        monkeypatch.setattr(trainer, "checkpoint", counting_checkpoint)
        trainer.run()
        assert load_state(find_checkpoint(run))["counters"]["step"] == 120
    periodic = saved_at[1e-9]
    assert len(periodic) > 3 and periodic == sorted(periodic) and periodic[0] < 120
    assert saved_at[0.0] == [120]  # only the one at the end of the budget
    # writing checkpoints changes nothing in a sync run
    a, b = (trainers[m].agent.critic.parameters() for m in (1e-9, 0.0))
    assert all(np.array_equal(x.detach().numpy(), y.detach().numpy()) for x, y in zip(a, b))


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_release_protocol_evals_beside_our_own_and_across_a_resume(tmp_path, fake_demos, mode):
    """``train.release_eval_every``: n episodes at the first episode end at or after each
    multiple of the interval, in eval_release.csv; the run's own evals are unchanged;
    a resumed run goes on with the next multiple; ``report --eval release`` reads them."""
    from latentnn.experiments.report import build_report

    every, n = 40, 3
    common = {"train.release_eval_every": every, "train.release_eval_episodes": n}
    if mode == "async":
        common.update({"train.mode": "async", "train.num_threads": 1})
    run = tmp_path / "run"
    build_trainer(
        debug_config(**{"train.steps": 100, **common}), fake_demos, run, progress=False
    ).run()
    first = read_csv(run / "eval_release.csv")
    cfg2 = debug_config(**{"train.steps": 200, **common})
    second = build_trainer(cfg2, fake_demos, run, resume=True, progress=False)
    second.run()
    rows = read_csv(run / "eval_release.csv")
    assert rows[: len(first)] == first and len(rows) > len(first) >= 2
    steps = [int(r["step"]) for r in rows]
    multiples = [s // every for s in steps]
    assert multiples == sorted(set(multiples))  # one eval per multiple, none repeated
    max_len = cfg2.env.max_steps
    assert all(s % every < max_len for s in steps)  # at the first episode end after one
    assert all(0.0 <= float(r["eval_release/success_rate"]) <= 1.0 for r in rows)
    assert second.counters.release_evals == multiples[-1]
    ours = read_csv(run / "eval.csv")  # our own schedule: every eval_every episodes
    assert [int(float(r["eval/episode"])) for r in ours] == [
        cfg2.train.eval_every * (i + 1) for i in range(len(ours))
    ]
    rep = build_report(run, num_bootstrap=50, evals="release")
    last3 = np.mean([float(r["eval_release/success_rate"]) for r in rows[-3:]])
    assert rep["runs"][0]["final_success"] == pytest.approx(last3)
    assert "release protocol" in rep["markdown"]


def test_release_protocol_evals_leave_training_unchanged(tmp_path, fake_demos):
    """Evaluations run on a fork of torch's random state: with a planner that samples
    while it evaluates (modem's MPPI), a run with extra evaluations trains the same."""
    from latentnn.config import make_config

    params = []
    for every in (0, 50):
        cfg = make_config(
            "debug",
            {
                "env.task": "fake",
                "train.method": "modem",
                "train.steps": 150,
                "train.release_eval_every": every,
                "train.release_eval_episodes": 2,
            },
        )
        trainer = build_trainer(cfg, fake_demos, tmp_path / f"run{every}", progress=False)
        trainer.run()
        params.append([p.detach().clone() for p in trainer.agent.model.parameters()])
    assert (tmp_path / "run50" / "eval_release.csv").exists()
    assert not (tmp_path / "run0" / "eval_release.csv").exists()
    assert all(torch.equal(a, b) for a, b in zip(*params))


def test_averaged_policy_evaluated_beside_the_online_one_on_the_same_episodes(tmp_path, fake_demos):
    """``train.eval_average_beside``: eval.csv is what a run without averaging writes, and
    eval_average.csv what a run evaluating only with the averaged networks writes (sync
    runs are bit-reproducible and evaluations do not touch training); ``report --eval
    average`` reads it."""
    from latentnn.experiments.report import build_report

    def run(name: str, **overrides) -> None:
        cfg = debug_config(
            **{
                "train.steps": 160,
                "train.eval_every": 3,
                "agent.actor_update_every": 1,
                **overrides,
            }
        )
        build_trainer(cfg, fake_demos, tmp_path / name, progress=False).run()

    def evals(name: str, ns: str = "eval") -> list[tuple[int, float, float]]:
        rows = read_csv(tmp_path / name / f"{ns}.csv")
        return [
            (int(r["step"]), float(r[f"{ns}/success_rate"]), float(r[f"{ns}/return"])) for r in rows
        ]

    avg = {"agent.eval_average_tau": 0.05}
    run("online")
    run("averaged", **avg)
    run("both", **avg, **{"train.eval_average_beside": True})
    online, averaged = evals("online"), evals("averaged")
    assert online != averaged and len(online) >= 2  # the two policies act differently
    assert evals("both") == online
    assert evals("both", "eval_average") == averaged
    rep = build_report(tmp_path / "both", num_bootstrap=50, evals="average")
    last3 = np.mean([s for _, s, _ in averaged[-3:]])
    assert rep["runs"][0]["final_success"] == pytest.approx(last3)
    assert "averaged policy" in rep["markdown"]
    with pytest.raises(LatentnnError, match="eval_average_tau > 0"):
        debug_config(**{"train.eval_average_beside": True})


def test_an_averaged_eval_abandoned_on_stop_records_neither(tmp_path, fake_demos, monkeypatch):
    """Both evaluations of a point are recorded or neither: a resumed run evaluates that
    point again, so eval.csv and eval_average.csv stay paired row by row."""
    cfg = debug_config(
        **{"train.steps": 40, "agent.eval_average_tau": 0.05, "train.eval_average_beside": True}
    )
    trainer = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False)
    trainer._evaluate()
    assert trainer.counters.num_evals == 1
    play = trainer._play  # stopped during the averaged policy's episodes

    def abandoned(*args, averaged: bool = False, **kwargs):
        return None if averaged else play(*args, averaged=averaged, **kwargs)

    monkeypatch.setattr(trainer, "_play", abandoned)
    trainer._evaluate()
    assert trainer.counters.num_evals == 1
    for ns in ("eval", "eval_average"):
        assert len(read_csv(tmp_path / "run" / f"{ns}.csv")) == 1


def test_training_reset_seeds_never_replay_an_evaluation_start():
    from latentnn.train import EVAL_SEED_BASE, RELEASE_EVAL_SEED_BASE, train_reset_seed

    assert train_reset_seed(0, 5) == 5 and train_reset_seed(9, 7) == 9 * 100_003 + 7  # as before
    evals = set(range(EVAL_SEED_BASE, EVAL_SEED_BASE + 1000 * 2000, 1000))  # 2000 evals
    evals |= set(range(RELEASE_EVAL_SEED_BASE, RELEASE_EVAL_SEED_BASE + 1000 * 2000, 1000))
    eval_seeds = {s + i for s in evals for i in range(20)}  # 20 episodes each
    train = {train_reset_seed(s, e) for s in range(100) for e in range(20_000)}
    assert len(train) == 100 * 20_000  # no two training episodes share a start
    assert not train & eval_seeds
    assert max(train) < 2**32  # still a valid seed for a legacy numpy generator
