"""Scripted demonstrators for the robosuite tasks (ground-truth state machines).

Each policy is built as ``Policy(env, rng)``, reads only ``info["gt"]`` (see
:meth:`latentnn.envs.robosuite_tasks.RobosuiteTaskEnv._ground_truth`) and
returns float32 ``[7]`` actions in [-1, 1] for robosuite's OSC_POSE delta
controller: ``a[0:3]`` moves the end-effector (1.0 asks for 5 cm; at 10 Hz it
covers ~2 cm a step), ``a[3:6]`` rotates it (axis-angle, world frame),
``a[6]`` closes (+1) or opens (-1) the gripper (~6 steps from open to closed).

Gaussian noise from ``rng`` on the motion dims makes demos differ; every
controller is closed-loop, so the noise is corrected on the next step.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: proportional gain, action units per metre of position error
POS_GAIN = 25.0
#: proportional gain, action units per radian of orientation error
ROT_GAIN = 2.0
OPEN, CLOSE = -1.0, 1.0


def quat_to_mat(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = np.asarray(quat_xyzw, dtype=np.float64) / np.linalg.norm(quat_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_error(r_des: np.ndarray, r_cur: np.ndarray) -> np.ndarray:
    """Axis-angle vector (world frame) that rotates ``r_cur`` onto ``r_des``."""
    r = r_des @ r_cur.T
    angle = np.arccos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    norm = np.linalg.norm(axis)
    if norm < 1e-8:
        return np.zeros(3)
    return axis / norm * angle


def top_down(theta: float) -> np.ndarray:
    """Gripper pointing down, fingers closing along world direction ``theta``.

    The gripper site's x axis is the finger-closing axis; its z axis points
    from the wrist towards the fingertips.
    """
    x = np.array([np.cos(theta), np.sin(theta), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.stack([x, np.cross(z, x), z], axis=1)


def closing_angle(gt: dict[str, np.ndarray]) -> float:
    """World yaw of the gripper's finger-closing axis."""
    r = quat_to_mat(gt["eef_quat"])
    return float(np.arctan2(r[1, 0], r[0, 0]))


def nearest_equivalent(target: float, current: float, period: float) -> float:
    """The angle ``target + k * period`` closest to ``current``."""
    return current + (target - current + period / 2) % period - period / 2


def yaw_of(quat_xyzw: np.ndarray) -> float:
    """Yaw of a body's x axis about world z."""
    r = quat_to_mat(quat_xyzw)
    return float(np.arctan2(r[1, 0], r[0, 0]))


class ScriptedRobosuitePolicy:
    """Shared plumbing: a phase name, phase step counter, noise, P-controllers."""

    #: std of the Gaussian action noise on the 6 motion dims
    noise_std = 0.1
    #: smaller noise where the motion must be precise (grasping, placing)
    fine_noise_std = 0.03
    fine_phases: tuple[str, ...] = ("descend", "close", "place", "release")

    def __init__(self, env: Any, rng: np.random.Generator) -> None:
        self.env = env
        self.rng = rng
        self.phase = "start"
        self.phase_steps = 0

    def reset(self, info: dict[str, Any]) -> None:
        self.phase = self.first_phase
        self.phase_steps = 0
        self._reset(info["gt"])

    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        gt = info["gt"]
        before = self.phase
        action = self._act(gt)
        self.phase_steps = self.phase_steps + 1 if self.phase == before else 0
        std = self.fine_noise_std if self.phase in self.fine_phases else self.noise_std
        action[:6] += self.rng.normal(0.0, std, 6)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    # ---- to override ----------------------------------------------------
    first_phase = "start"

    def _reset(self, gt: dict[str, np.ndarray]) -> None:
        pass

    def _act(self, gt: dict[str, np.ndarray]) -> np.ndarray:
        raise NotImplementedError

    # ---- helpers ----------------------------------------------------------
    def goto(self, phase: str) -> None:
        self.phase = phase

    @staticmethod
    def command(
        gt: dict[str, np.ndarray],
        target: np.ndarray,
        gripper: float,
        theta: float | None = None,
        gain: float = POS_GAIN,
    ) -> np.ndarray:
        """Action moving the eef to ``target``, closing axis to ``theta`` (top-down)."""
        action = np.zeros(7)
        action[:3] = np.clip((np.asarray(target) - gt["eef_pos"]) * gain, -1.0, 1.0)
        r_cur = quat_to_mat(gt["eef_quat"])
        if theta is None:
            theta = closing_angle(gt)
        action[3:6] = np.clip(rotation_error(top_down(theta), r_cur) * ROT_GAIN, -1.0, 1.0)
        action[6] = gripper
        return action


def _horizontal(v: np.ndarray) -> float:
    return float(np.linalg.norm(v[:2]))


class _PickMixin:
    """Reach above an object, descend around it and close the gripper."""

    #: height of the grasp point above the object's body origin, metres
    grasp_dz = 0.0
    #: steps to keep the gripper closing before lifting
    close_steps = 5

    def pick_action(
        self, gt: dict[str, np.ndarray], obj_pos: np.ndarray, theta: float
    ) -> np.ndarray | None:
        """Drive phases reach -> close; returns None once the grasp is done."""
        grasp = obj_pos + np.array([0.0, 0.0, self.grasp_dz])
        err = grasp - gt["eef_pos"]
        if self.phase == "reach":
            # descend along a cone over the object so the fingers never hit it
            hover = min(0.1, 0.02 + 2.5 * _horizontal(err))
            target = grasp + np.array([0.0, 0.0, hover])
            yaw_err = abs(theta - closing_angle(gt))
            if _horizontal(err) < 0.015 and yaw_err < 0.25:
                self.goto("descend")
            return self.command(gt, target, OPEN, theta)
        if self.phase == "descend":
            if abs(err[2]) < 0.01 and _horizontal(err) < 0.012:
                self.goto("close")
            elif _horizontal(err) > 0.03:
                self.goto("reach")
            return self.command(gt, grasp, OPEN, theta)
        if self.phase == "close":
            if self.phase_steps >= self.close_steps:
                return None
            return self.command(gt, grasp, CLOSE, theta)
        return None


class LiftPolicy(_PickMixin, ScriptedRobosuitePolicy):
    """reach (open) -> descend -> close -> lift 15 cm."""

    first_phase = "reach"

    def _reset(self, gt: dict[str, np.ndarray]) -> None:
        self.lift_height = gt["cube_pos"][2] + self.rng.uniform(0.1, 0.15)

    def _act(self, gt: dict[str, np.ndarray]) -> np.ndarray:
        cube = gt["cube_pos"]
        theta = nearest_equivalent(yaw_of(gt["cube_quat"]), closing_angle(gt), np.pi / 2)
        if self.phase in ("reach", "descend", "close"):
            action = self.pick_action(gt, cube, theta)
            if action is not None:
                return action
            self.goto("lift")
        target = np.array([cube[0], cube[1], self.lift_height])
        return self.command(gt, target, CLOSE, theta)


class StackPolicy(_PickMixin, ScriptedRobosuitePolicy):
    """Pick cube A (as in Lift), carry it over cube B on a cone, lower, release."""

    first_phase = "reach"
    #: half sizes of cube A and cube B (robosuite Stack), metres
    half_a, half_b = 0.02, 0.025

    def _act(self, gt: dict[str, np.ndarray]) -> np.ndarray:
        cube_a, cube_b = gt["cubeA_pos"], gt["cubeB_pos"]
        theta_a = nearest_equivalent(yaw_of(gt["cubeA_quat"]), closing_angle(gt), np.pi / 2)
        if self.phase in ("reach", "descend", "close"):
            action = self.pick_action(gt, cube_a, theta_a)
            if action is not None:
                return action
            self.goto("carry")
        # align A's faces with B's, so A sits flat on B
        theta_b = nearest_equivalent(yaw_of(gt["cubeB_quat"]), closing_angle(gt), np.pi / 2)
        held = cube_a - gt["eef_pos"]  # where the cube sits in the hand
        place = cube_b + np.array([0.0, 0.0, self.half_a + self.half_b + 0.005])
        err = place - cube_a
        if self.phase == "carry":
            if cube_a[2] < gt["eef_pos"][2] - 0.05 or gt["gripper_qpos"][0] < 0.005:
                self.goto("reach")  # dropped it: pick again
                return self.command(gt, gt["eef_pos"] + [0, 0, 0.03], OPEN)
            hover = min(0.06, 0.01 + 1.5 * _horizontal(err))
            target = place + np.array([0.0, 0.0, hover]) - held
            if cube_a[2] < place[2] + 0.5 * hover:
                # still low: rise first, so A does not sweep into B
                target[:2] = gt["eef_pos"][:2] + 0.3 * (target[:2] - gt["eef_pos"][:2])
            if _horizontal(err) < 0.012:
                self.goto("place")
            return self.command(gt, target, CLOSE, theta_b)
        if self.phase == "place":
            if _horizontal(err) > 0.02:
                self.goto("carry")
            elif err[2] > -0.008:
                self.goto("release")
            return self.command(gt, place - held, CLOSE, theta_b)
        if self.phase == "release":
            if self.phase_steps >= 6:
                self.goto("reach")  # not stacked after releasing: start over
            return self.command(gt, gt["eef_pos"], OPEN, theta_b)
        raise AssertionError(f"unknown phase {self.phase}")


class DoorPolicy(ScriptedRobosuitePolicy):
    """Grasp the lever handle, turn it down past the latch, pull the door open.

    The door turns about a vertical hinge; while pulling, the gripper follows
    the handle's circle (tangent = hinge axis x (handle - hinge)).
    """

    first_phase = "reach"
    fine_phases = ("descend", "close")
    #: handle angle (rad) beyond which the latch clears the frame
    unlatch_angle = 0.6
    #: sign of the handle turn: +1 pushes the lever end down
    turn_sign = 1.0
    pull_sign = 1.0

    def _act(self, gt: dict[str, np.ndarray]) -> np.ndarray:
        handle = gt["handle_pos"]
        axis = gt["latch_axis"]
        theta = nearest_equivalent(float(np.arctan2(axis[1], axis[0])), closing_angle(gt), np.pi)
        err = handle - gt["eef_pos"]
        if self.phase == "reach":
            hover = min(0.08, 0.02 + 2.5 * _horizontal(err))
            if _horizontal(err) < 0.015:
                self.goto("descend")
            return self.command(gt, handle + np.array([0, 0, hover]), OPEN, theta)
        if self.phase == "descend":
            if abs(err[2]) < 0.01 and _horizontal(err) < 0.012:
                self.goto("close")
            return self.command(gt, handle, OPEN, theta)
        if self.phase == "close":
            if self.phase_steps >= 5:
                self.goto("turn")
            return self.command(gt, handle, CLOSE, theta)
        if self.phase == "turn":
            if self.turn_sign * gt["handle_qpos"][0] > self.unlatch_angle:
                self.goto("pull")
            target = gt["eef_pos"] + np.array([0.0, 0.0, -0.04 * self.turn_sign])
            return self.command(gt, target, CLOSE, theta)
        # pull: along the handle's circle about the hinge, keeping the handle turned
        radius = handle - gt["hinge_pos"]
        tangent = np.cross([0.0, 0.0, 1.0], radius)
        tangent = self.pull_sign * tangent / np.linalg.norm(tangent)
        target = gt["eef_pos"] + 0.04 * tangent + np.array([0.0, 0.0, -0.01 * self.turn_sign])
        return self.command(gt, target, CLOSE, theta)
