"""A robosuite task as the arm behind a robot server (``latentnn robot-server --sim``).

Poses are in the Panda's base frame (the robosuite world frame minus the base
position; the base is not rotated in any of our tasks). A ``move`` is one
10 Hz control step of the same OSC_POSE controller the in-process env uses:
the target pose becomes the controller's delta from the measured pose, in
its units (0.05 m, 0.5 rad). The arm ``tracks_measured``: the server reports the
measured pose as the commanded one after each move, so ``RobotEnv`` applies the next
delta to it and an action moves the arm as the same action does in-process (scripted
demos recorded in-process replay through the server). Frames are rendered here,
server-side, in the thread that built the arm: MuJoCo's EGL context is current in that
thread only, and a ``move`` stepped from another thread renders black frames (measured:
mean pixel ~1 of 255), though poses and success are right. ``latentnn robot-server``
builds and steps it in its main thread.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from latentnn.envs import make_env
from latentnn.robot.arm import Arm
from latentnn.robot.safety import quat_conj, quat_mul, quat_normalize, quat_to_rotvec


class SimArm(Arm):
    # robosuite's OSC_POSE has no equilibrium that outlasts a step: each move aims from
    # the measured pose, so deltas must be applied to it (demos then replay as in-process)
    tracks_measured = True

    def __init__(self, task: str, image_size: int = 64, seed: int | None = None) -> None:
        self.env = make_env(task, image_size=image_size, seed=seed)
        if not hasattr(self.env, "robosuite_env"):
            raise ValueError(
                f"--sim needs a robosuite task (lift, door, stack, move_can), not {task!r}"
            )
        rs = self.env.robosuite_env
        robot = rs.robots[0]
        sim = rs.sim
        self._base = np.array(
            sim.data.body_xpos[sim.model.body_name2id(robot.robot_model.root_body)]
        )
        self._scale = np.asarray(robot.part_controllers["right"].output_max, dtype=np.float64)
        self.config = {"image_size": int(image_size), "sim": task}
        self._obs, self._info = self.env.reset(seed=seed)
        self.steps = 0

    def _pose(self) -> np.ndarray:
        gt = self._info["gt"]
        return np.concatenate([gt["eef_pos"] - self._base, quat_normalize(gt["eef_quat"])])

    def state(self) -> dict[str, Any]:
        obs = self._obs
        frames = np.stack([obs[:3].transpose(1, 2, 0), obs[3:].transpose(1, 2, 0)])
        return {
            "pose": self._pose(),
            "gripper": float(np.sum(np.abs(self._info["gt"]["gripper_qpos"]))),
            "frames": frames,
            "success": bool(self._info["success"]),
        }

    def reference_pose(self) -> np.ndarray:
        return self._pose()

    def action_for(self, pose: np.ndarray, gripper: float) -> np.ndarray:
        """The 7-D controller action that moves from the measured pose towards ``pose``."""
        current = self._pose()
        rot = quat_to_rotvec(quat_mul(pose[3:], quat_conj(current[3:])))
        delta = np.concatenate([pose[:3] - current[:3], rot]) / self._scale
        return np.concatenate([np.clip(delta, -1.0, 1.0), [gripper]]).astype(np.float32)

    def move(self, pose: np.ndarray, gripper: float) -> str:
        self._obs, _, _, _, self._info = self.env.step(self.action_for(pose, gripper))
        self.steps += 1
        return "ok"

    def reset(self, seed: int | None) -> None:
        self._obs, self._info = self.env.reset(seed=seed)

    def recover(self) -> bool:
        return True

    def hold(self) -> None:
        """The simulator only advances on a move, so it holds by itself."""

    def close(self) -> None:
        self.env.close()
