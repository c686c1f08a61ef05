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


def yaw_of(quat_xyzw: np.ndarray) -> float:
    """Yaw of a body's x axis about world z."""
    r = quat_to_mat(quat_xyzw)
    return float(np.arctan2(r[1, 0], r[0, 0]))


def closing_angle(gt: dict[str, np.ndarray]) -> float:
    """World yaw of the gripper's finger-closing axis (the eef site's x axis)."""
    return yaw_of(gt["eef_quat"])


def nearest_equivalent(target: float, current: float, period: float) -> float:
    """The angle ``target + k * period`` closest to ``current``."""
    return current + (target - current + period / 2) % period - period / 2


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


def _width(gt: dict[str, np.ndarray]) -> float:
    """Distance between the two finger joints' positions (0 closed, ~0.08 open)."""
    return float(gt["gripper_qpos"][0] - gt["gripper_qpos"][1])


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
            if self.phase_steps >= 12:
                self.goto("reach")  # not stacked after releasing: start over
            return self.command(gt, gt["eef_pos"], OPEN, theta_b)
        raise AssertionError(f"unknown phase {self.phase}")


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` about unit vector ``axis`` (Rodrigues)."""
    x, y, z = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


class DoorPolicy(ScriptedRobosuitePolicy):
    """Grasp the lever handle, turn it past the latch, pull the door open.

    A plain top-down grasp is impossible: the Panda hand is ~21 cm long along
    its finger axis and the lever sits only ~8 cm in front of the door panel.
    So the gripper tilts by ``tilt`` about the lever, hand leaning away from
    the door, fingers pinching across the lever. Turning the handle (the
    latch clears the frame only past ~1.2 rad) rotates the gripper with the
    lever about the latch axis while the grasp point follows the lever's
    circle; then the gripper pulls along the handle's circle about the hinge.
    """

    first_phase = "reach"
    fine_phases = ("approach", "close", "turn")
    #: handle angle (rad) the turn aims for; the latch clears beyond ~1.2
    turn_angle = 1.35
    #: tilt of the gripper away from the door, radians
    tilt = 0.7
    #: stand-off above/in front of the lever before closing in, metres
    standoff = 0.08

    def _grasp_frame(self, gt: dict[str, np.ndarray], handle_angle: float) -> np.ndarray:
        """Gripper orientation grasping the lever when it is turned by ``handle_angle``."""
        n = gt["latch_axis"] / np.linalg.norm(gt["latch_axis"])
        # lever direction at angle 0: from the latch axis to the handle, horizontal
        lever = gt["handle_pos"] - gt["latch_pos"]
        turn_back = axis_rotation(n, -float(gt["handle_qpos"][0]))
        lever0 = turn_back @ lever
        lever0 -= n * (lever0 @ n)
        lever0 /= np.linalg.norm(lever0)
        approach0 = -np.cos(self.tilt) * np.array([0.0, 0.0, 1.0]) + np.sin(self.tilt) * n
        closing0 = np.cross(lever0, approach0)
        turn = axis_rotation(n, handle_angle)
        a, c = turn @ approach0, turn @ closing0
        if c @ quat_to_mat(gt["eef_quat"])[:, 0] < 0:
            c = -c  # the two fingers are interchangeable: take the nearer one
        return np.stack([c, np.cross(a, c), a], axis=1)

    def _command(self, gt, target, gripper, handle_angle: float) -> np.ndarray:
        action = self.command(gt, target, gripper)
        r_err = rotation_error(self._grasp_frame(gt, handle_angle), quat_to_mat(gt["eef_quat"]))
        action[3:6] = np.clip(r_err * ROT_GAIN, -1.0, 1.0)
        return action

    def _act(self, gt: dict[str, np.ndarray]) -> np.ndarray:
        handle, latch = gt["handle_pos"], gt["latch_pos"]
        n = gt["latch_axis"] / np.linalg.norm(gt["latch_axis"])
        angle = float(gt["handle_qpos"][0])
        err = handle - gt["eef_pos"]
        if self.phase == "reach":
            # come in along the gripper's approach axis
            # stop above the lever along the approach axis, a little higher
            # still: the door-side finger hangs ~3 cm below the grasp point
            approach = self._grasp_frame(gt, angle)[:, 2]
            target = handle - self.standoff * approach + np.array([0.0, 0.0, 0.02])
            r_err = rotation_error(self._grasp_frame(gt, angle), quat_to_mat(gt["eef_quat"]))
            if np.linalg.norm(target - gt["eef_pos"]) < 0.02 and np.linalg.norm(r_err) < 0.2:
                self.goto("approach")
            return self._command(gt, target, OPEN, angle)
        if self.phase == "approach":
            if np.linalg.norm(err) < 0.012:
                self.goto("close")
            return self._command(gt, handle, OPEN, angle)
        if self.phase == "close":
            if self.phase_steps >= 5:
                self.goto("turn")
            return self._command(gt, handle, CLOSE, angle)
        if self.phase == "turn":
            if angle > self.turn_angle - 0.05:
                self.goto("pull")
            goal = min(angle + 0.4, self.turn_angle)
            # the grasp point follows the lever's circle about the latch axis
            ahead = latch + axis_rotation(n, goal - angle) @ (handle - latch)
            return self._command(gt, gt["eef_pos"] + ahead - handle, CLOSE, goal)
        # pull: along the handle's circle about the vertical hinge, lever held turned
        radius = handle - gt["hinge_pos"]
        tangent = np.cross([0.0, 0.0, 1.0], radius)
        tangent /= np.linalg.norm(tangent)
        hold = latch + axis_rotation(n, self.turn_angle - angle) @ (handle - latch) - handle
        return self._command(gt, gt["eef_pos"] + 0.04 * tangent + hold, CLOSE, self.turn_angle)


class MoveCanPolicy(_PickMixin, ScriptedRobosuitePolicy):
    """Pick the can top-down, lift it over the bin walls, lower it into its
    target quadrant, release and move up (success needs the hand away)."""

    first_phase = "reach"
    fine_phases = ("descend", "close", "lower", "release")
    #: can body origin above its bottom, metres (robosuite CanObject)
    can_bottom = 0.06
    #: height of the bins' walls above the bin origin, metres
    wall_height = 0.1

    def _reset(self, gt: dict[str, np.ndarray]) -> None:
        low, high = gt["target_low"], gt["target_high"]
        # aim at the part of the quadrant nearest the robot base (shorter
        # reach), 5-7 cm in from the dividers so the can clears them
        self.drop_xy = np.array(
            [low[0] + self.rng.uniform(0.05, 0.07), low[1] + self.rng.uniform(0.06, 0.08)]
        )
        self.drop_xy = np.minimum(self.drop_xy, high[:2] - 0.05)
        self.carry_z = low[2] + self.wall_height + self.can_bottom + 0.06

    def _act(self, gt: dict[str, np.ndarray]) -> np.ndarray:
        can = gt["can_pos"]
        theta = closing_angle(gt)  # a cylinder: any yaw will do
        if self.phase in ("reach", "descend", "close"):
            action = self.pick_action(gt, can, theta)
            if action is not None:
                return action
            self.goto("carry")
        held = can - gt["eef_pos"]
        floor_z = gt["target_low"][2]
        if self.phase == "carry":
            if can[2] < gt["eef_pos"][2] - 0.06 and can[2] < floor_z + 0.1:
                self.goto("reach")  # dropped it: pick again
                return self.command(gt, gt["eef_pos"] + [0, 0, 0.03], OPEN, theta)
            goal = np.array([self.drop_xy[0], self.drop_xy[1], self.carry_z])
            target = goal - held
            if can[2] < self.carry_z - 0.04:
                # rise over the walls before moving sideways
                target[:2] = gt["eef_pos"][:2] + 0.2 * (target[:2] - gt["eef_pos"][:2])
            if _horizontal(goal - can) < 0.02:
                self.goto("lower")
            return self.command(gt, target, CLOSE, theta)
        if self.phase == "lower":
            goal = np.array([self.drop_xy[0], self.drop_xy[1], floor_z + self.can_bottom + 0.01])
            if can[2] - goal[2] < 0.008:
                self.goto("release")
                self.release_width = _width(gt)
            return self.command(gt, goal - held, CLOSE, theta)
        if self.phase == "release":
            # the gripper command ramps, so opening starts a few steps late
            if _width(gt) > self.release_width + 0.01 or self.phase_steps >= 10:
                self.goto("retreat")
            return self.command(gt, gt["eef_pos"], OPEN, theta)
        # retreat: straight up, gripper open
        return self.command(gt, np.array([can[0], can[1], can[2] + 0.12]), OPEN, theta)
