"""The asynchronous actor/learner loop (latentnn/parallel) on the fake env."""

import copy
import os
import signal
import subprocess
import time

import numpy as np
import pytest
import torch

from latentnn.checkpoint import find_checkpoint, load_state
from latentnn.demos.io import load_demos
from latentnn.parallel.weights import WeightBoard
from latentnn.run import build_trainer
from tests.helpers import cli_train_args, debug_config
from tests.test_train import read_csv


def async_config(**overrides):
    # eval_lead 0: the learner pays exactly what it owes (the lead has its own test)
    return debug_config(
        **{"train.mode": "async", "train.num_threads": 1, "train.eval_lead": 0, **overrides}
    )


def online_versions(trainer) -> np.ndarray:
    """Policy versions of the online transitions, in the order they were acted."""
    buf = trainer.buffer
    ring = slice(buf.num_demo_slots, buf.num_demo_slots + buf._filled)
    return buf.policy_version[ring][buf.valid[ring]]


def test_async_learns_the_fake_task_and_holds_the_update_ratio(tmp_path, fake_demos):
    steps, max_lag = 600, 10
    cfg = async_config(**{"train.steps": steps, "train.max_lag": max_lag, "train.log_every": 200})
    trainer = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False)
    summary = trainer.run()
    assert summary["step"] == steps and not summary["interrupted"]
    # the same bar as the sync loop's test on this task (test_train.py)
    assert max(summary["eval_success"]) >= 0.5
    # every step owed one update, and the learner paid them all
    assert trainer.agent.num_updates == steps
    versions = online_versions(trainer)
    assert len(versions) == steps == trainer.buffer.num_online
    # weights reach the actor: the policy version rises through the run, newest-only
    assert np.all(np.diff(versions) >= 0) and versions[-1] > versions[0] + steps // 2
    # max_lag: when the actor took its k-th step (1-based) the learner had done at least
    # k - 1 - max_lag of the k - 1 updates owed (one more for the step in hand)
    k = np.arange(1, steps + 1)
    assert np.all(versions >= k - 1 - max_lag - 1)
    rows = read_csv(tmp_path / "run" / "train.csv")
    ratios = [float(r["time/updates_per_step"]) for r in rows if r.get("time/updates_per_step")]
    assert len(ratios) >= 3 and all(abs(r - 1.0) <= 0.1 for r in ratios)
    lags = [float(r["time/policy_lag"]) for r in rows if r.get("time/policy_lag")]
    assert lags and max(lags) <= max_lag + 2


def test_async_fractional_ratio_without_max_lag(tmp_path, fake_demos):
    # updates_per_step 0.5 and an actor that never waits: the learner still pays what it owes
    cfg = async_config(**{"train.steps": 300, "train.max_lag": 0, "train.updates_per_step": 0.5})
    trainer = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False)
    assert trainer.run()["step"] == 300
    assert trainer.agent.num_updates == 150


@pytest.mark.parametrize("pause", [False, True], ids=["free", "paused"])
def test_a_model_phase_does_not_stop_the_actor_unless_paused(tmp_path, fake_demos, pause):
    # phases of 150 latent updates: the actor keeps stepping through them (steps the learner
    # takes in during a phase owe no SAC updates); paused, it steps at most max_lag more.
    # The first phase (step 0, demos only) always runs before acting starts.
    cfg = async_config(
        **{
            "train.method": "full",
            "train.steps": 300,
            "train.max_lag": 10,
            "train.pause_for_model": pause,
            "latent.max_updates": 150,
            "latent.model_every": 100,
        }
    )
    cfg.latent.min_updates = 150  # no early plateau stop
    trainer = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False)
    assert trainer.run()["step"] == 300
    c = trainer.counters
    phases = read_csv(tmp_path / "run" / "model.csv")
    assert len(phases) >= 2
    assert int(phases[0]["step"]) == 0 and int(phases[1]["step"]) >= 100
    assert c.model_phases == len(phases)
    if pause:
        assert c.unowed_steps <= 11 * (len(phases) - 1)
        assert c.last_phase_steps <= 11
    else:
        assert c.unowed_steps >= 50
        # the env steps the last phase spanned: what the next one is expected to span
        assert 0 < c.last_phase_steps <= c.unowed_steps
    assert trainer.agent.num_updates == 300 - c.unowed_steps


def test_an_async_model_phase_that_crashed_goes_on_from_its_checkpoint(tmp_path, fake_demos):
    # a checkpoint is due at every offer (each 10 latent updates) while the actor acts on;
    # the learner crashes after update 60 of the second phase
    cfg = async_config(
        **{
            "train.method": "full",
            "train.steps": 300,
            "train.max_lag": 10,
            "train.checkpoint_minutes": 1e-9,
            "train.eval_every": 10**6,  # no evaluation the actor owes, which would hold it
            "latent.max_updates": 80,
            "latent.model_every": 100,
        }
    )
    cfg.latent.min_updates = 1000  # no plateau stop
    run = tmp_path / "run"
    trainer = build_trainer(copy.deepcopy(cfg), fake_demos, run, progress=False)
    fit = trainer.model_stage.trainer.fit

    def fit_then_crash(buffer, rng, progress=None, should_stop=None, **resumable):
        def crash_in_second_phase(updates, m):
            progress(updates, m)  # the learner takes in the actor's steps here
            if trainer.counters.last_model_step >= 0 and updates == 60:
                raise RuntimeError("power cut")

        return fit(buffer, rng, crash_in_second_phase, should_stop, **resumable)

    trainer.model_stage.trainer.fit = fit_then_crash
    with pytest.raises(RuntimeError, match="power cut"):
        trainer.run()
    saved = load_state(find_checkpoint(run))
    assert saved["counters"]["last_model_step"] == 0
    # the last offer before the crash: update 50
    assert saved["latent_phase"]["phase"]["updates"] == 50
    assert saved["model"]["total_updates"] == 80 + 50
    assert saved["counters"]["unowed_steps"] > 0  # the actor acted on during the phase
    resumed = build_trainer(copy.deepcopy(cfg), fake_demos, run, resume=True, progress=False)
    assert resumed.run()["step"] == 300
    phases = read_csv(run / "model.csv")
    # the first phase, then the second once (80 updates in all), then the ones after it
    assert int(phases[0]["step"]) == 0 and int(phases[1]["step"]) >= 100
    assert all(float(r["model/updates"]) == 80 for r in phases)
    assert resumed.model_stage.trainer.total_updates == 80 * len(phases)


def test_kill_9_during_async_run_then_resume(tmp_path, fake_demos):
    run = tmp_path / "run"
    args = cli_train_args(
        fake_demos, run, "--train.mode", "async", "--train.checkpoint-every", "50"
    )
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [*args, "--steps", "100000"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.time() + 180
        while time.time() < deadline:
            ckpt = find_checkpoint(run)
            if ckpt is not None and load_state(ckpt)["counters"]["step"] >= 100:
                break
            time.sleep(0.5)
        actor = _children(proc.pid)
        assert actor, "the async run has an actor process"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        # the actor notices that its learner is gone and ends by itself
        deadline = time.time() + 30
        while time.time() < deadline and any(_alive(p) for p in actor):
            time.sleep(0.2)
        assert not any(_alive(p) for p in actor)
    finally:
        if proc.poll() is None:
            proc.kill()
    killed_at = load_state(find_checkpoint(run))["counters"]["step"]
    assert killed_at >= 100
    done = subprocess.run(
        [*args, "--steps", str(killed_at + 50), "--resume"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    state = load_state(find_checkpoint(run))
    c = state["counters"]
    assert c["step"] == killed_at + 50
    # counters agree with the buffer: one online transition per env step, and no
    # demonstration frame lost
    valid = np.load(find_checkpoint(run) / "replay_valid.npy")
    frames = np.load(find_checkpoint(run) / "replay_frames.npy", mmap_mode="r")
    demos, _ = load_demos(fake_demos, image_size=32, task="fake")
    n_demo_slots = sum(ep.length + 1 for ep in demos)
    assert int(valid[n_demo_slots:].sum()) == c["step"]
    assert np.array_equal(frames[:n_demo_slots], np.concatenate([ep.obs for ep in demos]))
    assert state["agent"]["num_updates"] == c["step"]


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_weight_board_is_newest_only_and_whole():
    import multiprocessing as mp

    src = torch.nn.Linear(4, 3)
    dst = torch.nn.Linear(4, 3)
    board = WeightBoard({"net": src}, mp.get_context("spawn"))
    assert board.pull({"net": dst}, -1) == -1  # nothing published yet: version -1 kept
    for version in (1, 2, 3):
        with torch.no_grad():
            src.weight.fill_(float(version))
        board.publish({"net": src}, version)
    # three publications, one read: the reader gets the newest, never an older copy
    assert board.pull({"net": dst}, -1) == 3
    assert torch.equal(dst.weight, src.weight) and torch.equal(dst.bias, src.bias)
    with torch.no_grad():
        dst.weight.zero_()
    assert board.pull({"net": dst}, 3) == 3  # same version: no copy
    assert float(dst.weight.detach().abs().sum()) == 0.0


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_stop_at_success_ends_the_run_at_the_first_eval_that_reaches_it(tmp_path, fake_demos, mode):
    cfg = async_config(**{"train.mode": mode, "train.steps": 5000, "train.stop_at_success": 0.5})
    trainer = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False)
    summary = trainer.run()
    assert summary["reached_target"] and not summary["interrupted"]
    # ends at the first eval >= 0.5 (the fake task needs a few hundred steps), not the budget
    assert summary["eval_success"][-1] >= 0.5 and max(summary["eval_success"][:-1] + [0]) < 0.5
    assert summary["step"] == summary["eval_step"][-1] < 5000
    assert load_state(find_checkpoint(tmp_path / "run"))["counters"]["step"] == summary["step"]


def test_eval_lead_lets_the_learner_bank_updates_only_while_the_actor_evaluates(
    tmp_path, fake_demos
):
    # long evals (30 episodes of up to 20 steps) and a learner that is allowed 40 updates
    # ahead while they last: it pays every owed update and never more than 40 extra
    cfg = async_config(
        **{
            "train.steps": 300,
            "train.num_eval_episodes": 30,
            "train.eval_lead": 40,
            "train.max_lag": 5,
        }
    )
    trainer = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False)
    assert trainer.run()["step"] == 300
    assert 300 <= trainer.agent.num_updates <= 340
    versions = online_versions(trainer)
    assert np.all(np.diff(versions) >= 0)


def test_sigterm_to_the_process_group_stops_an_async_run_cleanly(tmp_path, fake_demos):
    # as from a terminal's Ctrl-C or a service manager: both processes get the signal; the
    # actor stops acting, the learner checkpoints and exits with 130 (not "actor failed")
    run = tmp_path / "run"
    args = cli_train_args(fake_demos, run, "--train.mode", "async", "--steps", "100000")
    proc = subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        deadline = time.time() + 180
        while time.time() < deadline and not (run / "eval.csv").exists():
            time.sleep(0.5)
        os.killpg(proc.pid, signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "interrupted, checkpoint saved" in out and "actor" not in err
    assert load_state(find_checkpoint(run))["counters"]["step"] > 0


def test_async_checkpoints_wait_for_the_evaluations_of_their_episode_end(
    tmp_path, fake_demos, monkeypatch
):
    """A checkpoint taken before the actor's evaluation of an episode end came in would
    have a resumed run evaluate that point again: every checkpoint comes after them (the
    run's own, the averaged policy's beside it, the release protocol's)."""
    every, release = 2, 50
    cfg = async_config(
        **{
            "train.steps": 240,
            "train.eval_every": every,
            "train.checkpoint_every": 10**6,
            "train.checkpoint_minutes": 1e-9,  # one at every episode end it may
            "train.release_eval_every": release,
            "train.release_eval_episodes": 2,
            "agent.eval_average_tau": 0.05,
            "train.eval_average_beside": True,
        }
    )
    trainer = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False)
    seen, save = [], trainer.checkpoint

    def recording_checkpoint():
        c = trainer.counters
        averaged = tmp_path / "run" / "eval_average.csv"
        n_averaged = len(read_csv(averaged)) if averaged.exists() else 0
        seen.append((c.episode, c.num_evals, trainer._evals_owed, n_averaged))
        save()

    monkeypatch.setattr(trainer, "checkpoint", recording_checkpoint)
    trainer.run()
    assert len(seen) > 5
    for episode, num_evals, owed, n_averaged in seen:
        assert owed == 0 and num_evals == episode // every == n_averaged
    assert trainer.counters.release_evals == len(read_csv(tmp_path / "run" / "eval_release.csv"))
    ours, averaged = (read_csv(tmp_path / "run" / f"{ns}.csv") for ns in ("eval", "eval_average"))
    assert [r["step"] for r in averaged] == [r["step"] for r in ours] and len(ours) > 5
    # each pair played the same weights (the averaged pair of the online eval's pull)
    versions = [
        (r["eval/policy_version"], a["eval_average/policy_version"]) for r, a in zip(ours, averaged)
    ]
    assert all(o == a for o, a in versions) and float(versions[-1][0]) > 0
