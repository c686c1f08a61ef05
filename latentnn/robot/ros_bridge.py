"""``latentnn ros-bridge``: the robot protocol served by a Franka Panda under ROS 1.

The same ``RobotServer`` as the simulated robot (``server.py``: sessions,
deadlines, watchdog, and the safety clamp of every pose) drives a
:class:`RosArm`, which only talks to ROS topics:

- **command**: each ``move`` publishes one ``geometry_msgs/PoseStamped`` (frame
  ``--frame-id``, the robot base) on ``--equilibrium-topic``, the equilibrium
  of franka_ros' ``cartesian_impedance_example_controller``. Only poses the
  server has clamped are published (``reset`` clamps its own steps with the
  same limits); ``hold`` re-publishes the last commanded pose.
- **state**: the end-effector pose from ``--state-topic``, either
  ``franka_msgs/FrankaState`` (its ``O_T_EE``, a column-major 4x4 transform)
  or ``geometry_msgs/PoseStamped``. A state older than ``--state-max-age-s``
  (by arrival time here, so clocks need not agree) is reported in the state
  (``stale``, ``state_age_s``) and makes a move fail with a clear error.
- **cameras**: two ``sensor_msgs/Image`` topics (rgb8, bgr8, rgba8 or bgra8),
  centre-cropped to a square and area-averaged down to ``--image-size``
  (:func:`resize_square`); uint8 [2, H, W, 3]. A missing or silent camera is an
  error, never a black frame.
- **gripper**: franka_gripper's ``move`` (open) and ``grasp`` (close) actions,
  sent when the command changes sign; without franka_gripper, the command in
  [-1, 1] (-1 open, +1 closed) as ``std_msgs/Float64`` on
  ``--gripper-command-topic`` (latched: a gripper node that connects late gets the
  last command). The opening is read from
  ``--gripper-state-topic`` (``sensor_msgs/JointState``, the sum of the finger
  positions); with no message there, the state reports the commanded opening.
- **recover**: ``franka_msgs/ErrorRecoveryActionGoal`` on
  ``/franka_control/error_recovery/goal``, as franka_ros does; without
  franka_msgs, ``std_msgs/Empty`` on ``--recover-topic``.
- **success** is None: a real robot has no ground truth (``RobotEnv`` uses a
  pixel detector, ``robot.success``).

``--franka auto`` (default) uses the franka_ros messages when the python
module ``franka_msgs`` imports, ``on`` requires them, ``off`` uses only
Debian's standard messages (the tests' fake arm, or a lab's relay node).

What a lab installs and runs:

1. ROS 1 with franka_ros built in a catkin workspace (franka_msgs,
   franka_gripper, franka_example_controllers; plus python3-actionlib and
   python3-dynamic-reconfigure), then ``source devel/setup.bash``: that puts
   franka_msgs on PYTHONPATH, which the venv sees.
2. ``roslaunch franka_example_controllers cartesian_impedance_example_controller.launch
   robot_ip:=...`` (it starts franka_control, franka_state_controller, the
   gripper node and the impedance controller).
3. Two cameras publishing colour images, e.g. ``realsense2_camera`` at
   ``/camera0/color/image_raw`` and ``/camera1/color/image_raw``.
4. ``latentnn ros-bridge --camera-topics /camera0/color/image_raw,/camera1/color/image_raw``
   (add ``--box``/``--max-step-*`` as on the client), then train with
   ``--task robot --robot.address tcp://127.0.0.1:5555 --robot.success PRESET``.

Without franka_ros (Debian's ROS only, ``--franka off``), a relay node must
publish the end-effector pose as PoseStamped on ``--state-topic`` and act on
the gripper and recovery topics above.

How the venv sees ROS: on Debian, ``scripts/setup.sh`` links the ROS modules
from /usr/lib/python3/dist-packages into it. With ROS Noetic from
packages.ros.org, sourcing ``setup.bash`` puts /opt/ros/noetic/... on
PYTHONPATH; rospkg and catkin_pkg live in Ubuntu's system python there, so
install them into the venv too (``pip install rospkg catkin_pkg``).
"""

from __future__ import annotations

import argparse
from dataclasses import fields

from latentnn.errors import LatentnnError
from latentnn.robot.ros_arm import (
    RosArm,
    RosBridgeConfig,
    checked_home,
    import_rospy,
    wait_for_master,
)
from latentnn.robot.ros_convert import parse_pose


# ---- command line ---------------------------------------------------------------------------
def add_ros_arguments(p: argparse.ArgumentParser) -> None:
    """The ROS side of ``latentnn ros-bridge`` (defaults: RosBridgeConfig's fields)."""
    d = RosBridgeConfig(camera_topics=("", ""))
    # a real gripper takes ~1 s to open or close: a policy flipping its sign every step
    # would otherwise queue a grasp/move action per step
    p.set_defaults(gripper_debounce_s=1.0)
    p.add_argument(
        "--camera-topics",
        required=True,
        help="the two cameras' sensor_msgs/Image topics, 'TOPIC0,TOPIC1'",
    )
    for name, help_text in (
        ("equilibrium_topic", "PoseStamped topic each commanded pose goes to"),
        ("state_topic", "end-effector state: FrankaState, or PoseStamped with --franka off"),
        ("frame_id", "frame of every pose (the robot base)"),
        ("gripper_action_ns", "franka_gripper's action namespace"),
        ("gripper_command_topic", "Float64 gripper command in [-1, 1] (without franka_gripper)"),
        ("gripper_state_topic", "JointState of the fingers ('' = report the command)"),
        ("recover_topic", "Empty topic recover publishes on (without franka_msgs)"),
        ("gains_node", "dynamic_reconfigure node of the stiffness ('' = no set_gains)"),
    ):
        p.add_argument(f"--{name.replace('_', '-')}", default=getattr(d, name), help=help_text)
    p.add_argument(
        "--home-pose",
        default=",".join(str(v) for v in d.home_pose),
        help="pose reset drives to: x,y,z,qx,qy,qz,qw (m, base frame)",
    )
    p.add_argument(
        "--franka",
        default="auto",
        choices=["auto", "on", "off"],
        help="use franka_msgs / franka_gripper (auto: when they import)",
    )
    p.add_argument("--node-name", default="latentnn_ros_bridge", help="ROS node name")
    for name, help_text in (
        ("grasp_force_n", "force of a franka_gripper grasp, N"),
        ("ros_timeout_s", "bound on waiting for the master, first messages, controller"),
        ("state_max_age_s", "an older arm state is stale: moves are refused"),
        ("camera_max_age_s", "an older camera frame is an error"),
        ("settle_s", "a move's reply is measured this long after publishing"),
        ("reset_timeout_s", "bound on driving home"),
        ("track_tol_m", "reset steps on once the arm is this close (m)"),
        ("track_tol_rad", "... and this close in orientation (rad)"),
    ):
        p.add_argument(
            f"--{name.replace('_', '-')}", type=float, default=getattr(d, name), help=help_text
        )


def config_from(args: argparse.Namespace) -> RosBridgeConfig:
    topics = tuple(t.strip() for t in args.camera_topics.split(","))
    if len(topics) != 2 or not all(topics):
        raise LatentnnError(
            f"--camera-topics needs two topics 'TOPIC0,TOPIC1', got {args.camera_topics!r}"
        )
    # every other flag is named after its field (add_ros_arguments)
    special = {"camera_topics": topics, "home_pose": tuple(parse_pose(args.home_pose))}
    return RosBridgeConfig(
        **special,
        **{f.name: getattr(args, f.name) for f in fields(RosBridgeConfig) if f.name not in special},
    )


def run_ros_bridge(args: argparse.Namespace) -> int:
    from latentnn.robot.server import check_bind_address
    from latentnn.robot.sim_server import limits_from, serve_arm

    address = check_bind_address(f"tcp://{args.host}:{args.port}", args.allow_remote)
    limits = limits_from(args, "")
    cfg = config_from(args)
    checked_home(cfg, limits)  # before any waiting
    rospy = import_rospy()
    wait_for_master(cfg.ros_timeout_s)
    # our own SIGINT/SIGTERM handlers (serve_arm) stop the server; rospy's would not
    rospy.init_node(args.node_name, disable_signals=True)
    try:
        serve_arm(RosArm(cfg, limits), limits, address, args, "ros-bridge")
    finally:
        rospy.signal_shutdown("latentnn ros-bridge stopped")
    return 0
