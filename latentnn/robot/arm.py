"""What a robot server drives: the arm side of the protocol.

A server (``server.py``) owns the transport, sessions, deadlines, the
watchdog and the safety limits; an :class:`Arm` only executes poses that have
already passed them. Implementations: ``sim_arm.SimArm`` (a robosuite task)
and ``ros_bridge.RosArm`` (franka_ros over ROS 1).
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np


class Arm(abc.ABC):
    #: settings the client must share (image size, cameras); part of the config hash
    config: dict[str, Any] = {}
    #: True where the controller keeps no equilibrium between steps (robosuite's OSC_POSE
    #: aims each step from the measured pose): the server then reports and limits from
    #: ``reference_pose`` after every move, so a client's delta applies to the measured
    #: pose, as the same action does in-process. False (an impedance controller): from
    #: the last pose sent, the equilibrium.
    tracks_measured: bool = False

    @abc.abstractmethod
    def state(self) -> dict[str, Any]:
        """``pose`` float64 [7], ``gripper`` (m), ``frames`` uint8 [2, H, W, 3] or None,
        ``success`` bool or None."""

    def reference_pose(self) -> np.ndarray:
        """The pose the next step is limited from: the last commanded equilibrium where
        the arm has one (an impedance controller's measured pose lags it), else the
        measured pose. Cheap: no camera frames."""
        return np.asarray(self.state()["pose"], dtype=np.float64)

    @abc.abstractmethod
    def move(self, pose: np.ndarray, gripper: float) -> str:
        """Track ``pose`` (inside the limits already) and set the gripper; one control
        step. Returns ``ok`` or ``reflex`` (the arm stopped itself)."""

    @abc.abstractmethod
    def reset(self, seed: int | None) -> None:
        """Go to the start pose with the gripper open (the simulator: a new episode)."""

    @abc.abstractmethod
    def recover(self) -> bool:
        """Clear an error/reflex state; True when the arm accepts commands again."""

    @abc.abstractmethod
    def hold(self) -> None:
        """Keep the last commanded pose (commands stopped, or ``stop``)."""

    def set_gains(self, translational: float, rotational: float) -> None:
        """Cartesian stiffness, N/m and Nm/rad; arms without gains ignore it."""
        return None

    def close(self) -> None:
        """Release the simulator / ROS node."""
        return None
