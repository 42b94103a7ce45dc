"""Reacher-N: dm_control's two-link planar reacher must find N hidden goals, in order, and stay on the last.

Physics: the ``reacher`` domain of the DeepMind Control Suite (``dm_control.suite.reacher``), stepped directly
(one physics step of 0.02 s per env step, as in the suite). The suite's target sphere is hidden: it is made
fully transparent, loses its material and is moved below the floor, so neither the state nor a render shows it.

Observation (f32[4]): the fingertip position (x, y) and the two joint velocities (shoulder, wrist).
Action (f32[2] in [-1, 1], clipped): the two motor commands (dm_control's gear turns them into torques).

Task (f32[N, 2]): N goals drawn i.i.d. with angle ~ U(0, 2 pi) and radius 0.195 * sqrt(U), i.e. uniform on
the disc of radius 0.195 around the shoulder (the arm reaches 0.24).

Reward, after each step, with d the distance from the fingertip to the current goal:
max(0, 1 - d / 0.05). Goals 1..N-1 pay on the first step the fingertip is within 0.05 of them and the next
goal becomes current (the payment cannot be collected again in this sub-episode); goal N pays on every
step. Minus 0.01 * |u|^2 for the clipped action u, minus 0.5e-3 * sum(clip(cfrc_ext, -1, 1)^2), the contact
cost (docs/environments.md). The suite's reacher model disables contacts (``<flag contact="disable"/>``), so with the
stock model that cost is exactly 0 and is not computed; it is computed (from ``physics.data.cfrc_ext``, after
``mj_rnePostConstraint``) only when contacts are enabled in the model.

Rendering (``render()``, and the visual Reacher's observation, ``families/visual_reacher/env.py``): uint8[64, 64, 3] from
the model's fixed top camera, through one ``mujoco.Renderer`` (one EGL context) per env, created on the first
call. ``FAST_RENDER`` turns down what costs time in software OpenGL but does not change what the camera shows:
a 64 x 64 offscreen buffer instead of 640 x 480, no multisampling, a 256 x 256 shadow map instead of 2048 x 2048
(the light and the camera both look straight down, so the arm's shadow lies under the arm; the shadow pass
itself is kept because it is also the pass that adds the spot light's brightness to the floor), no floor
reflections and no skybox (out of view). ``benchmarks/render_throughput.py`` measures each step and compares
the images with the stock settings (``STOCK_RENDER``); ``docs/environments.md`` has the numbers. ``MUJOCO_GL``
defaults to ``egl`` (headless), set when this module is imported: mujoco picks its backend on its first import.

Sub-episodes: every ``reset()`` puts the arm at rest at a fixed pose, shoulder 0 and wrist pi/2 (fingertip
at (0.12, 0.12), inside the goal disc), and makes goal 1 current again; the task stays until ``set_task``.
A fixed start keeps the sub-episodes of one task comparable and lets a scripted policy know the joint
angles by integrating the observed velocities. T = 300 (400 for N >= 3) and K = 3, as in the paper.

Needs the ``mujoco`` extra (``pip install "mamba-rl[mujoco]"``); importing this module does not.
"""

from __future__ import annotations

import importlib.util
import math
import os
from typing import Any, NamedTuple

import gymnasium
import numpy as np

from mamba_rl.envs.core import set_task_on_reset

GOAL_DISC_RADIUS = 0.195
GOAL_RADIUS = 0.05
CONTROL_COST_WEIGHT = 0.01
CONTACT_COST_WEIGHT = 0.5e-3
START_JOINT_ANGLES = (0.0, math.pi / 2)  # shoulder, wrist (radians)
UPPER_ARM_LENGTH = 0.12  # shoulder to wrist, from reacher.xml
FOREARM_LENGTH = 0.12  # wrist to fingertip, from reacher.xml
NUM_SUB_EPISODES = 3
INSTALL_HINT = 'pip install "mamba-rl[mujoco]"'

IMAGE_SIZE = 64  # pixels: render() and the visual Reacher's observation are uint8[64, 64, 3]

# mujoco picks its OpenGL backend when first imported: set the headless default already here (no simulator is
# imported), so that it holds even if mujoco is imported after mamba_rl but before the first env is made
os.environ.setdefault("MUJOCO_GL", "egl")

_HIDDEN_DEPTH = -1.0  # metres: the hidden target sits this far below the floor


def default_sub_episode_length(num_goals: int) -> int:
    """T of Reacher-N: 300 steps, 400 for N >= 3 (the paper's Appendix C)."""
    return 400 if num_goals >= 3 else 300


def reacher_observation_space() -> gymnasium.spaces.Box:
    """Fingertip (x, y) within the arm's reach, then two unbounded joint velocities (needs no dm_control)."""
    reach = UPPER_ARM_LENGTH + FOREARM_LENGTH
    low = np.array([-reach, -reach, -np.inf, -np.inf], np.float32)
    return gymnasium.spaces.Box(low, -low, dtype=np.float32)


def reacher_action_space() -> gymnasium.spaces.Box:
    return gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


def dm_control_available() -> bool:
    """Whether dm_control and mujoco are installed (found without importing them: that takes a while)."""
    return all(importlib.util.find_spec(name) is not None for name in ("dm_control", "mujoco"))


def _load_reacher_physics():
    """(dm_control reacher Physics, the mujoco module); a clear ImportError without the extra."""
    try:
        import mujoco  # the [mujoco] extra
        from dm_control.suite import reacher  # the [mujoco] extra
    except ImportError as error:
        raise ImportError(f"ReacherN needs dm_control and mujoco: {INSTALL_HINT}") from error
    return reacher.Physics.from_xml_string(*reacher.get_model_and_assets()), mujoco


def sample_goals(rng: np.random.Generator, num_goals: int) -> np.ndarray:
    """f32[num_goals, 2]: goals uniform on the disc of radius 0.195 (angle U(0, 2 pi), radius 0.195 sqrt(U))."""
    angle = rng.uniform(0.0, 2.0 * np.pi, size=num_goals)
    radius = GOAL_DISC_RADIUS * np.sqrt(rng.uniform(0.0, 1.0, size=num_goals))
    return np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1).astype(np.float32)


class RenderSettings(NamedTuple):
    """Rendering options of ``TopCamera``: None / True keep the model's own (reacher.xml's) setting."""

    offscreen_size: int | None  # width and height of the offscreen buffer (model.vis.global_.offwidth/offheight)
    multisamples: int | None  # multisample antialiasing samples (model.vis.quality.offsamples)
    shadow_map_size: int | None  # side of the shadow map in texels (model.vis.quality.shadowsize)
    reflections: bool  # mirror the scene in the reflective floor (scene flag mjRND_REFLECTION)
    skybox: bool  # draw the skybox (scene flag mjRND_SKYBOX)


STOCK_RENDER = RenderSettings(None, None, None, True, True)  # reacher.xml as dm_control ships it: 640 x 480, 4, 2048
FAST_RENDER = RenderSettings(IMAGE_SIZE, 0, 256, False, False)  # the same view, ~10x faster (module docstring)


class TopCamera:
    """uint8[size, size, 3] images of the arena from the model's ``fixed`` camera (straight down from 0.75 m).

    One ``mujoco.Renderer`` (one OpenGL context), created on the first ``render()``. ``settings`` are applied
    to the model's visual options when it is created; they change nothing in the physics. Image row 0 is the
    arena's +y side and column 0 its -x side, i.e. the image is the arena seen from above.
    """

    def __init__(self, physics, size: int = IMAGE_SIZE, settings: RenderSettings = FAST_RENDER):
        self.physics = physics
        self.size = int(size)
        self.settings = settings
        self._renderer = None
        self._camera_id = physics.model.name2id("fixed", "camera")

    def _open(self):
        import mujoco  # the [mujoco] extra

        model = self.physics.model.ptr  # the raw mujoco.MjModel under dm_control's wrapper
        settings = self.settings
        if settings.offscreen_size is not None:
            model.vis.global_.offwidth = max(self.size, settings.offscreen_size)
            model.vis.global_.offheight = max(self.size, settings.offscreen_size)
        if settings.multisamples is not None:
            model.vis.quality.offsamples = settings.multisamples
        if settings.shadow_map_size is not None:
            model.vis.quality.shadowsize = settings.shadow_map_size
        renderer = mujoco.Renderer(model, self.size, self.size)
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = settings.reflections
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = settings.skybox
        return renderer

    def render(self) -> np.ndarray:
        """uint8[size, size, 3]: the arena now (a new array)."""
        if self._renderer is None:
            try:
                self._renderer = self._open()
            except Exception as error:  # no OpenGL backend: mujoco raises several kinds of errors
                raise RuntimeError(
                    f"rendering the reacher needs headless OpenGL (MUJOCO_GL={os.environ.get('MUJOCO_GL')}); "
                    "install EGL or OSMesa drivers, or set MUJOCO_GL to a working backend before mujoco is "
                    "first imported (importing mamba_rl.envs sets it to egl unless it is set already)"
                ) from error
        self._renderer.update_scene(self.physics.data.ptr, camera=self._camera_id)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class ReacherN(gymnasium.Env):
    """Reacher-N as a ``gymnasium.Env`` implementing the MetaEnv protocol (see the module docstring).

    One Gymnasium episode is one sub-episode: ``truncated=True`` after ``sub_episode_length`` steps. If no
    task was set, the first ``reset`` samples one from ``self.np_random``; ``reset(options={'task': goals})``
    also sets it. ``info`` has ``goals_reached`` (goals paid in this sub-episode, the last counted once).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        num_goals: int = 1,
        sub_episode_length: int | None = None,
        num_sub_episodes: int = NUM_SUB_EPISODES,
        goal_radius: float = GOAL_RADIUS,
        control_cost_weight: float = CONTROL_COST_WEIGHT,
        contact_cost_weight: float = CONTACT_COST_WEIGHT,
        render_mode: str | None = None,
    ):
        if num_goals < 1:
            raise ValueError(f"num_goals must be >= 1, got {num_goals}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.physics, self._mujoco = _load_reacher_physics()
        self.num_goals = int(num_goals)
        self.sub_episode_length = int(sub_episode_length or default_sub_episode_length(self.num_goals))
        self.num_sub_episodes = int(num_sub_episodes)
        self.goal_radius = float(goal_radius)
        self.control_cost_weight = float(control_cost_weight)
        self.contact_cost_weight = float(contact_cost_weight)
        self.render_mode = render_mode
        self.observation_space = reacher_observation_space()
        self.action_space = reacher_action_space()
        self.description = f"two-link arm finds {self.num_goals} hidden goal(s) in order (dm_control reacher)"
        if self.physics.model.opt.integrator != self._mujoco.mjtIntegrator.mjINT_EULER:
            raise ValueError("ReacherN.step reproduces Physics.step for the Euler integrator (reacher.xml's) only")
        self._hide_target()
        # raw MuJoCo handles, looked up once: dm_control's Physics.step wraps the same two C calls in a
        # Python context manager that costs three times the physics itself (see docs/environments.md)
        self._model_ptr = self.physics.model.ptr
        self._data_ptr = self.physics.data.ptr
        self._finger_xpos = self._data_ptr.geom_xpos[self.physics.model.name2id("finger", "geom")]
        self._ctrl = self._data_ptr.ctrl
        self._qvel = self._data_ptr.qvel
        disabled = self.physics.model.opt.disableflags & self._mujoco.mjtDisableBit.mjDSBL_CONTACT
        self._contact_cost_active = self.contact_cost_weight > 0.0 and not disabled  # False for the stock model
        self._goals: np.ndarray | None = None
        self._goal_list: list[tuple[float, float]] = []
        self._current_goal = 0
        self._goals_reached = 0
        self._steps = 0
        self._top_camera: TopCamera | None = None

    def _hide_target(self) -> None:
        model = self.physics.named.model
        model.geom_rgba["target"] = (0.0, 0.0, 0.0, 0.0)
        model.geom_matid["target"] = -1  # a material colour would override the transparent rgba
        model.geom_pos["target"] = (0.0, 0.0, _HIDDEN_DEPTH)

    # -- MetaEnv protocol ---------------------------------------------------------------------

    def sample_task(self, rng: np.random.Generator) -> np.ndarray:
        return sample_goals(rng, self.num_goals)

    def set_task(self, task: Any) -> None:
        goals = np.asarray(task, dtype=np.float32)
        if goals.shape != (self.num_goals, 2):
            raise ValueError(f"a Reacher-{self.num_goals} task is f32[{self.num_goals}, 2] goals, got {goals.shape}")
        self._goals = goals
        self._goal_list = [(float(x), float(y)) for x, y in goals]

    @property
    def task(self) -> np.ndarray | None:
        return None if self._goals is None else self._goals.copy()

    # -- Gymnasium interface ------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        set_task_on_reset(self, options, has_task=self._goals is not None)
        self.set_joint_state(START_JOINT_ANGLES)
        self._current_goal = 0
        self._goals_reached = 0
        self._steps = 0
        return self._observation(), {"goals_reached": 0}

    def set_joint_state(self, joint_angles, joint_velocities=(0.0, 0.0)) -> None:
        """Place the arm (radians, rad/s) and bring the derived quantities up to date; controls zeroed."""
        with self.physics.reset_context():
            self._data_ptr.qpos[:] = joint_angles
            self._data_ptr.qvel[:] = joint_velocities
            self._data_ptr.ctrl[:] = 0.0

    def fingertip(self) -> np.ndarray:
        """f64[2]: the fingertip position now."""
        return self._finger_xpos[:2].copy()

    def _observation(self) -> np.ndarray:
        x, y, _ = self._finger_xpos.tolist()
        shoulder_velocity, wrist_velocity = self._qvel.tolist()
        return np.array((x, y, shoulder_velocity, wrist_velocity), dtype=np.float32)

    def step(self, action):
        if self._goals is None:
            raise RuntimeError("call reset() before step()")
        try:
            u0, u1 = action.tolist()
        except (AttributeError, TypeError, ValueError):  # not a flat numpy array of two
            u0, u1 = np.asarray(action, dtype=np.float64).reshape(2).tolist()
        if u0 != u0 or u1 != u1:
            raise ValueError(f"action contains NaN: {action}; check the policy output")
        u0 = min(1.0, max(-1.0, u0))
        u1 = min(1.0, max(-1.0, u1))
        self._ctrl[0] = u0
        self._ctrl[1] = u1
        # = dm_control's Physics.step for the Euler integrator: finish this step, then bring positions,
        # velocities and everything derived from them (the fingertip) up to date
        self._mujoco.mj_step2(self._model_ptr, self._data_ptr)
        self._mujoco.mj_step1(self._model_ptr, self._data_ptr)
        observation = self._observation()
        if not math.isfinite(observation[2] + observation[3]):
            raise RuntimeError("the reacher physics diverged (non-finite joint velocity)")
        reward = self._goal_reward() - self.control_cost_weight * (u0 * u0 + u1 * u1)
        if self._contact_cost_active:
            reward -= self._contact_cost()
        self._steps += 1
        truncated = self._steps >= self.sub_episode_length
        return observation, reward, False, truncated, {"goals_reached": self._goals_reached}

    def _goal_reward(self) -> float:
        goal_x, goal_y = self._goal_list[self._current_goal]
        x, y, _ = self._finger_xpos.tolist()
        distance = math.hypot(x - goal_x, y - goal_y)
        if distance >= self.goal_radius:
            return 0.0
        if self._goals_reached == self._current_goal:  # first time within this goal (the last one stays)
            self._goals_reached += 1
            self._current_goal = min(self._current_goal + 1, self.num_goals - 1)
        return 1.0 - distance / self.goal_radius

    @property
    def current_goal(self) -> int:
        """Index of the goal that pays next (the last goal's index once every goal has been reached)."""
        return self._current_goal

    def _contact_cost(self) -> float:
        self._mujoco.mj_rnePostConstraint(self.physics.model.ptr, self._data_ptr)  # fills cfrc_ext
        forces = np.clip(self._data_ptr.cfrc_ext, -1.0, 1.0)
        return self.contact_cost_weight * float(np.sum(forces * forces))

    def render(self) -> np.ndarray:
        """uint8[64, 64, 3]: the arena from the fixed top camera (the goals are not drawn; ``FAST_RENDER``)."""
        return self.top_camera.render()

    @property
    def top_camera(self) -> TopCamera:
        """The env's one camera (its OpenGL context is made on the first render)."""
        if self._top_camera is None:
            self._top_camera = TopCamera(self.physics)
        return self._top_camera

    def close(self) -> None:
        if self._top_camera is not None:
            self._top_camera.close()
        super().close()
