"""Humanoid-Dir: Gymnasium's MuJoCo humanoid must walk in a hidden direction (Rakelly et al. 2019, PEARL).

Physics: the humanoid of Gymnasium's ``Humanoid-v5`` (``gymnasium/envs/mujoco/assets/humanoid.xml``: RK4, PGS
with 50 iterations, timestep 0.003 s), 5 physics steps (``FRAME_SKIP``) per env step, 0.015 s. The env holds
a ``gymnasium.envs.mujoco.humanoid_v5.HumanoidEnv`` for its model, data, initial pose, camera and offscreen
renderer, but never calls its ``step``: that computes another reward (forward x velocity over
``frame_skip * timestep``, no alive bonus on the step that falls) and builds an info dict of array copies each
step. Ours writes the controls, calls ``mj_step`` (``nstep=5``) and ``mj_rnePostConstraint`` (which fills
``cfrc_ext``) on the raw handles and assembles the observation into one f32 vector. It composes rather than
subclasses because defining a ``MujocoEnv`` subclass would import MuJoCo when this module is imported.

Observation (f32[348]): Gymnasium v5's default humanoid state, in its order: ``qpos[2:]`` (22: torso height,
torso quaternion, 17 joint angles; the x, y position is left out), ``qvel`` (23), ``cinert[1:]`` (130),
``cvel[1:]`` (78), ``qfrc_actuator[6:]`` (17) and ``cfrc_ext[1:]`` (78). The direction is not in it. The
position-dependent parts (``cinert``, ``cvel``, the centre of mass) are those MuJoCo computed at the start of
the last physics step, as in Gymnasium (``mj_step`` integrates after computing them).

Action (f32[17] in [-1, 1], clipped): scaled linearly to the actuators' ctrlrange ([-0.4, 0.4] for every
motor of humanoid.xml), i.e. ``ctrl = 0.4 * action``.

Task (f32[], a 0-d array): the direction angle theta ~ U(0, 2 pi) in the floor plane, unit vector
(cos theta, sin theta).

Reward per step, as in the PEARL / MAMBA code:
``0.25 * (com_after - com_before) . (cos theta, sin theta) / model.opt.timestep - 0.1 * |ctrl|^2
- min(0.5e-6 * |cfrc_ext|^2, 10) + 5``. The centre of mass (COM) is the mass-weighted mean of the bodies' COMs
(``xipos``), in the floor plane. The velocity term divides by the PHYSICS timestep (0.003 s), not by the env
step (``FRAME_SKIP * timestep`` = 0.015 s): 0.25 / 0.003 = 1.25 / 0.015, so it equals Gymnasium's
``forward_reward_weight = 1.25`` times the true COM velocity along the direction. ``ctrl`` is the control
as applied to MuJoCo (after the scaling), and ``cfrc_ext`` is every body's 6-D external (contact) force. The
alive bonus 5 is paid on every step, including the one on which the humanoid falls (PEARL's rule;
Gymnasium's v5 pays nothing on that step).

Sub-episodes: one ends early (``terminated=True``) when the torso height ``qpos[2]`` leaves [1, 2] after a
step; 1 and 2 themselves are inside (PEARL's ``z < 1 or z > 2``). Otherwise ``truncated=True`` after T = 200
steps; K = 2. Every ``reset()`` puts the humanoid at the model's initial pose (torso at 1.4 m, the feet about
0.1 m above the floor) plus uniform noise in [-0.01, 0.01] on every ``qpos`` and ``qvel`` entry, drawn from
the env's own ``np_random`` in the same order as Gymnasium's ``Humanoid-v5`` (so the same seed gives the same
start). The direction stays until ``set_task``. ``render()`` gives uint8[64, 64, 3] from a camera that
follows the torso.

Needs the ``mujoco`` extra (``pip install "mamba-rl[mujoco]"``); importing this module does not import MuJoCo.
"""

from __future__ import annotations

import importlib.util
import math
import os
from typing import Any

import gymnasium
import numpy as np

from mamba_rl.envs.core import check_episode_lengths, set_task_on_reset
from mamba_rl.envs.families.reacher.env import INSTALL_HINT

OBS_DIM = 348
ACTION_DIM = 17
SUB_EPISODE_LENGTH = 200
NUM_SUB_EPISODES = 2
FRAME_SKIP = 5
VELOCITY_WEIGHT = 0.25
CONTROL_COST_WEIGHT = 0.1
CONTACT_COST_WEIGHT = 0.5e-6
CONTACT_COST_CAP = 10.0
ALIVE_BONUS = 5.0
TORSO_HEIGHT_RANGE = (1.0, 2.0)
RESET_NOISE_SCALE = 1e-2
RENDER_SIZE = 64
DESCRIPTION = "humanoid walks in a hidden direction (Gymnasium's MuJoCo humanoid)"
# a free camera following the torso from the side, a little from above (Gymnasium's sits farther away, at 4 m)
RENDER_CAMERA = {"trackbodyid": 1, "distance": 3.0, "lookat": np.array((0.0, 0.0, 1.0)), "elevation": -15.0}


def humanoid_observation_space() -> gymnasium.spaces.Box:
    """Box(-inf, inf, (348,), f32): the humanoid state (needs no MuJoCo)."""
    return gymnasium.spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float32)


def humanoid_action_space() -> gymnasium.spaces.Box:
    return gymnasium.spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)


def humanoid_model_path() -> str:
    """The path of Gymnasium's humanoid.xml (found without importing MuJoCo)."""
    return os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets", "humanoid.xml")


def mujoco_available() -> bool:
    """Whether MuJoCo is installed (found without importing it)."""
    return importlib.util.find_spec("mujoco") is not None


def is_upright(torso_height: float) -> bool:
    """Whether the torso height lies in [1, 2] (the sub-episode goes on)."""
    low, high = TORSO_HEIGHT_RANGE
    return low <= torso_height <= high


def sample_direction(rng: np.random.Generator) -> np.ndarray:
    """f32[]: a direction angle ~ U(0, 2 pi)."""
    return np.asarray(rng.uniform(0.0, 2.0 * np.pi), dtype=np.float32)


def _load_gymnasium_humanoid(render_size: int):
    """(Gymnasium's HumanoidEnv, the mujoco module); a clear ImportError without the extra."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must be set before mujoco loads
    try:
        import mujoco  # the [mujoco] extra
        from gymnasium.envs.mujoco.humanoid_v5 import HumanoidEnv  # the [mujoco] extra
    except (ImportError, gymnasium.error.DependencyNotInstalled) as error:
        raise ImportError(f"HumanoidDir needs MuJoCo: {INSTALL_HINT}") from error
    humanoid = HumanoidEnv(
        xml_file=humanoid_model_path(),
        frame_skip=FRAME_SKIP,
        reset_noise_scale=RESET_NOISE_SCALE,
        render_mode="rgb_array",
        width=render_size,
        height=render_size,
        default_camera_config=RENDER_CAMERA,
    )
    return humanoid, mujoco


class HumanoidDir(gymnasium.Env):
    """Humanoid-Dir as a ``gymnasium.Env`` implementing the MetaEnv protocol (see the module docstring).

    One Gymnasium episode is one sub-episode. If no task was set, the first ``reset`` samples one from
    ``self.np_random``; ``reset(options={'task': angle})`` also sets it. ``info`` of a step has the three
    reward terms other than the alive bonus (``reward_velocity``, ``reward_ctrl``, ``reward_contact``, the
    costs negative) and ``com_xy`` (f64[2], the centre of mass after the step).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 67}  # 1 / 0.015 s

    def __init__(
        self,
        sub_episode_length: int = SUB_EPISODE_LENGTH,
        num_sub_episodes: int = NUM_SUB_EPISODES,
        render_mode: str | None = None,
        render_size: int = RENDER_SIZE,
    ):
        check_episode_lengths(sub_episode_length, num_sub_episodes)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.humanoid, self._mujoco = _load_gymnasium_humanoid(render_size)
        self.model = self.humanoid.model
        self.data = self.humanoid.data
        if self.model.nu != ACTION_DIM:
            raise ValueError(f"expected Gymnasium's humanoid with {ACTION_DIM} motors, got {self.model.nu}")
        self.sub_episode_length = int(sub_episode_length)
        self.num_sub_episodes = int(num_sub_episodes)
        self.render_mode = render_mode
        self.observation_space = humanoid_observation_space()
        self.action_space = humanoid_action_space()
        self.description = DESCRIPTION
        self.frame_skip = FRAME_SKIP
        low, high = self.model.actuator_ctrlrange.T.astype(np.float64)
        self._ctrl_centre = (high + low) / 2  # f64[17]
        self._ctrl_half_range = (high - low) / 2  # f64[17]
        self._mass_fractions = self.model.body_mass / self.model.body_mass.sum()  # f64[nbody]
        self._init_qpos = self.humanoid.init_qpos.copy()  # f64[24]
        self._init_qvel = self.humanoid.init_qvel.copy()  # f64[23]
        self._velocity_scale = VELOCITY_WEIGHT / self.model.opt.timestep  # per metre of COM displacement
        data = self.data  # views of the arrays the observation is made of, looked up once
        self._observation_parts = (
            data.qpos[2:], data.qvel, data.cinert[1:], data.cvel[1:], data.qfrc_actuator[6:], data.cfrc_ext[1:]
        )
        self._direction: tuple[float, float] | None = None
        self._angle: np.ndarray | None = None
        self._steps = 0

    # -- MetaEnv protocol ---------------------------------------------------------------------

    def sample_task(self, rng: np.random.Generator) -> np.ndarray:
        return sample_direction(rng)

    def set_task(self, task: Any) -> None:
        angle = np.asarray(task, dtype=np.float32)
        if angle.size != 1:
            raise ValueError(f"a Humanoid-Dir task is one direction angle (f32[]), got shape {angle.shape}")
        self._angle = angle.reshape(())
        self._direction = (math.cos(float(self._angle)), math.sin(float(self._angle)))

    @property
    def task(self) -> np.ndarray | None:
        return None if self._angle is None else self._angle.copy()

    @property
    def direction(self) -> np.ndarray | None:
        """f64[2]: the unit direction of the task (None before a task is set)."""
        return None if self._direction is None else np.array(self._direction)

    # -- Gymnasium interface ------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        set_task_on_reset(self, options, has_task=self._direction is not None)
        noise = RESET_NOISE_SCALE
        self._mujoco.mj_resetData(self.model, self.data)
        # drawn in Gymnasium's order (qpos, then qvel), so a seed gives Humanoid-v5's start
        qpos = self._init_qpos + self.np_random.uniform(-noise, noise, size=self.model.nq)
        qvel = self._init_qvel + self.np_random.uniform(-noise, noise, size=self.model.nv)
        self.set_state(qpos, qvel)
        self._steps = 0
        return self._observation(), {"com_xy": self.center_of_mass()}

    def set_state(self, qpos, qvel) -> None:
        """Place the humanoid (f64[24] positions, f64[23] velocities) and bring derived quantities up to date."""
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        self._mujoco.mj_forward(self.model, self.data)

    def center_of_mass(self) -> np.ndarray:
        """f64[2]: the humanoid's centre of mass in the floor plane (from the bodies' ``xipos``)."""
        return self._mass_fractions @ self.data.xipos[:, :2]

    def _observation(self) -> np.ndarray:
        return np.concatenate([part.reshape(-1) for part in self._observation_parts], dtype=np.float32)

    def step(self, action):
        if self._direction is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"expected an action of shape ({ACTION_DIM},), got shape {action.shape}")
        if np.isnan(action).any():
            raise ValueError(f"action contains NaN: {action}; check the policy output")
        ctrl = self._ctrl_centre + self._ctrl_half_range * np.clip(action, -1.0, 1.0)  # f64[17]
        data = self.data
        com_before = self.center_of_mass()
        data.ctrl[:] = ctrl
        self._mujoco.mj_step(self.model, data, nstep=self.frame_skip)
        self._mujoco.mj_rnePostConstraint(self.model, data)  # fills cfrc_ext
        com_after = self.center_of_mass()
        dx, dy = (com_after - com_before).tolist()
        velocity_reward = self._velocity_scale * (dx * self._direction[0] + dy * self._direction[1])
        ctrl_cost = CONTROL_COST_WEIGHT * float(ctrl @ ctrl)
        forces = data.cfrc_ext.reshape(-1)
        contact_cost = min(CONTACT_COST_WEIGHT * float(forces @ forces), CONTACT_COST_CAP)
        reward = velocity_reward - ctrl_cost - contact_cost + ALIVE_BONUS
        terminated = not is_upright(float(data.qpos[2]))
        self._steps += 1
        truncated = self._steps >= self.sub_episode_length
        info = {
            "reward_velocity": velocity_reward,
            "reward_ctrl": -ctrl_cost,
            "reward_contact": -contact_cost,
            "com_xy": com_after,
        }
        return self._observation(), reward, terminated, truncated, info

    def render(self) -> np.ndarray:
        """uint8[64, 64, 3] (``render_size`` square): the humanoid from a camera that follows the torso."""
        try:
            return self.humanoid.render()
        except Exception as error:  # no OpenGL backend: MuJoCo raises several kinds of errors
            raise RuntimeError(
                f"HumanoidDir.render needs headless OpenGL (MUJOCO_GL={os.environ.get('MUJOCO_GL')}); "
                "install EGL or OSMesa drivers, or set MUJOCO_GL to a working backend before importing mamba_rl"
            ) from error

    def close(self) -> None:
        self.humanoid.close()
