"""Panda Reacher: a 7-DoF Franka Panda arm must find a hidden goal with its end-effector, from 64x64 images.

Proposed by Choshen & Tamar (2023, ContraBAR); the MAMBA paper's Appendix C. Built on panda-gym's building
blocks: one ``panda_gym.pybullet.PyBullet`` client per env instance (pybullet DIRECT mode, so several envs live
in one process), panda-gym's ``Panda`` robot with end-effector control and its table and floor.

Action (f32[3] in [-1, 1], clipped): the end-effector displacement, exactly as panda-gym's ``Panda`` with
``control_type="ee"`` and a blocked gripper does it: the target is the current end-effector position plus
0.05 x action (its height clipped at >= 0, the table top), joint targets come from pybullet's inverse
kinematics, and position control runs for 20 physics substeps of 2 ms (0.04 s per env step).

Task (f32[3]): the goal position, on a half circle of radius 0.15 at height 0.075:
``goal = GOAL_CENTRE + 0.15 (cos a, sin a, 0)`` with ``a ~ U(-pi/2, pi/2)``. The centre (0.0384, 0, 0.075) is
the end-effector's start position (panda-gym's neutral pose puts it at (0.0384, 0, 0.1974); the robot base
stands at (-0.6, 0, 0) and faces +x) projected down to the goal height; ``a`` in (-pi/2, pi/2) is the half
facing away from the base. So every goal is equally far from the start (0.15 sideways, 0.122 down), the arm
never has to fold back over its own base, and every goal lies above the table (which ends at x = 0.25).

Reward: 1 when the end-effector (panda-gym's ``ee_link``, the point between the fingertips) is within 0.05 of
the goal (distance <= 0.05, as panda-gym's sparse reward counts success), else 0. A sub-episode never ends
early (panda-gym's reach ends on success; here the reward is paid every step the arm stays at the goal).
T x K = 50 x 3, as in ContraBAR.

Observation (``observation_type="image"``, the default): uint8[64, 64, 3] from a fixed camera that sees the arm,
the table and the whole half circle; the goal is NOT drawn (no target body exists). The top 60 rows are the
scene; the bottom 4 rows are a status bar: solid green (0, 255, 0) on a step whose reward is 1, solid black
otherwise (also after ``reset``), so the image alone tells success. ``observation_type="state"`` gives
panda-gym's robot observation instead, f32[6]: end-effector position and velocity (for debugging, scripted
policies and the throughput benchmark; the physics is the same).

Documented choices (deviations from the paper):

* 64x64x3 images instead of the paper's 84x84x4, to match mamba-rl's 64x64 conv encoder (DreamerV3's size).
* Rendering: pybullet's TinyRenderer (CPU), shadows off, one render per step. The stock Panda visual meshes have
  ~100k triangles, which TinyRenderer draws at only ~50 frames/s whatever the resolution (the cost is per
  triangle); the arm is therefore loaded from a copy of pybullet_data's ``panda.urdf`` whose visual meshes are
  its collision meshes (~3.5k triangles: the same shapes, coarser), which renders ~10x faster and looks the
  same at 64x64. The physics (collision shapes, inertias, joints) is unchanged. The arm is coloured grey and
  the hand and fingers orange, so the end-effector stands out in a 64x64 image.
* The success cue is a 4-row status bar below a 60-row scene (rather than paint over the scene), so the scene
  never changes with the reward and the bar is never confused with the scene.
* ``render()`` returns the same picture (scene plus status bar) at ``render_size`` (128) pixels.

Needs the ``panda`` extra (``pip install "mamba-rl[panda]"``); importing this module does not import pybullet.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import importlib.util
import math
import os
import sys
import tempfile
import weakref
from typing import Any

import gymnasium
import numpy as np

from mamba_rl.envs.core import check_episode_lengths, set_task_on_reset

GOAL_CENTRE = (0.0384, 0.0, 0.075)  # the end-effector start (x, y) at the goal height
GOAL_CIRCLE_RADIUS = 0.15
GOAL_RADIUS = 0.05
SUB_EPISODE_LENGTH = 50
NUM_SUB_EPISODES = 3
IMAGE_SIZE = 64
STATUS_BAR_FRACTION = 16  # the status bar is image_size // 16 rows (4 of 64)
SUCCESS_COLOUR = (0, 255, 0)
NO_SUCCESS_COLOUR = (0, 0, 0)
INSTALL_HINT = 'pip install "mamba-rl[panda]"'
DESCRIPTION = "Panda arm finds a hidden goal on a half circle, from 64x64 images (panda-gym)"

ROBOT_BASE_POSITION = (-0.6, 0.0, 0.0)  # panda-gym's PandaReach layout
CAMERA_TARGET = (-0.1, 0.0, 0.1)
CAMERA_DISTANCE = 0.9
CAMERA_YAW = 60.0  # degrees
CAMERA_PITCH = -40.0
CAMERA_FOV = 60.0
ARM_COLOUR = (0.55, 0.55, 0.6, 1.0)
HAND_COLOUR = (1.0, 0.5, 0.0, 1.0)
_HAND_LINKS = (8, 9, 10)  # panda_hand, the two fingers


def pybullet_available() -> bool:
    """Whether panda-gym and pybullet are installed (found without importing them)."""
    return all(importlib.util.find_spec(name) is not None for name in ("panda_gym", "pybullet"))


def panda_observation_space(observation_type: str = "image", image_size: int = IMAGE_SIZE) -> gymnasium.spaces.Box:
    """uint8[size, size, 3] images, or f32[6] (end-effector position, velocity) for ``"state"`` (no pybullet needed)."""
    if observation_type == "image":
        return gymnasium.spaces.Box(0, 255, shape=(image_size, image_size, 3), dtype=np.uint8)
    if observation_type == "state":
        return gymnasium.spaces.Box(-10.0, 10.0, shape=(6,), dtype=np.float32)  # panda-gym's bounds
    raise ValueError(f"observation_type must be 'image' or 'state', got {observation_type!r}")


def panda_action_space() -> gymnasium.spaces.Box:
    return gymnasium.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)


def sample_goal(rng: np.random.Generator) -> np.ndarray:
    """f32[3]: a goal on the half circle, angle ~ U(-pi/2, pi/2) around GOAL_CENTRE (see the module docstring)."""
    return goal_at_angle(rng.uniform(-0.5 * np.pi, 0.5 * np.pi))


def goal_at_angle(angle: float) -> np.ndarray:
    """f32[3]: the point of the goal half circle at ``angle`` (radians, 0 straight ahead of the robot)."""
    x, y, z = GOAL_CENTRE
    return np.array(
        (x + GOAL_CIRCLE_RADIUS * math.cos(angle), y + GOAL_CIRCLE_RADIUS * math.sin(angle), z), dtype=np.float32
    )


def low_poly_urdf(data_path: str) -> str:
    """Path of a copy of ``franka_panda/panda.urdf`` whose visual meshes are its collision meshes.

    Written once into the temp directory (named by a hash of the source, replaced atomically, so parallel
    processes share it); mesh paths are absolute, so the copy loads from anywhere.
    """
    robot_dir = os.path.join(data_path, "franka_panda")
    with open(os.path.join(robot_dir, "panda.urdf")) as file:
        source = file.read()
    text = source.replace("package://meshes/visual/", "package://meshes/collision/")
    text = text.replace("package://meshes/", os.path.join(robot_dir, "meshes") + os.sep)
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    path = os.path.join(tempfile.gettempdir(), f"mamba_rl_panda_low_poly_{digest}.urdf")
    if not os.path.exists(path):
        partial = f"{path}.{os.getpid()}.tmp"
        with open(partial, "w") as file:
            file.write(text)
        os.replace(partial, path)
    return path


@contextlib.contextmanager
def _process_stdout_silenced():
    """Send the C-level stdout (file descriptor 1) to /dev/null for a while.

    pybullet's ``connect`` prints its option string there on every new client, which would corrupt
    machine-read output such as ``mamba-rl envs --show ID --json``.
    """
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            try:
                yield
            finally:
                with contextlib.suppress(OSError, AttributeError, TypeError):
                    ctypes.CDLL(None).fflush(None)  # C stdio buffers, while they still point at /dev/null
    finally:
        os.dup2(saved, 1)
        os.close(saved)


@functools.lru_cache(maxsize=None)
def _load_simulator():
    """(pybullet module, panda-gym's PyBullet, a low-poly Panda subclass); a clear ImportError without the extra."""
    try:
        import pybullet  # the [panda] extra
        import pybullet_data  # the [panda] extra
        from panda_gym.envs.robots.panda import Panda  # the [panda] extra
        from panda_gym.pybullet import PyBullet  # the [panda] extra
    except ImportError as error:
        raise ImportError(f"PandaReacher needs panda-gym and pybullet: {INSTALL_HINT}") from error

    class LowPolyPanda(Panda):
        """panda-gym's Panda, loaded from ``low_poly_urdf`` (same physics, ~30x fewer triangles to render)."""

        def _load_robot(self, file_name: str, base_position: np.ndarray) -> None:
            super()._load_robot(low_poly_urdf(pybullet_data.getDataPath()), base_position)

    return pybullet, PyBullet, LowPolyPanda


class PandaReacher(gymnasium.Env):
    """Panda Reacher as a ``gymnasium.Env`` implementing the MetaEnv protocol (see the module docstring).

    One Gymnasium episode is one sub-episode: ``truncated=True`` after ``sub_episode_length`` steps; every
    ``reset()`` puts the arm in panda-gym's neutral pose. If no task was set, the first ``reset`` samples one from
    ``self.np_random``; ``reset(options={'task': goal})`` also sets it. ``info["is_success"]``: reward is 1.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}  # 0.04 s per step

    def __init__(
        self,
        sub_episode_length: int = SUB_EPISODE_LENGTH,
        num_sub_episodes: int = NUM_SUB_EPISODES,
        goal_radius: float = GOAL_RADIUS,
        observation_type: str = "image",
        image_size: int = IMAGE_SIZE,
        render_size: int = 128,
        render_mode: str | None = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        check_episode_lengths(sub_episode_length, num_sub_episodes)
        if min(image_size, render_size) < STATUS_BAR_FRACTION:
            raise ValueError(f"image_size and render_size must be >= {STATUS_BAR_FRACTION}")
        self.observation_space = panda_observation_space(observation_type, image_size)
        self.action_space = panda_action_space()
        self._pybullet, PyBullet, LowPolyPanda = _load_simulator()
        self.sub_episode_length = int(sub_episode_length)
        self.num_sub_episodes = int(num_sub_episodes)
        self.goal_radius = float(goal_radius)
        self.observation_type = observation_type
        self.image_size = int(image_size)
        self.render_size = int(render_size)
        self.render_mode = render_mode
        self.description = DESCRIPTION

        self._build_scene(PyBullet, LowPolyPanda)
        self._goal: np.ndarray | None = None
        self._goal_tuple = (0.0, 0.0, 0.0)
        self._last_reward = 0.0
        self._steps = 0
        self._started = False

    def _build_scene(self, PyBullet, LowPolyPanda) -> None:  # noqa: N803 (the simulator's classes)
        """panda-gym's PandaReach scene (without the target sphere), the arm coloured, and the camera."""
        with _process_stdout_silenced():
            self.sim = PyBullet(render_mode="rgb_array", renderer="Tiny")  # DIRECT: one private client per env
        # disconnect at garbage collection or interpreter exit at the latest (pybullet_utils' own __del__
        # fails noisily once the interpreter is shutting down)
        self._disconnect = weakref.finalize(self, self.sim.close)
        self.robot = LowPolyPanda(
            self.sim, block_gripper=True, base_position=np.array(ROBOT_BASE_POSITION), control_type="ee"
        )
        self.sim.create_plane(z_offset=-0.4)
        self.sim.create_table(length=1.1, width=0.7, height=0.4, x_offset=-0.3)
        self._client = self.sim.physics_client
        self._robot_body = self.sim._bodies_idx[self.robot.body_name]
        self._colour_robot()
        self._view_matrix = self._client.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=CAMERA_TARGET, distance=CAMERA_DISTANCE, yaw=CAMERA_YAW, pitch=CAMERA_PITCH,
            roll=0.0, upAxisIndex=2,
        )
        self._projections = {  # image width -> projection matrix of its scene rows
            size: self._client.computeProjectionMatrixFOV(
                fov=CAMERA_FOV, aspect=size / (size - size // STATUS_BAR_FRACTION), nearVal=0.1, farVal=10.0
            )
            for size in (self.image_size, self.render_size)
        }

    def _colour_robot(self) -> None:
        for link in range(-1, self._client.getNumJoints(self._robot_body)):
            colour = HAND_COLOUR if link in _HAND_LINKS else ARM_COLOUR
            self._client.changeVisualShape(self._robot_body, link, rgbaColor=colour)

    # -- MetaEnv protocol ---------------------------------------------------------------------

    def sample_task(self, rng: np.random.Generator) -> np.ndarray:
        return sample_goal(rng)

    def set_task(self, task: Any) -> None:
        goal = np.asarray(task, dtype=np.float32)
        if goal.shape != (3,) or not np.isfinite(goal).all():
            raise ValueError(f"a PandaReacher task is the goal position f32[3], got {task!r}")
        self._goal = goal
        self._goal_tuple = tuple(float(v) for v in goal)

    @property
    def task(self) -> np.ndarray | None:
        return None if self._goal is None else self._goal.copy()

    # -- Gymnasium interface ------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        set_task_on_reset(self, options, has_task=self._goal is not None)
        self.robot.reset()  # panda-gym's neutral joint angles, at rest
        self._last_reward = 0.0
        self._steps = 0
        self._started = True
        return self._observation(), {"is_success": False}

    def step(self, action):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        if action.shape != (3,):
            raise ValueError(f"expected an action of shape (3,), got {np.shape(action)}")
        if np.isnan(action).any():
            raise ValueError(f"action contains NaN: {action}; check the policy output")
        self.robot.set_action(action)  # clip, x0.05 displacement, inverse kinematics, position control
        self.sim.step()
        reward = 1.0 if self._distance_to_goal() <= self.goal_radius else 0.0
        self._last_reward = reward
        self._steps += 1
        truncated = self._steps >= self.sub_episode_length
        return self._observation(), reward, False, truncated, {"is_success": reward == 1.0}

    def end_effector_position(self) -> np.ndarray:
        """f64[3]: the end-effector position now (privileged state, for scripted policies and tests)."""
        return np.asarray(self._client.getLinkState(self._robot_body, self.robot.ee_link)[0], dtype=np.float64)

    def _distance_to_goal(self) -> float:
        x, y, z = self._client.getLinkState(self._robot_body, self.robot.ee_link)[0]
        goal_x, goal_y, goal_z = self._goal_tuple
        return math.sqrt((x - goal_x) ** 2 + (y - goal_y) ** 2 + (z - goal_z) ** 2)

    def place_end_effector(self, position, iterations: int = 20) -> np.ndarray:
        """Put the arm at rest with its end-effector at ``position`` (inverse kinematics, joint states set
        directly, refined ``iterations`` times); returns the end-effector position reached (f64[3])."""
        target = np.asarray(position, dtype=np.float64)
        for _ in range(iterations):
            angles = self.robot.inverse_kinematics(self.robot.ee_link, target, np.array([1.0, 0.0, 0.0, 0.0]))
            self.robot.set_joint_angles(np.concatenate([angles[:7], [0.0, 0.0]]))
        return self.end_effector_position()

    def _observation(self) -> np.ndarray:
        if self.observation_type == "state":
            return self.robot.get_obs().astype(np.float32)
        return self._image(self.image_size)

    def _image(self, size: int) -> np.ndarray:
        """uint8[size, size, 3]: the camera's scene (top rows) above the success status bar (bottom size // 16)."""
        scene_rows = size - size // STATUS_BAR_FRACTION
        projection = self._projections[size]
        _, _, rgba, _, _ = self._client.getCameraImage(
            size,
            scene_rows,
            viewMatrix=self._view_matrix,
            projectionMatrix=projection,
            shadow=0,
            renderer=self._pybullet.ER_TINY_RENDERER,
            flags=self._pybullet.ER_NO_SEGMENTATION_MASK,
        )
        image = np.empty((size, size, 3), dtype=np.uint8)
        image[:scene_rows] = np.asarray(rgba, dtype=np.uint8).reshape(scene_rows, size, 4)[:, :, :3]
        image[scene_rows:] = SUCCESS_COLOUR if self._last_reward == 1.0 else NO_SUCCESS_COLOUR
        return image

    def render(self) -> np.ndarray:
        """uint8[render_size, render_size, 3]: the observation's picture, larger (the goal is not drawn)."""
        if not self._started:
            raise RuntimeError("call reset() before render()")
        return self._image(self.render_size)

    def close(self) -> None:
        if getattr(self, "_disconnect", None) is not None:
            self._disconnect()  # runs once
