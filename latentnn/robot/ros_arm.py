"""``RosArm``: the arm side of ``latentnn ros-bridge``, talking only to ROS 1 topics.

What it publishes and reads, and what a lab installs, is in ``ros_bridge.py``.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlparse

import numpy as np

from latentnn.errors import LatentnnError
from latentnn.robot.arm import Arm
from latentnn.robot.ros_convert import (
    franka_pose,
    image_to_rgb,
    resize_square,
)
from latentnn.robot.safety import SafetyLimits, check_pose, clamp_pose, pose_violation, quat_angle

#: franka_gripper goals: fully open, and a grasp that accepts any object width
OPEN_WIDTH_M, GRASP_SPEED, GRASP_EPSILON_M = 0.08, 0.1, 0.08
FRANKA_RECOVERY_TOPIC = "/franka_control/error_recovery/goal"


@dataclass
class RosBridgeConfig:
    camera_topics: tuple[str, str]
    """The two colour cameras (camera 0, camera 1), sensor_msgs/Image."""
    equilibrium_topic: str = "/cartesian_impedance_example_controller/equilibrium_pose"
    """Where each commanded pose is published (geometry_msgs/PoseStamped)."""
    state_topic: str = "/franka_state_controller/franka_states"
    """End-effector pose: franka_msgs/FrankaState, or PoseStamped with --franka off."""
    frame_id: str = "panda_link0"
    """Frame of every pose (the robot base); a state in another frame is refused."""
    home_pose: tuple[float, ...] = (0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0)
    """Pose ``reset`` drives to: x, y, z (m), qx, qy, qz, qw (default: gripper down)."""
    franka: str = "auto"
    """'auto', 'on' or 'off': use franka_msgs / franka_gripper when importable."""
    gripper_action_ns: str = "/franka_gripper"
    """franka_gripper's action namespace (its move and grasp actions)."""
    gripper_command_topic: str = "/latentnn/gripper_command"
    """std_msgs/Float64 gripper command in [-1, 1] when franka_gripper is not used."""
    gripper_state_topic: str = "/franka_gripper/joint_states"
    """sensor_msgs/JointState of the fingers (opening = sum of positions; ignored when older
    than state_max_age_s); '' = none."""
    grasp_force_n: float = 20.0
    """Force of a franka_gripper grasp, N."""
    recover_topic: str = "/latentnn/error_recovery"
    """std_msgs/Empty published by ``recover`` when franka_msgs is not used."""
    gains_node: str = (
        "/cartesian_impedance_example_controller/dynamic_reconfigure_compliance_param_node"
    )
    """dynamic_reconfigure server of the controller's stiffness ('' = set_gains refused)."""
    image_size: int = 64
    """Side of the square frames sent to the client, pixels."""
    ros_timeout_s: float = 10.0
    """Bound on waiting for the master, the first messages and a controller."""
    state_max_age_s: float = 0.5
    """A pose older than this is stale: moves are refused."""
    camera_max_age_s: float = 1.0
    """A camera frame older than this is an error."""
    settle_s: float = 0.1
    """A move's reply is measured this long after publishing (the arm has moved)."""
    reset_timeout_s: float = 20.0
    """Bound on driving home in ``reset``."""
    track_tol_m: float = 0.01
    """``reset`` sends its next step once the arm is this close to the last one (m) ..."""
    track_tol_rad: float = 0.05
    """... and this close in orientation (rad)."""


# ---- ROS ----------------------------------------------------------------------------------
def import_rospy():
    try:
        import rospy
    except ImportError as exc:
        raise LatentnnError(
            "latentnn ros-bridge needs ROS 1 (rospy): run scripts/setup.sh (Debian: apt-get "
            "install ros-core python3-rospy python3-geometry-msgs python3-sensor-msgs), or "
            "source your ROS workspace's setup.bash"
        ) from exc
    return rospy


def wait_for_master(timeout_s: float) -> str:
    """The master's URI once it accepts connections; a clear error after ``timeout_s``."""
    import rosgraph

    uri = rosgraph.get_master_uri()
    url = urlparse(uri)
    end = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection((url.hostname, url.port or 11311), timeout=1.0).close()
            return uri
        except OSError:
            if time.monotonic() >= end:
                raise LatentnnError(
                    f"no ROS master at {uri} within {timeout_s:g} s: start "
                    "roscore there, or set ROS_MASTER_URI"
                ) from None
            time.sleep(0.1)


def _franka_modules(mode: str):
    """(franka_msgs.msg, franka_gripper.msg, actionlib, the module with
    ErrorRecoveryActionGoal) or None, per ``--franka``."""
    if mode not in ("auto", "on", "off"):
        raise LatentnnError(f"--franka must be auto, on or off, not {mode!r}")
    if mode == "off":
        return None
    try:
        import actionlib
        import franka_gripper.msg as gripper_msg
        import franka_msgs.msg as franka_msg

        if not hasattr(franka_msg, "ErrorRecoveryActionGoal"):  # franka_ros < 0.8
            import franka_control.msg as recovery_msg
        else:
            recovery_msg = franka_msg
    except ImportError as exc:
        if mode == "on":
            raise LatentnnError(
                f"--franka on, but {exc.name} does not import: source the "
                "franka_ros catkin workspace (devel/setup.bash)"
            ) from exc
        return None
    return franka_msg, gripper_msg, actionlib, recovery_msg


def checked_home(cfg: RosBridgeConfig, limits: SafetyLimits) -> np.ndarray:
    home = check_pose(np.asarray(cfg.home_pose, dtype=np.float64))
    why = pose_violation(home, None, limits)
    if why:
        raise LatentnnError(f"--home-pose is outside the workspace (--box): {why}")
    return home


class RosArm(Arm):
    """An :class:`Arm` over ROS 1 topics; needs ``rospy.init_node`` first (one per process).

    Each subscriber callback is the single writer of its own slot (a tuple
    ``(message, arrival time)``, replaced whole); the server thread only reads.
    """

    def __init__(self, cfg: RosBridgeConfig, limits: SafetyLimits) -> None:
        rospy = self._rospy = import_rospy()
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import Image, JointState
        from std_msgs.msg import Empty, Float64

        self.cfg, self.limits = cfg, limits
        self.config = {"image_size": int(cfg.image_size), "sim": ""}  # protocol.shared_config
        self.home = checked_home(cfg, limits)
        if len(cfg.camera_topics) != 2 or not all(cfg.camera_topics):
            raise LatentnnError(f"--camera-topics needs two topics, got {cfg.camera_topics}")
        self._franka = _franka_modules(cfg.franka)
        self._PoseStamped = PoseStamped
        self._commanded: np.ndarray | None = None
        self._gripper_cmd = -1.0
        self._gripper_closed: bool | None = None
        self._gains = None
        self._state: tuple[Any, float] | None = None
        self._cameras: list[tuple[Any, float] | None] = [None, None]
        self._fingers: tuple[Any, float] | None = None

        self._pub = rospy.Publisher(cfg.equilibrium_topic, PoseStamped, queue_size=1)
        state_type = self._franka[0].FrankaState if self._franka else PoseStamped
        self._subs = [rospy.Subscriber(cfg.state_topic, state_type, self._on_state, queue_size=1)]
        for i, topic in enumerate(cfg.camera_topics):
            self._subs.append(
                rospy.Subscriber(topic, Image, self._on_camera, i, queue_size=1, buff_size=2**24)
            )
        if cfg.gripper_state_topic:
            self._subs.append(
                rospy.Subscriber(
                    cfg.gripper_state_topic, JointState, self._on_fingers, queue_size=1
                )
            )
        if self._franka:
            _, gripper_msg, actionlib, recovery_msg = self._franka
            self._recover_pub = rospy.Publisher(
                FRANKA_RECOVERY_TOPIC, recovery_msg.ErrorRecoveryActionGoal, queue_size=1
            )
            ns = cfg.gripper_action_ns.rstrip("/")
            self._grip_move = actionlib.SimpleActionClient(f"{ns}/move", gripper_msg.MoveAction)
            self._grip_grasp = actionlib.SimpleActionClient(f"{ns}/grasp", gripper_msg.GraspAction)
        else:
            self._recover_pub = rospy.Publisher(cfg.recover_topic, Empty, queue_size=1)
            # latched: ROS 1 drops what is published before a subscriber connects, and the
            # bridge does not wait for a gripper node (a setup may have none), so a gripper
            # node that connects late (or reconnects) gets the last command on connecting
            self._grip_pub = rospy.Publisher(
                cfg.gripper_command_topic, Float64, queue_size=1, latch=True
            )
            self._Float64 = Float64
        self._Empty = Empty
        self._wait_ready()

    # ---- callbacks (ROS threads) ------------------------------------------------------------
    def _on_state(self, msg) -> None:
        self._state = (msg, time.monotonic())

    def _on_camera(self, msg, index: int) -> None:
        self._cameras[index] = (msg, time.monotonic())

    def _on_fingers(self, msg) -> None:
        self._fingers = (msg, time.monotonic())

    # ---- start-up ---------------------------------------------------------------------------
    def _wait_ready(self) -> None:
        """First state and camera frames, and a subscriber on the equilibrium topic."""
        cfg = self.cfg
        end = time.monotonic() + cfg.ros_timeout_s
        while True:
            missing = [] if self._state else [f"arm state {cfg.state_topic}"]
            missing += [f"camera {t}" for t, c in zip(cfg.camera_topics, self._cameras) if not c]
            if not self._pub.get_num_connections():
                missing.append(f"controller subscribed to {cfg.equilibrium_topic}")
            if not missing:
                break
            if time.monotonic() >= end:
                raise LatentnnError(
                    f"no {', '.join(missing)} within {cfg.ros_timeout_s:g} s: "
                    "is it running? (rostopic list, rostopic info TOPIC)"
                )
            time.sleep(0.05)
        if self._franka:
            for client in (self._grip_move, self._grip_grasp):
                left = self._rospy.Duration(max(0.1, end - time.monotonic()))
                if not client.wait_for_server(left):
                    raise LatentnnError(
                        f"no franka_gripper action server under "
                        f"{cfg.gripper_action_ns}: is franka_gripper running?"
                    )

    # ---- reading ----------------------------------------------------------------------------
    def _pose(self) -> tuple[np.ndarray, float]:
        """(measured pose, age s)."""
        msg, t = self._state
        if self._franka:
            pose = franka_pose(msg.O_T_EE)
        else:
            frame = msg.header.frame_id.lstrip("/")
            if frame and frame != self.cfg.frame_id.lstrip("/"):
                raise LatentnnError(
                    f"{self.cfg.state_topic} is in frame {frame!r}, expected "
                    f"{self.cfg.frame_id!r} (--frame-id)"
                )
            p, q = msg.pose.position, msg.pose.orientation
            pose = check_pose(np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w]))
        return pose, time.monotonic() - t

    def _fresh_pose(self) -> np.ndarray:
        if self._rospy.is_shutdown():
            raise LatentnnError(
                "the ROS node was shut down (a second node with this name, or "
                "the master asked); restart latentnn ros-bridge"
            )
        pose, age = self._pose()
        if age > self.cfg.state_max_age_s:
            raise LatentnnError(
                f"arm state on {self.cfg.state_topic} is {age:.2f} s old "
                f"(limit {self.cfg.state_max_age_s} s): not moving on stale "
                "data; is the state controller (or relay) running?"
            )
        return pose

    def _frames(self) -> np.ndarray:
        out = []
        for topic, slot in zip(self.cfg.camera_topics, self._cameras):
            age = math.inf if slot is None else time.monotonic() - slot[1]
            if age > self.cfg.camera_max_age_s:
                raise LatentnnError(
                    f"camera {topic}: no image for {age:.1f} s (limit "
                    f"{self.cfg.camera_max_age_s} s); is it publishing?"
                )
            m = slot[0]
            rgb = image_to_rgb(m.height, m.width, m.encoding, m.step, m.data, topic)
            out.append(resize_square(rgb, self.cfg.image_size))
        return np.stack(out)

    def _opening(self) -> float:
        slot = self._fingers
        if slot is not None and time.monotonic() - slot[1] <= self.cfg.state_max_age_s:
            return float(sum(slot[0].position[:2]))
        return OPEN_WIDTH_M * (1.0 - self._gripper_cmd) / 2.0  # commanded, not measured

    def _reflex(self) -> bool:
        if not self._franka:
            return False  # a PoseStamped carries no robot mode
        state = self._franka[0].FrankaState
        return self._state[0].robot_mode in (state.ROBOT_MODE_REFLEX, state.ROBOT_MODE_USER_STOPPED)

    def reference_pose(self) -> np.ndarray:
        """The last published equilibrium (the measured pose lags it), else the measured."""
        return self._commanded.copy() if self._commanded is not None else self._fresh_pose()

    def state(self) -> dict[str, Any]:
        pose, age = self._pose()
        return {
            "pose": pose,
            "gripper": self._opening(),
            "frames": self._frames(),
            "success": None,
            "state_age_s": age,
            "stale": age > self.cfg.state_max_age_s,
        }

    # ---- commanding -------------------------------------------------------------------------
    def _publish(self, pose: np.ndarray) -> None:
        msg = self._PoseStamped()
        msg.header.stamp = self._rospy.Time.now()
        msg.header.frame_id = self.cfg.frame_id
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pose[:3])
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in pose[3:])
        self._pub.publish(msg)
        self._commanded = np.array(pose, dtype=np.float64)

    def _grip(self, command: float) -> None:
        self._gripper_cmd = float(np.clip(command, -1.0, 1.0))
        if not self._franka:
            self._grip_pub.publish(self._Float64(self._gripper_cmd))
            return
        closed = self._gripper_cmd > 0
        if closed == self._gripper_closed:
            return  # a franka_gripper goal takes ~1 s: resending would restart it
        self._gripper_closed = closed
        msg = self._franka[1]
        if closed:
            eps = msg.GraspEpsilon(inner=GRASP_EPSILON_M, outer=GRASP_EPSILON_M)
            self._grip_grasp.send_goal(
                msg.GraspGoal(
                    width=0.0, epsilon=eps, speed=GRASP_SPEED, force=self.cfg.grasp_force_n
                )
            )
        else:
            self._grip_move.send_goal(msg.MoveGoal(width=OPEN_WIDTH_M, speed=GRASP_SPEED))

    def move(self, pose: np.ndarray, gripper: float) -> str:
        self._fresh_pose()
        if self._reflex():
            return "reflex"
        self._publish(pose)
        self._grip(gripper)
        if self.cfg.settle_s > 0:
            time.sleep(self.cfg.settle_s)
        return "reflex" if self._reflex() else "ok"

    def hold(self) -> None:
        """The controller keeps its last equilibrium; re-publish it in case one was lost."""
        if self._commanded is not None and not self._rospy.is_shutdown():
            self._publish(self._commanded)

    def reset(self, seed: int | None) -> None:
        """Open the gripper and drive home in clamped steps, each once the arm has tracked
        the last one, so the equilibrium never runs ahead of the arm."""
        if self._reflex():
            raise LatentnnError("reset: the arm is in a reflex or user stop; recover first")
        self._grip(-1.0)
        end = time.monotonic() + self.cfg.reset_timeout_s
        cmd = self._commanded if self._commanded is not None else self._fresh_pose()
        while True:
            step, clipped = clamp_pose(self.home, cmd, self.limits)
            self._publish(step)
            cmd = step
            self._wait_tracked(step, end)
            if not clipped:  # this step was home itself
                return

    def _wait_tracked(self, target: np.ndarray, end: float) -> None:
        while True:
            pose = self._fresh_pose()
            if (
                np.max(np.abs(pose[:3] - target[:3])) <= self.cfg.track_tol_m
                and quat_angle(pose[3:], target[3:]) <= self.cfg.track_tol_rad
            ):
                return
            if time.monotonic() >= end:
                raise LatentnnError(
                    f"reset: the arm did not reach home within "
                    f"{self.cfg.reset_timeout_s:g} s (at {np.round(pose, 3)}, "
                    f"commanded {np.round(target, 3)})"
                )
            time.sleep(0.02)

    def recover(self) -> bool:
        """Ask for error recovery; True once the arm reports a usable mode (franka_ros), or a
        fresh state (a relay, which reports no mode). The next move starts from the
        measured pose after a reflex (the commanded one otherwise), so nothing is
        published here."""
        if self._reflex():
            # the arm stopped itself: its controller restarts from where it stands
            self._commanded = None
        self._recover_pub.publish(
            self._franka[3].ErrorRecoveryActionGoal() if self._franka else self._Empty()
        )
        end = time.monotonic() + self.cfg.ros_timeout_s
        while time.monotonic() < end:
            if self._pose()[1] <= self.cfg.state_max_age_s and not self._reflex():
                return True
            time.sleep(0.05)
        return False

    def set_gains(self, translational: float, rotational: float) -> None:
        if not self.cfg.gains_node:
            raise LatentnnError("set_gains: no --gains-node (the controller's dynamic_reconfigure)")
        if self._gains is None:
            try:
                from dynamic_reconfigure.client import Client
            except ImportError as exc:
                raise LatentnnError(
                    "set_gains needs dynamic_reconfigure: apt-get install "
                    "python3-dynamic-reconfigure (or source franka_ros)"
                ) from exc
            try:
                self._gains = Client(self.cfg.gains_node, timeout=self.cfg.ros_timeout_s)
            except self._rospy.ROSException as exc:
                raise LatentnnError(f"set_gains: {self.cfg.gains_node}: {exc}") from exc
        config = {
            "translational_stiffness": float(translational),
            "rotational_stiffness": float(rotational),
        }
        # a service call has no timeout of its own: a hung reconfigure node must not
        # block the server, so it runs in a thread the server stops waiting for
        done: dict[str, Any] = {}

        def call() -> None:
            try:
                self._gains.update_configuration(config)
                done["ok"] = True
            except Exception as exc:  # noqa: BLE001 - reported below as one line
                done["error"] = exc

        worker = threading.Thread(target=call, daemon=True)
        worker.start()
        worker.join(self.cfg.ros_timeout_s)
        if "ok" not in done:
            why = done.get("error", f"no answer within {self.cfg.ros_timeout_s:g} s")
            raise LatentnnError(f"set_gains: {self.cfg.gains_node}: {why}")

    def close(self) -> None:
        for sub in self._subs:
            sub.unregister()
