"""The paper's four simulated tasks (Lift, Door, Stack, MoveCan) on robosuite.

Every task: a Panda arm under robosuite's OSC_POSE controller (7-D delta
end-effector pose + gripper action in [-1, 1], ``input_ref_frame="base"``),
10 Hz control, two 'frontview' + 'robot0_eye_in_hand' cameras rendered upright.
robosuite's own reward and ``done`` are ignored (``ignore_done=True``, a huge
horizon): :class:`PixelTaskEnv` computes the sparse reward from
``_is_success`` (robosuite's ``_check_success``) and handles truncation.

Rendering defaults favour speed (see ``benchmarks/results/env_speed.md``):
reflections, shadows and multisample anti-aliasing are off unless asked for.
Reflections (the floor and table are reflective) make MuJoCo draw the scene
twice, and 4x MSAA roughly doubles the cost again under software (Mesa) EGL.
"""

from __future__ import annotations

import importlib
import logging
import os
from typing import Any

import numpy as np

from latentnn.envs.base import PixelTaskEnv
from latentnn.errors import LatentnnError

# robosuite forces EGL on Linux anyway; set it before mujoco is imported so a
# user's MUJOCO_GL=osmesa still wins.
os.environ.setdefault("MUJOCO_GL", "egl")


def _drop_below_error(record: logging.LogRecord) -> bool:
    return record.levelno >= logging.ERROR


# robosuite logs several warnings on import (no private macro file, optional
# packages) and per env (controller parts a Panda lacks). A logger filter,
# unlike a level, survives robosuite's own logger setup, so add it first.
logging.getLogger("robosuite_logs").addFilter(_drop_below_error)

_GL_HINT = "install libegl1 libgl1-mesa-dri (EGL), or libosmesa6 and set MUJOCO_GL=osmesa"

try:
    import mujoco
    import robosuite.macros as rs_macros
    import robosuite.utils.transform_utils as rs_transform
    from robosuite.controllers import load_composite_controller_config
    from robosuite.environments.manipulation.door import Door
    from robosuite.environments.manipulation.lift import Lift
    from robosuite.environments.manipulation.pick_place import PickPlace
    from robosuite.environments.manipulation.stack import Stack
except ImportError as exc:
    raise LatentnnError(
        f"robosuite/MuJoCo is not installed (missing module {exc.name!r}): "
        "run `pip install -e '.[sim]'`"
    ) from exc
except RuntimeError as exc:  # mujoco rejects a bad MUJOCO_GL at import time
    raise LatentnnError(f"MuJoCo rendering is misconfigured ({exc}): {_GL_HINT}") from exc


CAMERAS = ("frontview", "robot0_eye_in_hand")
CONTROL_FREQ = 10
_HORIZON = 10**9  # robosuite's own horizon; PixelTaskEnv truncates at max_steps


class CentredCanPickPlace(PickPlace):
    """PickPlace with the robot base centred between the two bins.

    The paper's appendix places the base "at the middle of the two bins" for
    move-a-can. robosuite's PickPlace puts the Panda base at
    ``base_xpos_offset["bins"] = (-0.5, -0.1, 0)``, i.e. 0.115 m towards the
    source bin (bins at y = -0.25 and y = 0.28). We keep its x and z and set y
    to the bins' mid-point (0.015 with the default bin positions). The XML
    element edited here is the one merged into the task model, so the change
    reaches the compiled simulation (checked in tests/test_robosuite_envs.py).
    """

    def _load_model(self) -> None:
        super()._load_model()
        robot_model = self.robots[0].robot_model
        base = np.array(robot_model.base_xpos_offset["bins"], dtype=np.float64)
        base[1] = 0.5 * (self.bin1_pos[1] + self.bin2_pos[1])
        robot_model.set_base_xpos(base)


def _panda_osc_pose_config() -> dict[str, Any]:
    """robosuite's BASIC composite config (OSC_POSE arm), trimmed to the parts a Panda has."""
    cfg = load_composite_controller_config(controller="BASIC", robot="Panda")
    # The BASIC file also configures torso/head/base/legs/left; a Panda has
    # none, and robosuite warns about each one on every construction.
    cfg["body_parts"] = {"right": cfg["body_parts"]["right"]}
    if cfg["body_parts"]["right"]["type"] != "OSC_POSE":
        raise LatentnnError("robosuite's BASIC controller is not OSC_POSE: use robosuite==1.5.2")
    return cfg


class RobosuiteTaskEnv(PixelTaskEnv):
    """A robosuite manipulation env behind the :class:`PixelTaskEnv` contract.

    Args:
        image_size: side of each (square) camera image, pixels.
        max_steps: episode length before truncation (env steps at 10 Hz).
        r_done, r_live, seed: see :class:`PixelTaskEnv`.
        shadows, reflections, antialias: rendering quality switches (all off by
            default, for speed; robosuite's defaults have all three on).
        **robosuite_kwargs: passed to the robosuite env constructor (override
            e.g. ``initialization_noise`` or ``table_full_size``).
    """

    camera_names = CAMERAS
    restores_state = True
    #: the robosuite environment class; subclasses set it
    robosuite_cls: type = Lift
    #: extra constructor arguments for ``robosuite_cls``
    robosuite_defaults: dict[str, Any] = {}

    def __init__(
        self,
        image_size: int = 64,
        max_steps: int = 40,
        r_done: float = 100.0,
        r_live: float = -1.0,
        seed: int | None = None,
        shadows: bool = False,
        reflections: bool = False,
        antialias: bool = False,
        **robosuite_kwargs: Any,
    ) -> None:
        super().__init__(image_size, max_steps, r_done, r_live, seed)
        self.shadows, self.reflections, self.antialias = shadows, reflections, antialias
        self._env = self._make_robosuite(robosuite_kwargs)
        self._configure_rendering()
        robot = self._env.robots[0]
        self._eef_site = robot.eef_site_id["right"]
        self._gripper_qpos_idx = np.asarray(robot._ref_gripper_joint_pos_indexes["right"])
        self._image_keys = [f"{name}_image" for name in self.camera_names]
        # Only the two images are read from robosuite's observations; the
        # proprio/object observables would be computed for nothing.
        for name, observable in self._env._observables.items():
            if name not in self._image_keys:
                observable.set_enabled(False)
        self._obs: dict[str, np.ndarray] | None = None
        self._setup_task()

    # ---- construction ------------------------------------------------------
    @classmethod
    def robosuite_kwargs(cls, image_size: int, overrides: dict[str, Any] | None = None) -> dict:
        """The keyword arguments this task passes to ``robosuite_cls``."""
        kwargs: dict[str, Any] = dict(
            robots="Panda",
            controller_configs=_panda_osc_pose_config(),
            has_renderer=False,
            has_offscreen_renderer=True,
            use_camera_obs=True,
            camera_names=list(cls.camera_names),
            camera_heights=image_size,
            camera_widths=image_size,
            control_freq=CONTROL_FREQ,
            reward_shaping=False,
            ignore_done=True,
            horizon=_HORIZON,
            # a soft reset reuses the compiled model and GL context (ms, not s)
            hard_reset=False,
            # what robosuite draws once, when it builds the model (Lift's cube size, in
            # 0.020-0.022 m) is then the same in every env of a task; every episode's
            # draws come from the env's own reset seed (_reset_sim)
            seed=0,
        )
        kwargs.update(cls.robosuite_defaults)
        kwargs.update(overrides or {})
        return kwargs

    def _make_robosuite(self, overrides: dict[str, Any]):
        kwargs = self.robosuite_kwargs(self.image_size, overrides)
        # robosuite renders bottom-up (OpenGL) unless told otherwise; the
        # convention is read once, when the camera sensors are built here.
        previous = rs_macros.IMAGE_CONVENTION
        rs_macros.IMAGE_CONVENTION = "opencv"
        try:
            return self.robosuite_cls(**kwargs)
        except (mujoco.FatalError, RuntimeError, ImportError, AttributeError, OSError) as exc:
            gl = os.environ.get("MUJOCO_GL", "")
            raise LatentnnError(
                f"MuJoCo could not render offscreen with MUJOCO_GL={gl!r} "
                f"({type(exc).__name__}: {exc}): {_GL_HINT}"
            ) from exc
        finally:
            rs_macros.IMAGE_CONVENTION = previous

    def _configure_rendering(self) -> None:
        sim = self._env.sim
        ctx = sim._render_context_offscreen
        flags = mujoco.mjtRndFlag
        ctx.scn.flags[flags.mjRND_SHADOW] = int(self.shadows)
        ctx.scn.flags[flags.mjRND_REFLECTION] = int(self.reflections)
        model = sim.model._model
        if not self.antialias:
            model.vis.quality.offsamples = 0
        # Re-creating the GL context (here: by resizing the offscreen buffer
        # from robosuite's 640x480 to the image size) applies offsamples.
        ctx.update_offscreen_size(self.image_size, self.image_size)

    def _setup_task(self) -> None:
        """Cache simulator ids for ``_task_ground_truth``; subclasses override."""

    # ---- PixelTaskEnv hooks --------------------------------------------------
    def _reset_sim(self, rng: np.random.Generator, options: dict[str, Any]) -> None:
        # robosuite's placement samplers and robot init noise hold a reference
        # to env.rng, so reseed that generator in place from our own stream.
        seed = int(rng.integers(2**63))
        self._env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        self._obs = self._env.reset()
        if "state" in options:
            self._restore(np.asarray(options["state"], dtype=np.float64))

    def _restore(self, state: np.ndarray) -> None:
        """Put the sim in a recorded _sim_state (MuJoCo's flattened time, qpos, qvel) right
        after a reset. What the reset drew that the state does not hold (e.g. Door's
        frame pose, a model property) stays as drawn: reset with the recording's seed."""
        sim = self._env.sim
        if np.array_equal(sim.get_state().flatten(), state):
            return  # the reset (with the recording's seed) drew it: nothing to redo
        sim.set_state_from_flattened(state)
        sim.forward()
        # the controllers' references (goal, nullspace joints) were set at the reset pose
        for robot in self._env.robots:
            for controller in robot.composite_controller.part_controllers.values():
                controller.update(force=True)
                controller.update_initial_joints(controller.joint_pos)
                controller.reset_goal()
        # restart the observables' sampling timers as a reset leaves them, so that the
        # frames of the steps that follow are sampled at the substeps they were recorded at
        for observable in self._env._observables.values():
            observable.reset()
        self._obs = self._env._get_observations(force_update=True)

    def _apply_action(self, action: np.ndarray) -> None:
        self._obs, _, _, _ = self._env.step(action.astype(np.float64))

    def _render_cameras(self) -> list[np.ndarray]:
        if self._obs is None:
            raise LatentnnError("call reset() before step() or render()")
        return [np.ascontiguousarray(self._obs[key]) for key in self._image_keys]

    def _render_cameras_at(self, size: int) -> list[np.ndarray]:
        """Video frames at ``size`` pixels from robosuite's own offscreen context (a second
        GL context would leave it non-current and spoil the observations that follow); its
        buffer grows to ``size`` once, which leaves the observations' pixels as they were."""
        sim = self._env.sim
        ctx = sim._render_context_offscreen
        if min(ctx.con.offWidth, ctx.con.offHeight) < size:
            ctx.update_offscreen_size(size, size)
        # sim.render reads bottom-up (OpenGL): flip to upright like the observations
        return [
            np.ascontiguousarray(sim.render(width=size, height=size, camera_name=name)[::-1])
            for name in self.camera_names
        ]

    def _is_success(self) -> bool:
        return bool(self._env._check_success())

    def _sim_state(self) -> np.ndarray:
        return np.asarray(self._env.sim.get_state().flatten(), dtype=np.float64)

    def _ground_truth(self) -> dict[str, np.ndarray]:
        data = self._env.sim.data
        gt = {
            "eef_pos": np.array(data.site_xpos[self._eef_site]),
            # (x, y, z, w), robosuite's convention
            "eef_quat": np.asarray(
                rs_transform.mat2quat(data.site_xmat[self._eef_site].reshape(3, 3)), np.float64
            ),
            # two finger joints; ~0.04 / -0.04 wide open, ~0 closed on nothing
            "gripper_qpos": np.array(data.qpos[self._gripper_qpos_idx]),
        }
        gt.update(self._task_ground_truth())
        return gt

    def _task_ground_truth(self) -> dict[str, np.ndarray]:
        return {}

    # ---- helpers ------------------------------------------------------------
    @property
    def robosuite_env(self):
        """The wrapped robosuite environment (for tests and analysis)."""
        return self._env

    def _body_pose(self, body_id: int) -> tuple[np.ndarray, np.ndarray]:
        """World position and (x, y, z, w) quaternion of body ``body_id``."""
        data = self._env.sim.data
        quat = rs_transform.convert_quat(np.array(data.body_xquat[body_id]), to="xyzw")
        return np.array(data.body_xpos[body_id]), quat

    def close(self) -> None:
        env = getattr(self, "_env", None)
        if env is not None:
            env.close()
            self._env = None


class LiftEnv(RobosuiteTaskEnv):
    """Lift the cube more than 4 cm above the table."""

    task = "lift"
    robosuite_cls = Lift

    def _setup_task(self) -> None:
        self._cube = self._env.cube_body_id

    def _task_ground_truth(self) -> dict[str, np.ndarray]:
        pos, quat = self._body_pose(self._cube)
        return {"cube_pos": pos, "cube_quat": quat}


class StackEnv(RobosuiteTaskEnv):
    """Put cube A (red, 4 cm) on cube B (green, 5 cm) and let go."""

    task = "stack"
    robosuite_cls = Stack

    def _setup_task(self) -> None:
        self._cube_a = self._env.cubeA_body_id
        self._cube_b = self._env.cubeB_body_id

    def _task_ground_truth(self) -> dict[str, np.ndarray]:
        a_pos, a_quat = self._body_pose(self._cube_a)
        b_pos, b_quat = self._body_pose(self._cube_b)
        return {"cubeA_pos": a_pos, "cubeA_quat": a_quat, "cubeB_pos": b_pos, "cubeB_quat": b_quat}


class DoorEnv(RobosuiteTaskEnv):
    """Turn the latched handle and open the door past 0.3 rad."""

    task = "door"
    robosuite_cls = Door

    def _setup_task(self) -> None:
        env = self._env
        self._hinge_joint = env.sim.model.joint_name2id(env.door.joints[0])
        self._latch_joint = env.sim.model.joint_name2id(env.door.joints[1])

    def _task_ground_truth(self) -> dict[str, np.ndarray]:
        env = self._env
        data = env.sim.data
        return {
            "handle_pos": np.array(data.site_xpos[env.door_handle_site_id]),
            "hinge_qpos": np.array([data.qpos[env.hinge_qpos_addr]]),
            "handle_qpos": np.array([data.qpos[env.handle_qpos_addr]]),
            # world position of the hinge axis (vertical) and the latch axis
            "hinge_pos": np.array(data.xanchor[self._hinge_joint]),
            "latch_pos": np.array(data.xanchor[self._latch_joint]),
            "latch_axis": np.array(data.xaxis[self._latch_joint]),
        }


class MoveCanEnv(RobosuiteTaskEnv):
    """Carry the soda can from the left bin into its quadrant of the right bin.

    robosuite PickPlace with only the can, on :class:`CentredCanPickPlace`.
    Success is robosuite's: the can inside its target quadrant, below the bin
    rim, with the gripper moved away from it.
    """

    task = "move_can"
    robosuite_cls = CentredCanPickPlace
    robosuite_defaults = {"single_object_mode": 2, "object_type": "can"}

    def _setup_task(self) -> None:
        env = self._env
        self._can = env.obj_body_id[env.objects[env.object_id].name]
        # The can's target quadrant of bin 2, as in robosuite's not_in_bin():
        # objects 0/2 take the low-x half, objects 0/1 the low-y half.
        idx = env.object_id
        half = env.bin_size[:2] / 2
        low = np.array(env.bin2_pos[:2], dtype=np.float64)
        if idx in (0, 2):
            low[0] -= half[0]
        if idx < 2:
            low[1] -= half[1]
        z = float(env.bin2_pos[2])
        self._target_low = np.array([low[0], low[1], z])
        self._target_high = np.array([low[0] + half[0], low[1] + half[1], z + 0.1])

    def _task_ground_truth(self) -> dict[str, np.ndarray]:
        pos, quat = self._body_pose(self._can)
        return {
            "can_pos": pos,
            "can_quat": quat,
            "target_pos": (self._target_low + self._target_high) / 2,
            "target_low": self._target_low.copy(),
            "target_high": self._target_high.copy(),
        }


#: robomimic's env type of a robosuite env (robomimic.envs.env_base.EnvType.ROBOSUITE_TYPE)
ROBOMIMIC_ROBOSUITE_TYPE = 1


def robomimic_env_args(task: str, image_size: int) -> dict[str, Any]:
    """robomimic's ``env_args`` for demos of ``task``: robosuite's env name and the kwargs
    our task builds it with, so robomimic's ``EnvUtils.create_env_from_metadata`` rebuilds
    it. move_can's class (the robot base centred between the bins) is registered with
    robosuite when this module is imported."""
    from latentnn.envs import TASKS

    cls = getattr(importlib.import_module(TASKS[task][0]), TASKS[task][1])
    return {
        "env_name": cls.robosuite_cls.__name__,
        "type": ROBOMIMIC_ROBOSUITE_TYPE,
        "env_kwargs": cls.robosuite_kwargs(image_size),
    }
