"""``latentnn robot-server --sim TASK``: the robot protocol served by a simulated Panda.

Same server code as the ROS bridge (``server.py``), with a robosuite task as
the arm (``sim_arm.py``), so the learner, the client and every safety layer
can be run and tested on one machine, including injected faults.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from latentnn.config import RobotConfig
from latentnn.robot.server import FaultConfig, RobotServer, check_bind_address


def add_server_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared by the simulated server and the ROS bridge."""
    p.add_argument("--host", default="127.0.0.1", help="interface to listen on")
    p.add_argument("--port", type=int, default=5555, help="TCP port (0 = any free port)")
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a --host other than 127.0.0.1 (firewall it)",
    )
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument(
        "--box",
        default="",
        help="workspace box 'x0,y0,z0,x1,y1,z1' (m); see robot.box (the client must use the same)",
    )
    p.add_argument("--max-step-m", type=float, default=0.0)
    p.add_argument("--max-step-rad", type=float, default=0.0)
    p.add_argument(
        "--session-timeout-s",
        type=float,
        default=5.0,
        help="a silent client loses the robot after this",
    )
    p.add_argument(
        "--gripper-debounce-s",
        type=float,
        default=0.0,
        help="minimum time between gripper open/close changes (0 = pass through)",
    )
    p.add_argument("--duration-s", type=float, help="stop after this long (tests)")


def add_fault_arguments(p: argparse.ArgumentParser) -> None:
    for name, typ, help_text in (
        ("latency-s", float, "added before each reply (e.g. 0.5: the paper's robot step)"),
        ("jitter-s", float, "uniform extra latency in [0, this]"),
        ("drop-rate", float, "fraction of replies never sent"),
        ("reflex-rate", float, "fraction of moves that end in a reflex"),
        ("restart-every", int, "restart the server every N requests"),
        ("seed", int, "seed of the fault draws"),
    ):
        p.add_argument(f"--fault-{name}", type=typ, default=typ(0), help=help_text)


def faults_from(args: argparse.Namespace) -> FaultConfig:
    return FaultConfig(
        latency_s=args.fault_latency_s,
        jitter_s=args.fault_jitter_s,
        drop_rate=args.fault_drop_rate,
        reflex_rate=args.fault_reflex_rate,
        restart_every=args.fault_restart_every,
        seed=args.fault_seed,
    )


def limits_from(args: argparse.Namespace, sim_task: str):
    from latentnn.robot.env import robot_limits

    return robot_limits(
        RobotConfig(
            sim_task=sim_task,
            box=args.box,
            max_step_m=args.max_step_m,
            max_step_rad=args.max_step_rad,
        )
    )


def serve_arm(arm, limits, address: str, args: argparse.Namespace, name: str) -> None:
    """Serve ``arm`` with the command line's session, gripper and fault settings until
    SIGINT/SIGTERM (or ``--duration-s``); the arm holds and is closed at the end."""
    server = RobotServer(
        arm,
        limits,
        address,
        session_timeout_s=args.session_timeout_s,
        gripper_debounce_s=args.gripper_debounce_s,
        faults=faults_from(args),
        log=lambda line: print(line, flush=True),
    )
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        server.serve(stop=stop, duration_s=args.duration_s)
    finally:
        arm.close()
    print(f"{name}: stopped; {dict(server.stats)}", file=sys.stderr, flush=True)


def run_sim_server(args: argparse.Namespace) -> int:
    address = check_bind_address(f"tcp://{args.host}:{args.port}", args.allow_remote)
    limits = limits_from(args, args.sim)
    if args.sim == "point":
        from latentnn.robot.point_arm import PointArm

        arm = PointArm(image_size=args.image_size, seed=args.seed, limits=limits)
    else:
        from latentnn.robot.sim_arm import SimArm

        arm = SimArm(args.sim, image_size=args.image_size, seed=args.seed)
    serve_arm(arm, limits, address, args, "robot-server")
    return 0
