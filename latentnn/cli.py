"""The ``latentnn`` command and its subcommands.

Every config field is a flag (``--env.image-size 64``); the common ones also
have short names (``--task``, ``--method``, ``--steps``, ``--seed``).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from latentnn.config import LADDER, METHODS, PRESETS, field_docs, make_config
from latentnn.errors import LatentnnError

# short flag -> config key
ALIASES = {
    "task": "env.task",
    "method": "train.method",
    "steps": "train.steps",
    "seed": "train.seed",
    "image_size": "env.image_size",
}


def _add_config_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("config (every field; defaults come from --preset)")
    for key, (typ, doc) in field_docs().items():
        flag = "--" + key.replace("_", "-")
        g.add_argument(
            flag,
            dest=f"cfg:{key}",
            default=None,
            metavar=typ.__name__.upper(),
            help=doc.replace("%", "%%"),
        )


def _overrides(args: argparse.Namespace) -> dict[str, str]:
    out = {k[4:]: v for k, v in vars(args).items() if k.startswith("cfg:") and v is not None}
    for short, key in ALIASES.items():
        if getattr(args, short, None) is not None:
            out[key] = getattr(args, short)
    return out


def cmd_collect(args: argparse.Namespace) -> int:
    from latentnn.demos.collect import collect_demos
    from latentnn.demos.io import check_writable, save_demos

    check_writable(args.out, args.overwrite)  # before any work: a refusal costs nothing
    episodes, stats = collect_demos(
        args.task, args.num_demos, image_size=args.image_size, seed=args.seed, progress=True
    )
    save_demos(
        Path(args.out),
        episodes,
        task=args.task,
        image_size=args.image_size,
        camera_names=stats["camera_names"],
    )
    lengths = [ep.length for ep in episodes]
    print(
        f"scripted {args.task}: {stats['successes']}/{stats['attempts']} episodes succeeded "
        f"(success rate {stats['success_rate']:.2f}); kept {len(episodes)} demos, "
        f"lengths {lengths}, total {sum(lengths)} steps -> {args.out}"
    )
    return 0


def cmd_check_demos(args: argparse.Namespace) -> int:
    from latentnn.demos.check import check_demos, format_replays

    results = check_demos(args.demos, args.max_demos)
    print(format_replays(results))
    return 0 if all(r.ok for r in results) else 1


def _rate(x: float) -> str:
    return "none yet" if x != x else f"{x:.2f}"  # nan: no evaluation ran


def cmd_train(args: argparse.Namespace) -> int:
    from latentnn.experiments.runner import clear_sweep_error
    from latentnn.run import build_trainer
    from latentnn.runlock import hold_run

    cfg = make_config(args.preset, _overrides(args))
    with hold_run(Path(args.run_dir)) as run_dir:
        trainer = build_trainer(
            cfg, args.demos, run_dir, resume=args.resume, progress=not args.no_progress
        )
        clear_sweep_error(run_dir)  # `latentnn status` would still call the run crashed
        summary = trainer.run()
    state = "interrupted, checkpoint saved" if summary["interrupted"] else "done"
    if summary["reached_target"] and not summary["interrupted"]:
        state = f"reached eval success >= {cfg.train.stop_at_success:g}"
    print(
        f"{state}: {summary['step']} env steps, {summary['episode']} episodes, "
        f"last eval success rate {_rate(summary['last_success_rate'])}, "
        f"{summary['elapsed'] / 60:.1f} min -> {args.run_dir}"
    )
    return 130 if summary["interrupted"] else 0


def cmd_eval(args: argparse.Namespace) -> int:
    from latentnn.checkpoint import find_checkpoint, load_state
    from latentnn.run import load_run_config, make_agent, make_task_env
    from latentnn.runtime import make_runtime
    from latentnn.train import EVAL_SEED_BASE, evaluate

    run_dir = Path(args.run_dir)
    cfg = load_run_config(run_dir)
    ckpt = find_checkpoint(run_dir)
    if ckpt is None:
        raise LatentnnError(f"{run_dir} has no checkpoint to evaluate")
    state = load_state(ckpt)
    env = make_task_env(cfg, cfg.train.seed)
    agent = make_agent(
        cfg, env.observation_space.shape, env.action_space.shape[0], make_runtime(cfg.train)
    )
    agent.load_state_dict(state["agent"])
    video = Path(args.video) if args.video else None
    m = evaluate(
        env,
        agent,
        args.episodes,
        EVAL_SEED_BASE + 7_777_777,
        video,
        video_size=cfg.train.video_size,
    )
    print(
        f"{cfg.env.task} {cfg.train.method} at step {state['counters']['step']}: success rate "
        f"{m['eval/success_rate']:.2f} over {args.episodes} episodes, return "
        f"{m['eval/return']:.1f}" + (f"; video -> {video}" if video else "")
    )
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    import shlex

    from latentnn.experiments import sweep
    from latentnn.experiments.sweep_demos import prepare_demos

    if args.threads_per_run < 1:
        raise LatentnnError(f"--threads-per-run must be >= 1, got {args.threads_per_run}")
    if args.workers is not None and args.workers < 1:
        raise LatentnnError(f"--workers must be >= 1, got {args.workers}")
    if args.num_demos is not None and args.num_demos < 1:
        raise LatentnnError(f"--num-demos must be >= 1, got {args.num_demos}")
    out = Path(args.out)
    tasks = sweep.parse_list(args.tasks, "tasks")
    methods = sweep.parse_list(args.methods, "methods")
    seeds = sweep.parse_seeds(args.seeds)
    overrides = _overrides(args)
    specs = sweep.expand_grid(
        tasks,
        methods,
        seeds,
        out,
        preset=args.preset,
        budget=args.budget,
        overrides=overrides,
        demos_dir=Path(args.demos_dir),
        threads=args.threads_per_run,
    )
    command = shlex.join(["latentnn", *getattr(args, "argv", [])])
    changed = sweep.write_sweep_yaml(
        out,
        specs,
        command,
        tasks=tasks,
        methods=methods,
        seeds=seeds,
        preset=args.preset,
        budget=specs[0].budget,
        overrides=overrides,
        demos_dir=args.demos_dir,
        num_demos=args.num_demos,
        workers=args.workers,
        threads_per_run=args.threads_per_run,
        ray_address=args.ray_address,
    )
    if changed:
        print(
            f"sweep: note: {out} was swept with other settings ({'; '.join(changed)}); finished "
            "runs are kept as they are, unfinished ones refuse to resume with another config"
        )
    prepare_demos(specs, args.num_demos)
    rows = sweep.run_sweep(
        specs, workers=args.workers, ray_address=args.ray_address, gpus_per_run=args.gpus_per_run
    )
    print(sweep.format_table(rows))
    bad = [r for r in rows if r["status"] in ("crashed", "interrupted", "busy")]
    for r in rows:
        run_dir = sweep.run_dir_for(out, r["task"], r["method"], r["seed"])
        if r["status"] == "crashed":
            print(f"crashed: {run_dir}: {r['error'] or 'see error.txt'} ({run_dir / 'error.txt'})")
        elif r["status"] == "busy":
            print(f"busy: {run_dir}: {r['error']}; left as it is")
    return 1 if bad else 0


MAX_STEP_HELP = (
    "cut every run at this many env steps (compares runs made with different budgets at one budget)"
)
EVAL_HELP = (
    "which evaluations: the runs' own (eval.csv), the authors' release protocol "
    "(eval_release.csv, written by runs with --train.release-eval-every) or the averaged "
    "policy's (eval_average.csv, runs with --train.eval-average-beside)"
)
EVAL_CHOICES = ("ours", "release", "average")


def cmd_plot(args: argparse.Namespace) -> int:
    from latentnn.experiments.plots import plot_runs

    default = "plots" if args.eval == "ours" else f"plots_{args.eval}"
    out = Path(args.out) if args.out else Path(args.runs) / default
    written = plot_runs(Path(args.runs), out, args.max_step, args.eval)
    for path in written:
        print(f"wrote {path}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from latentnn.experiments.report import write_report

    default = "report" if args.eval == "ours" else f"report_{args.eval}"
    out = Path(args.out) if args.out else Path(args.runs) / default
    path = write_report(
        Path(args.runs),
        out,
        num_bootstrap=args.bootstrap,
        seed=args.seed,
        max_step=args.max_step,
        target=args.target,
        evals=args.eval,
    )
    print(f"wrote {path} (and its CSVs in {out})")
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    from latentnn.experiments.status import collect_status, format_status

    print(format_status(collect_status(Path(args.runs))))
    return 0


def _csv(text: str | None, cast=str) -> tuple | None:
    return None if text is None else tuple(cast(x) for x in text.split(",") if x)


def cmd_bench(args: argparse.Namespace) -> int:
    import shlex

    from latentnn.experiments.bench import run_bench
    from latentnn.experiments.bench_settings import make_settings

    settings = make_settings(
        args.quick,
        sections=_csv(args.only),
        repeats=args.repeats,
        threads=args.threads,
        presets=_csv(args.presets),
        explore_preset=args.explore_preset,
        env_tasks=_csv(args.tasks),
        image_sizes=_csv(args.image_sizes, int),
        env_steps=args.env_steps,
        loop_task=args.loop_task,
        loop_preset=args.loop_preset,
        loop_steps=args.loop_steps,
        loop_demos=args.loop_demos,
        methods=_csv(args.methods),
    )
    command = shlex.join(["latentnn", *getattr(args, "argv", [])])
    run_bench(settings, Path(args.out), command)
    return 0


def cmd_detect(args: argparse.Namespace) -> int:
    from latentnn.robot.detectors import calibrate, preset

    overrides = {} if args.threshold is None else {"threshold": args.threshold}
    cfg = preset(args.preset, **overrides)
    for path, fraction, success in calibrate(args.images, cfg):
        verdict = "success" if success else "no"
        print(f"{path}: fraction {fraction:.3f} -> {verdict} (threshold {cfg.threshold})")
    return 0


def cmd_robot_server(args: argparse.Namespace) -> int:
    from latentnn.robot.sim_server import run_sim_server

    return run_sim_server(args)


def cmd_ros_bridge(args: argparse.Namespace) -> int:
    from latentnn.robot.ros_bridge import run_ros_bridge

    return run_ros_bridge(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="latentnn",
        description="Sparse-reward manipulation from pixels with a few demonstrations.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("collect", help="record scripted demonstrations to an HDF5 file")
    p.add_argument("--task", required=True)
    p.add_argument("--num-demos", type=int, required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser(
        "check-demos",
        help="replay a demo file's actions in its env: success, rewards, frames (exit 1 if not)",
        description="Rebuild the demos' env from the file, start each demo from its recorded "
        "first state, step it with the recorded actions through the env's own action path and "
        "compare the step that reaches the goal, the rewards, the rendered frames and the "
        "simulator states with the file's.",
    )
    p.add_argument("demos", help="demo HDF5 file written by `latentnn collect` or `teleop`")
    p.add_argument("--max-demos", type=int, help="replay only the first N demos")
    p.set_defaults(func=cmd_check_demos)

    p = sub.add_parser(
        "teleop",
        help="record tele-operated demonstrations (keyboard or phone over UDP) to HDF5",
        description="Drive a task at a fixed control rate from this terminal's keyboard or "
        "a phone app's 6-DoF pose stream (JSON over UDP); keep the episodes that reach "
        "success and write them like `latentnn collect` does.",
    )
    from latentnn.demos import teleop

    teleop.add_arguments(p)
    p.set_defaults(func=teleop.run_from_args)

    p = sub.add_parser(
        "robot-server",
        help="serve the robot protocol from a simulated Panda (tests, dry runs)",
        description="A robosuite task behind the robot protocol, with the server-side "
        "safety limits and injectable faults. Train against it with --task robot "
        "--robot.address tcp://127.0.0.1:PORT --robot.sim-task TASK.",
    )
    p.add_argument(
        "--sim",
        required=True,
        choices=["lift", "door", "stack", "move_can", "point"],
        help="a robosuite task, or point: a kinematic end effector (no MuJoCo)",
    )
    p.add_argument("--seed", type=int, default=0)
    from latentnn.robot.sim_server import add_fault_arguments, add_server_arguments

    add_server_arguments(p)
    add_fault_arguments(p)
    p.set_defaults(func=cmd_robot_server)

    p = sub.add_parser(
        "ros-bridge",
        help="serve the robot protocol from a Franka Panda under ROS 1 (franka_ros)",
        description="The robot protocol's server (same safety limits, deadlines and "
        "watchdog as robot-server) driving franka_ros' Cartesian impedance controller; "
        "see latentnn/robot/ros_bridge.py for what to install and run. Train against it "
        "with --task robot --robot.address tcp://127.0.0.1:PORT --robot.success PRESET.",
    )
    from latentnn.robot.ros_bridge import add_ros_arguments

    add_server_arguments(p)
    add_fault_arguments(p)
    add_ros_arguments(p)
    p.set_defaults(func=cmd_ros_bridge)

    p = sub.add_parser(
        "detect",
        help="a pixel success detector's colour fraction on saved frames (calibration)",
        description="Print a detector preset's colour fraction and verdict for each image "
        "(two cameras side by side, as `teleop --preview` writes them, or one camera). Run it "
        "on success and on failure frames and set the threshold between their fractions.",
    )
    p.add_argument("images", nargs="+")
    p.add_argument("--preset", required=True, help="blue_patch or red_block")
    p.add_argument("--threshold", type=float, help="override the preset's threshold")
    p.set_defaults(func=cmd_detect)

    p = sub.add_parser("train", help="train an agent (resumable)")
    p.add_argument("--preset", default="cpu", choices=list(PRESETS))
    p.add_argument("--task")
    p.add_argument("--method", choices=list(METHODS))
    p.add_argument("--demos", help="demo HDF5 file from `latentnn collect`")
    p.add_argument("--seed")
    p.add_argument("--steps", help="env-step budget")
    p.add_argument("--run-dir", required=True)
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_config_flags(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("eval", help="evaluate a run's latest checkpoint")
    p.add_argument("--run-dir", required=True)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--video", help="write an mp4 of the first episode here")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser(
        "sweep",
        help="run a task x method x seed grid (resumable; local workers or Ray)",
        description="Run every (task, method, seed) of the grid into <out>/<task>/<method>/"
        "seed<k>/. Re-running the same command skips finished runs, resumes unfinished "
        "ones and retries crashed ones. Extra --section.field flags go to every run.",
    )
    p.add_argument("--tasks", required=True, help="comma-separated, e.g. lift,pointmaze")
    p.add_argument(
        "--methods",
        default=",".join(LADDER),
        help=f"comma-separated, of {', '.join(METHODS)} (default: the ablation ladder)",
    )
    p.add_argument("--seeds", default="0-4", help="e.g. 0-4 or 0,2,5")
    p.add_argument("--preset", default="cpu", choices=list(PRESETS))
    p.add_argument("--budget", type=int, help="env steps per run (default: the preset's)")
    p.add_argument("--out", required=True, help="sweep folder")
    p.add_argument("--demos-dir", default="demos", help="holds (or gets) <task>.hdf5")
    p.add_argument(
        "--num-demos", type=int, help="demos to collect when a file is missing (default: paper's)"
    )
    p.add_argument("--workers", type=int, help="local worker processes (default: cores // T)")
    p.add_argument(
        "--threads-per-run", type=int, default=1, help="torch threads per run, T (default 1)"
    )
    p.add_argument("--ray-address", help="run on Ray: auto, local, or a cluster address")
    p.add_argument("--gpus-per-run", type=float, default=0.0, help="Ray num_gpus per run")
    _add_config_flags(p)
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser(
        "distance-table",
        help="the paper's PointMaze distance table: ground truth, pixel, VAE and ADM",
    )
    from latentnn.experiments import distance_table

    distance_table.add_arguments(p)
    p.set_defaults(func=distance_table.run_from_args)

    p = sub.add_parser("plot", help="success rate vs env steps per task (PNG + CSV)")
    p.add_argument("--runs", required=True, help="a sweep folder (or any folder of runs)")
    p.add_argument("--out", help="default: <runs>/plots (plots_<eval> with --eval)")
    p.add_argument("--max-step", type=int, help=MAX_STEP_HELP)
    p.add_argument("--eval", choices=EVAL_CHOICES, default="ours", help=EVAL_HELP)
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("report", help="markdown report with IQM, CIs and efficiency table")
    p.add_argument("--runs", required=True, help="a sweep folder (or any folder of runs)")
    p.add_argument("--out", help="default: <runs>/report (report_<eval> with --eval)")
    p.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--max-step", type=int, help=MAX_STEP_HELP)
    p.add_argument("--eval", choices=EVAL_CHOICES, default="ours", help=EVAL_HELP)
    p.add_argument(
        "--target",
        default="full",
        help="the method (or 'method [variant]') whose probability of improvement over "
        "each other one is reported (default full)",
    )
    p.set_defaults(func=cmd_report)

    p = sub.add_parser(
        "status",
        help="where the runs under a folder stand: state, steps, evals, speed, time left",
        description="One line per run folder under --runs: done, running (with the pid of "
        "the process training it), reached (ended at --train.stop-at-success), stopped "
        "(resumable) or crashed; env steps of its budget, "
        "last and best eval success, the first step with success >= 0.8, recent env steps/s, "
        "time left at that speed and when it last logged. Reads files only.",
    )
    p.add_argument("--runs", required=True, help="a sweep folder (or any folder of runs)")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser(
        "bench",
        help="measure throughput on this machine (CSV + markdown)",
        description="Env steps/s, SAC and latent-model updates/s, exploration-reward cost, "
        "replay memory and whole-loop steps/s; each figure the median of --repeats "
        "measurements with min and max. Run it on an otherwise idle machine.",
    )
    p.add_argument("--out", default="benchmarks/results/throughput", help="writes OUT.csv, OUT.md")
    p.add_argument(
        "--quick", action="store_true", help="tiny repeats and budgets, loop on the fake task"
    )
    p.add_argument("--only", help="comma list of env,sac,latent,explore,replay,loop (default all)")
    p.add_argument("--repeats", type=int, help="measurements per figure (default 5, quick 3)")
    p.add_argument("--threads", type=int, help="torch threads (default: all usable cores)")
    p.add_argument("--presets", help="presets of sac, latent, replay (default paper,cpu)")
    p.add_argument("--explore-preset", help="preset of the explore section (default cpu)")
    p.add_argument("--tasks", help="env tasks (default lift,door,stack,move_can,pointmaze)")
    p.add_argument("--image-sizes", help="env image sizes (default 64,128)")
    p.add_argument("--env-steps", type=int, help="env steps per repeat (default 20, quick 3)")
    p.add_argument("--loop-task", help="task of the loop section (default lift, quick fake)")
    p.add_argument("--loop-preset", help="preset of the loop section (default cpu, quick debug)")
    p.add_argument("--loop-steps", type=int, help="env steps per loop run (default 300)")
    p.add_argument("--loop-demos", help="demo file for the loop (default demos/<task>.hdf5)")
    p.add_argument("--methods", help="loop methods (default rad,rad+is,rad+is+vc,full)")
    p.set_defaults(func=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    args = build_parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return args.func(args)
    except LatentnnError as e:
        print(f"latentnn: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
