"""``latentnn bench``: throughput of every part of a run, measured on this machine.

One function per section; each yields ``Figure`` rows (bench_output.py) and
appends a line to ``notes`` for anything it had to skip:

  env      env steps/s per task, 1 and 2 cameras, image size, fast/full rendering
  sac      SAC updates/s per preset: fp32 and the fast path (channels_last, + bf16 where
           native), CPU (and CUDA)
  latent   latent-model updates/s (``ModelTrainer.update``), same grid
  explore  ms per batch of the exploration reward vs the number of demo states
  replay   replay bytes per transition and GiB per 100k transitions
  loop     the whole training loop's env steps/s per method (``build_trainer``)
  baselines  coder, modem and dreamerv2: updates/s and acts/s (modem: MPPI plans) per preset

Timing helpers come from the one-off scripts in ``benchmarks/`` (loaded by path:
that folder is not a package).
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import io
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from types import ModuleType

import numpy as np
import torch

from latentnn.config import make_config, value_bounds
from latentnn.envs import TASKS
from latentnn.errors import LatentnnError
from latentnn.experiments.bench_output import (
    Figure,
    table_header,
    table_row,
    write_csv,
    write_markdown,
)
from latentnn.experiments.bench_settings import BenchSettings
from latentnn.replay import ReplayBuffer
from latentnn.runtime import autocast_dtype, cpu_supports_bf16

BENCHMARKS_DIR = Path(__file__).resolve().parents[2] / "benchmarks"
ACTION_DIM = 7
DEMO_LENGTH = 50  # steps per synthetic demo trajectory in the explore section

SECTION_DOCS = {
    "env": "Env steps/s with small random actions (reset excluded). `1 cam` renders camera 0 "
    "only (robosuite: an env built with that camera alone; PointMaze, fake: a subclass whose "
    "render skips camera 1). Render `fast`: shadows, reflections and anti-aliasing off "
    "(latentnn's default); `full`: all on (robosuite's default).",
    "sac": "One SAC update (critic + every 2nd actor/target update) on a random batch of the "
    "preset's size; `bf16+cl` = bf16 autocast + channels_last (`fp32+cl` on a CPU "
    "without native bf16, as training runs there).",
    "latent": "One `ModelTrainer.update` (gather + loss + backward + Adam) at the preset's "
    "latent batch size.",
    "explore": "`nearest`: exact nearest demo state of each o' latent. `hook, encode o'`: the "
    "full `ExplorationReward` call encoding every o'; `hook, cached`: with every o' latent "
    "cached (the steady state of a model phase); `hook, 3-step`: cached, "
    "for a 3-step batch, the bonus of each of its steps (`--replay.n-step 3`).",
    "replay": "`ReplayBuffer.bytes_per_transition()`: one frame (6 x H x W bytes) plus action, "
    "reward, terminated and valid; each episode stores one extra frame.",
    "baselines": "One `update` of each baseline agent on a random batch of the preset's size "
    "(modem, dreamerv2: sequences of the stated steps) and one `act` on one observation "
    "(modem: one MPPI planning call at the longest horizon; dreamerv2: an RSSM filter step "
    "and the actor).",
    "loop": "`build_trainer(...).run()` with evaluation and periodic checkpoints off; the rate "
    "counts from the end of the first latent-model fit (method `full`) to the last env step. "
    "`initial model fit` is that first fit alone.",
}


# ---- helpers from benchmarks/ ---------------------------------------------------
def _script(name: str) -> ModuleType:
    """Import ``benchmarks/<name>.py`` by path (once)."""
    key = f"latentnn_benchmarks_{name}"
    if key in sys.modules:
        return sys.modules[key]
    path = BENCHMARKS_DIR / f"{name}.py"
    if not path.exists():
        raise LatentnnError(
            f"latentnn bench uses {path}, which is missing: run it from a source checkout "
            "(pip install -e .)"
        )
    spec = importlib.util.spec_from_file_location(key, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[key] = module
    spec.loader.exec_module(module)
    return module


def timeit(fn: Callable[[], object], repeats: int, warmup: int = 1):
    """(median, min, max) ms of ``fn()`` (benchmarks/explore_cost.py)."""
    return _script("explore_cost").timeit(fn, repeats, warmup)


def random_batch(batch_size: int, image_size: int, device: torch.device, seed: int = 0):
    """A Batch of random uint8 frames [B, 6, S, S] (o' = o; the cost does not depend on it)."""
    g = torch.Generator().manual_seed(seed)
    shape = (batch_size, 6, image_size, image_size)
    frames = torch.randint(0, 256, shape, dtype=torch.uint8, generator=g)
    batch = _script("explore_cost").make_batch(frames, torch.arange(batch_size) * 7)
    return replace(batch, **{k: v.to(device) for k, v in vars(batch).items() if v is not None})


def with_steps(batch, n: int, seed: int = 1):
    """``batch`` as an n-step batch whose ``StepWindow`` holds n random steps per row
    (slots index + 0 .. n - 1, every step summed; step 0's o' is the batch's)."""
    from latentnn.replay import StepWindow

    g = torch.Generator().manual_seed(seed)
    later = torch.randint(0, 256, (n - 1, *batch.next_obs.shape), dtype=torch.uint8, generator=g)
    b, dev = batch.index.numel(), batch.index.device
    steps = torch.arange(n, device=dev)
    return replace(
        batch,
        steps=StepWindow(
            index=batch.index[None] + steps[:, None],
            next_obs=torch.cat([batch.next_obs[None], later.to(dev)]),
            reward=-torch.ones(n, b, device=dev),
            terminated=torch.zeros(n, b, device=dev),
            discount=(0.99 ** steps.float())[:, None].expand(n, b),
        ),
    )


def compute_paths(notes: list[str]) -> list[tuple[torch.device, bool]]:
    """(device, fast) pairs: CPU plain fp32 and the fast path (channels_last, with bf16
    autocast where the CPU has native bf16, as training runs it), then CUDA if present."""
    if not cpu_supports_bf16():
        notes.append(
            "this CPU has no native bf16: its fast path is fp32 + channels_last, as in "
            "training (runtime.make_runtime; emulated bf16 is slower than fp32)"
        )
    paths = [(torch.device("cpu"), False), (torch.device("cpu"), True)]
    if torch.cuda.is_available():
        paths += [(torch.device("cuda"), False), (torch.device("cuda"), True)]
    return paths


def _path_name(device: torch.device, fast: bool) -> str:
    if not fast:
        return f"{device.type} fp32"
    return f"{device.type} {'bf16' if autocast_dtype(device, fast) else 'fp32'}+cl"


def _synced(fn: Callable[[], object], device: torch.device) -> Callable[[], None]:
    def run() -> None:
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()

    return run


# ---- env ------------------------------------------------------------------------
def _task_class(task: str) -> type:
    module, cls_name, _ = TASKS[task]
    return getattr(importlib.import_module(module), cls_name)  # LatentnnError if missing


def _pointmaze_top_camera(self) -> list[np.ndarray]:
    # PointMazeEnv._render_cameras with only its first (whole-maze) camera
    cam = self._cameras[0]
    cam.lookat[:] = 0.0
    self.model.vis.global_.fovy = self.top_extent
    self._renderer.update_scene(self.data, camera=cam)
    return [self._renderer.render()]


def one_camera_class(cls: type) -> type:
    """A subclass of task class ``cls`` that renders camera 0 only."""
    attrs: dict = {"camera_names": cls.camera_names[:1]}
    if hasattr(cls, "robosuite_cls"):
        pass  # robosuite renders exactly the cameras it was built with
    elif cls.task.startswith("pointmaze"):
        attrs["_render_cameras"] = _pointmaze_top_camera
    elif cls.task == "fake":
        attrs["_render_cameras"] = lambda self: [self._draw(np.zeros(2), 1.1, self.image_size)]
    else:
        raise LatentnnError(f"bench: no one-camera variant of task {cls.task!r}")
    return type(f"{cls.__name__}OneCamera", (cls,), attrs)


def render_modes(cls: type) -> dict[str, dict]:
    if hasattr(cls, "robosuite_cls"):
        modes = _script("env_speed").MODES
        return {"fast": modes["fast"], "full": modes["default"]}
    return {"default": {}}


def env_rate(env, steps: int, repeats: int) -> tuple[float, float, float]:
    """(median, min, max) ms of ``steps`` env steps with small random actions."""
    rng = np.random.default_rng(0)
    env.reset(seed=0)

    def run() -> None:
        for _ in range(steps):
            env.step(rng.uniform(-0.3, 0.3, ACTION_DIM).astype(np.float32))

    return timeit(run, repeats, warmup=1)


def bench_env(s: BenchSettings, notes: list[str]) -> Iterator[Figure]:
    for task in s.env_tasks:
        try:
            cls = _task_class(task)
        except LatentnnError as e:
            notes.append(f"env {task}: skipped ({e})")
            continue
        modes = render_modes(cls)
        if len(modes) == 1:
            notes.append(f"env {task}: no rendering switches, measured once")
        for size in s.image_sizes:
            for mode, kwargs in modes.items():
                for cams, c in ((1, one_camera_class(cls)), (2, cls)):
                    try:
                        env = c(image_size=size, max_steps=10**6, seed=0, **kwargs)
                    except LatentnnError as e:
                        notes.append(f"env {task} {size}px {mode}: skipped ({e})")
                        break
                    ms = env_rate(env, s.env_steps, s.repeats)
                    env.close()
                    setting = f"{size}px, {cams} cam, {mode} render"
                    yield Figure.rate("env", task, setting, ms, s.env_steps, "steps/s", s.repeats)


# ---- sac --------------------------------------------------------------------------
def sac_agent(
    preset: str,
    device: torch.device,
    fast: bool,
    encoder_chunk: int = 0,
    overrides: dict | None = None,
):
    """A seeded rad+is+vc agent of ``preset`` for the fake task's [6, S, S] frames, fp32 or
    the fast path (channels_last, bf16 autocast where native); also update_speed.py's and
    update_compile.py's (``overrides``: more config fields, e.g. agent.compile)."""
    from latentnn.agent.sac import SACAgent

    cfg = make_config(
        preset,
        {
            "env.task": "fake",
            "train.method": "rad+is+vc",
            "agent.encoder_chunk": encoder_chunk,
            **(overrides or {}),
        },
    )
    size = cfg.env.image_size
    torch.manual_seed(0)
    return SACAgent(
        cfg.agent,
        (6, size, size),
        ACTION_DIM,
        cfg.env.crop_size,
        value_bounds(cfg),
        device,
        autocast_dtype=autocast_dtype(device, fast),
        channels_last=fast,
    )


def bench_sac(s: BenchSettings, notes: list[str]) -> Iterator[Figure]:
    # benchmarks/update_speed.py picks CUDA when present, so it cannot time the CPU
    # paths on a GPU machine; this builds the agent per device.
    from latentnn.agent.sac import CPU_ENCODER_CHUNK

    for preset in s.presets:
        cfg = make_config(preset, {"env.task": "fake"})
        size, b = cfg.env.image_size, cfg.replay.batch_size
        for device, fast in compute_paths(notes):
            # on CPU, where a batch is split into encoder blocks, also one pass over it
            chunks = (0, b) if device.type == "cpu" and b > CPU_ENCODER_CHUNK else (0,)
            for chunk in chunks:
                agent = sac_agent(preset, device, fast, chunk)
                batch = random_batch(b, size, device)
                n = s.updates_per_repeat

                def updates(agent=agent, batch=batch, n=n) -> None:
                    for i in range(n):
                        agent.update(batch, i)

                # 2 warm-up calls: oneDNN picks its kernels on first use
                ms = timeit(_synced(updates, device), s.repeats, warmup=2)
                rows = agent.encoder_blocks(b)[0].stop
                blocks = "one encoder pass" if rows == b else f"encoder blocks of {rows}"
                setting = f"{_path_name(device, fast)}, batch {b}, {size}px, {blocks}"
                yield Figure.rate("sac", preset, setting, ms, n, "updates/s", s.repeats)


# ---- latent -----------------------------------------------------------------------
def bench_latent(s: BenchSettings, notes: list[str]) -> Iterator[Figure]:
    from latentnn.latent.model import LatentModel
    from latentnn.latent.trainer import ModelTrainer

    latent_speed = _script("latent_speed")
    for preset in s.presets:
        cfg = make_config(preset, {"env.task": "fake"})
        size, crop, bs = cfg.env.image_size, cfg.env.crop_size, cfg.latent.batch_size
        buf = latent_speed.random_buffer(size, n=s.latent_buffer)
        for device, fast in compute_paths(notes):
            torch.manual_seed(0)
            model = LatentModel(cfg.latent, (6, size, size), crop, ACTION_DIM)
            dtype = autocast_dtype(device, fast)
            trainer = ModelTrainer(model, cfg.latent, device, dtype, channels_last=fast)
            secs = latent_speed.time_updates(trainer, buf, bs, 1, s.repeats)
            setting = f"{_path_name(device, fast)}, batch {bs}, {size}px"
            yield Figure.of("latent", preset, setting, [1.0 / t for t in secs], "updates/s")


# ---- explore ----------------------------------------------------------------------
def demo_latents(num_states: int, dim: int, seed: int = 0) -> list[torch.Tensor]:
    """Random demo trajectories of DEMO_LENGTH + 1 states, ``num_states`` rows in all."""
    g = torch.Generator().manual_seed(seed)
    return list(torch.randn(num_states, dim, generator=g).split(DEMO_LENGTH + 1))


def bench_explore(s: BenchSettings, notes: list[str]) -> Iterator[Figure]:
    from latentnn.explore import ExplorationReward
    from latentnn.latent.metric import DemoIndex
    from latentnn.latent.model import LatentModel

    cfg = make_config(s.explore_preset, {"env.task": "fake"})
    b, d = cfg.replay.batch_size, cfg.latent.latent_dim
    size, crop = cfg.env.image_size, cfg.env.crop_size
    torch.manual_seed(0)
    model = LatentModel(cfg.latent, (6, size, size), crop, ACTION_DIM)
    # as in training: channels_last where the runtime's CPU fast path is on
    model.set_channels_last(cfg.train.fast_cpu)
    batch = random_batch(b, size, torch.device("cpu"))
    queries = torch.randn(b, d, generator=torch.Generator().manual_seed(1))
    for n in s.demo_states:
        index = DemoIndex.from_latents(demo_latents(n, d))
        setting = f"{s.explore_preset}, batch {b}, {n:,} demo states"
        ms = timeit(lambda index=index: index.nearest(queries), s.repeats)
        yield Figure("explore", "nearest", setting, *ms, "ms/batch", s.repeats)
        windowed = with_steps(batch, 3)
        for name, cache, sample in (
            ("hook, encode o'", False, batch),
            ("hook, cached", True, batch),
            ("hook, 3-step", True, windowed),
        ):
            hook = ExplorationReward(model, index, cfg.explore, crop, cache=cache)
            hook(sample)  # fills the cache
            ms = timeit(lambda hook=hook, sample=sample: hook(sample), s.repeats)
            yield Figure("explore", name, setting, *ms, "ms/batch", s.repeats)


# ---- replay -----------------------------------------------------------------------
def bench_replay(s: BenchSettings, notes: list[str]) -> Iterator[Figure]:
    for preset in s.presets:
        size = make_config(preset, {"env.task": "fake"}).env.image_size
        # capacity 1: the figure is per slot, so nothing large is allocated
        per = ReplayBuffer((6, size, size), ACTION_DIM, capacity=1).bytes_per_transition()
        yield Figure.exact("replay", preset, f"{size}px", per, "bytes/transition")
        gib = per * 100_000 / 2**30
        yield Figure.exact("replay", preset, f"{size}px, 100,000 transitions", gib, "GiB")


# ---- loop -------------------------------------------------------------------------
def loop_demos(s: BenchSettings, cfg, folder: Path, notes: list[str]) -> Path:
    """--loop-demos, else demos/<task>.hdf5 if it fits the preset, else scripted demos."""
    from latentnn.demos.collect import collect_demos
    from latentnn.demos.io import load_demos, save_demos

    task, size = cfg.env.task, cfg.env.image_size
    if s.loop_demos:
        return Path(s.loop_demos)
    default = Path("demos") / f"{task}.hdf5"
    if default.exists():
        try:
            load_demos(default, image_size=size, task=task)
            return default
        except LatentnnError as e:
            notes.append(f"loop: {default} not used ({e})")
    num = 3 if task == "fake" else 2
    episodes, stats = collect_demos(task, num, image_size=size, seed=0)
    path = folder / f"{task}.hdf5"
    save_demos(path, episodes, task=task, image_size=size, camera_names=stats["camera_names"])
    notes.append(f"loop: {num} scripted {task} demos collected for the runs")
    return path


def loop_run(cfg, demos: Path, run_dir: Path) -> tuple[float, float]:
    """One short training run -> (env steps/s after the first model fit, fit seconds)."""
    from latentnn.run import build_trainer

    with contextlib.redirect_stdout(io.StringIO()):  # the run's start-up message
        trainer = build_trainer(cfg, demos, run_dir, progress=False)
    marks = {"fit_s": 0.0}
    stage = trainer.model_stage
    if stage is not None:
        fit = stage.fit

        def timed_fit(buffer, rng, progress=None, should_stop=None, **resumable):
            t0 = time.perf_counter()
            out = fit(buffer, rng, progress=progress, should_stop=should_stop, **resumable)
            if "fitted" not in marks:
                marks.update(fitted=1, fit_s=time.perf_counter() - t0, start=time.perf_counter())
            return out

        stage.fit = timed_fit
    checkpoint = trainer.checkpoint

    def timed_checkpoint() -> None:
        marks["end"] = time.perf_counter()  # the last call is the one after the last step
        checkpoint()

    trainer.checkpoint = timed_checkpoint
    marks["start"] = time.perf_counter()
    summary = trainer.run()
    return summary["step"] / (marks["end"] - marks["start"]), marks["fit_s"]


def bench_loop(s: BenchSettings, notes: list[str]) -> Iterator[Figure]:
    off = 10**9  # no evaluation and no periodic checkpoint inside the timed run
    with tempfile.TemporaryDirectory(prefix="latentnn-bench-") as tmp:
        base = make_config(s.loop_preset, {"env.task": s.loop_task})
        demos = loop_demos(s, base, Path(tmp), notes)
        for method in s.methods:
            cfg_overrides = {
                "env.task": s.loop_task,
                "train.method": method,
                "train.steps": s.loop_steps,
                "train.eval_every": off,
                "train.checkpoint_every": off,
                "train.checkpoint_minutes": 0.0,
                "train.num_threads": s.threads,
            }
            rates, fits = [], []
            for r in range(s.repeats):
                cfg = make_config(s.loop_preset, {**cfg_overrides, "train.seed": r})
                rate, fit_s = loop_run(cfg, demos, Path(tmp) / f"{method}-{r}")
                rates.append(rate)
                fits.append(fit_s)
            setting = f"{s.loop_task}, {s.loop_preset}, {s.loop_steps} steps"
            yield Figure.of("loop", method, setting, rates, "env steps/s")
            if method == "full":
                yield Figure.of("loop", method, f"{setting}, initial model fit", fits, "s")


# ---- modem ------------------------------------------------------------------------
def random_sequences(
    batch_size: int, horizon: int, image_size: int, device: torch.device, frames: int = 1
):
    """A SeqBatch of random frames (``frames`` stacked per observation), actions and
    rewards, every step present."""
    from latentnn.replay import SeqBatch

    g = torch.Generator().manual_seed(0)
    h, b, c = horizon, batch_size, 6 * frames
    obs = torch.randint(
        0, 256, (h + 1, b, c, image_size, image_size), dtype=torch.uint8, generator=g
    )
    batch = SeqBatch(
        obs=obs,
        action=torch.rand(h, b, ACTION_DIM, generator=g) * 2 - 1,
        reward=-torch.ones(h, b),
        terminated=torch.zeros(h, b),
        mask=torch.ones(h, b),
        is_demo=torch.zeros(b, dtype=torch.bool),
        index=torch.arange(b),
    )
    return replace(batch, **{k: v.to(device) for k, v in vars(batch).items()})


def _baseline_agent(method: str, preset: str, device: torch.device, fast: bool):
    from latentnn.run import make_agent
    from latentnn.runtime import Runtime

    cfg = make_config(preset, {"env.task": "fake", "train.method": method})
    size = cfg.env.image_size
    torch.manual_seed(0)
    runtime = Runtime(device, autocast_dtype(device, fast), fast)
    return cfg, make_agent(cfg, (6, size, size), ACTION_DIM, runtime)


def bench_baselines(s: BenchSettings, notes: list[str]) -> Iterator[Figure]:
    """One update of each baseline on a random batch, and one act (modem: a plan)."""
    n = s.updates_per_repeat
    for preset in s.presets:
        for method in ("coder", "modem", "dreamerv2"):
            for device, fast in compute_paths(notes):
                if method == "dreamerv2" and fast:
                    continue  # fp32 throughout (agent/dreamer.py)
                cfg, agent = _baseline_agent(method, preset, device, fast)
                size, b = cfg.env.image_size, cfg.replay.batch_size
                horizon = getattr(agent, "sequence_horizon", 0)
                if horizon:
                    stack = getattr(agent, "frame_stack", 1)
                    batch = random_sequences(b, horizon, size, device, stack)
                    shape = f"{b} x {horizon} steps"
                else:
                    batch, shape = random_batch(b, size, device), f"batch {b}"

                def updates(agent=agent, batch=batch) -> None:
                    for _ in range(n):
                        agent.update(batch, 10**9)  # past every schedule (modem: horizon)

                ms = timeit(_synced(updates, device), s.repeats, warmup=2)
                path = _path_name(device, fast)
                name = f"{preset} {method} update"
                setting = f"{path}, {shape}, {size}px"
                yield Figure.rate("baselines", name, setting, ms, n, "updates/s", s.repeats)
                obs = np.zeros((6, size, size), dtype=np.uint8)

                def acts(agent=agent, obs=obs) -> None:
                    for _ in range(n):
                        agent.act(obs)

                ms = timeit(_synced(acts, device), s.repeats, warmup=2)
                if method == "modem":
                    m = cfg.modem
                    setting = f"{path}, MPPI {m.iterations} x {m.num_samples}, horizon {m.horizon}"
                else:
                    setting = f"{path}, one observation"
                name = f"{preset} {method} act"
                yield Figure.rate("baselines", name, setting, ms, n, "acts/s", s.repeats)


SECTION_FUNCS = {
    "env": bench_env,
    "sac": bench_sac,
    "latent": bench_latent,
    "explore": bench_explore,
    "replay": bench_replay,
    "loop": bench_loop,
    "baselines": bench_baselines,
}


def load_notes(threads: int) -> list[str]:
    """A warning when other processes were using the CPU as the bench started."""
    load, cores = os.getloadavg()[0], len(os.sched_getaffinity(0))
    if load < 0.5:
        return []
    hint = " (with more than one torch thread under load, updates can slow many-fold)"
    return [
        f"1-min load average {load:.1f} on {cores} cores when the bench started: other "
        f"processes shared the CPU, so these figures are low" + (hint if threads > 1 else "")
    ]


def run_bench(
    s: BenchSettings, out: Path, command: str, echo: Callable[[str], None] = print
) -> list[Figure]:
    """Run the sections of ``s``, printing rows as they come; writes ``<out>.csv`` and
    ``<out>.md`` after every section (an interrupted run keeps what it measured)."""
    torch.set_num_threads(s.threads)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = Path(f"{out}.csv"), Path(f"{out}.md")
    figures: list[Figure] = []
    notes: list[str] = []
    if s.quick:
        notes.append("--quick: tiny repeats and budgets; a smoke test, not figures to report")
    notes += load_notes(s.threads)
    for note in notes:
        echo(f"note: {note}")
    echo(table_header())
    for section in s.sections:
        seen = len(notes)
        for fig in SECTION_FUNCS[section](s, notes):
            figures.append(fig)
            echo(table_row(fig))
        for note in dict.fromkeys(notes[seen:]):
            echo(f"note: {note}")
        notes[seen:] = list(dict.fromkeys(notes[seen:]))
        write_csv(csv_path, figures)
        write_markdown(md_path, figures, command, s.threads, notes, SECTION_DOCS)
    echo(f"wrote {csv_path} and {md_path}")
    return figures
