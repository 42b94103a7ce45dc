"""The visual Reacher: Reacher-1 seen from above, as a 64 x 64 RGB image (the paper's image-observation Reacher).

Physics, task and reward are those of ``ReacherN(num_goals=1)`` (``families/reacher/env.py``): dm_control's two-link arm,
one goal hidden in the disc of radius 0.195, reward max(0, 1 - d / 0.05) - 0.01 |u|^2 after every step, the
arm at rest at shoulder 0, wrist pi/2 at every ``reset()``. Only the observation differs: instead of the
fingertip and the joint velocities the agent gets

    uint8[64, 64, 3]: the arena from the model's fixed top camera (0.75 m above the shoulder, looking down),
    ``observation_space = Box(0, 255, (64, 64, 3), uint8)``; row 0 is the arena's +y side, column 0 its -x
    side; about 100 pixels per metre, so the arm's links are ~2 pixels wide and the fingertip moves up to
    ~24 pixels from the centre. The goal is hidden, as in Reacher-N: it is not drawn.

The image comes from ``reacher.TopCamera`` with ``FAST_RENDER``: one ``mujoco.Renderer`` (one EGL context)
per env, made on the first ``reset``. ``MetaEpisode`` adds the last reward and t / H beside the image (its
observation is then ``{"vector": [r, t/H], "image": uint8[64, 64, 3]}``).

T x K = 300 x 2 (docs/environments.md; the paper: "a single goal Reacher scenario with two sub-episodes").

The state stays available for scripted policies, tests and pictures, though the agent does not see it:
``info["state"]`` after every ``reset`` / ``step`` and ``state()`` (both f32[4]: fingertip x, y, shoulder and
wrist velocity, exactly ReacherN's observation), and ``fingertip()``.

Deviations: none in the physics or the reward. The paper does not give the image size, camera or colours;
this uses the suite's own fixed camera and materials at 64 x 64 (docs/environments.md), with the rendering speed
settings of ``reacher.FAST_RENDER`` (what they turn down does not change the picture; docs/environments.md).

Needs the ``mujoco`` extra (``pip install "mamba-rl[mujoco]"``) and headless OpenGL (EGL); importing this
module imports neither.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from mamba_rl.envs.families.reacher.env import (
    CONTACT_COST_WEIGHT,
    CONTROL_COST_WEIGHT,
    GOAL_RADIUS,
    IMAGE_SIZE,
    ReacherN,
    reacher_observation_space,
)

VISUAL_SUB_EPISODE_LENGTH = 300
VISUAL_NUM_SUB_EPISODES = 2
DESCRIPTION = "two-link arm finds 1 hidden goal from 64x64 RGB images of the arena (dm_control reacher)"


def visual_observation_space() -> gymnasium.spaces.Box:
    """Box(0, 255, (64, 64, 3), uint8) (needs no dm_control)."""
    return gymnasium.spaces.Box(0, 255, shape=(IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8)


class VisualReacher(ReacherN):
    """Reacher-1 with image observations (see the module docstring); a ``MetaEnv`` like ``ReacherN``."""

    def __init__(
        self,
        sub_episode_length: int = VISUAL_SUB_EPISODE_LENGTH,
        num_sub_episodes: int = VISUAL_NUM_SUB_EPISODES,
        goal_radius: float = GOAL_RADIUS,
        control_cost_weight: float = CONTROL_COST_WEIGHT,
        contact_cost_weight: float = CONTACT_COST_WEIGHT,
        render_mode: str | None = None,
    ):
        super().__init__(
            num_goals=1,
            sub_episode_length=sub_episode_length,
            num_sub_episodes=num_sub_episodes,
            goal_radius=goal_radius,
            control_cost_weight=control_cost_weight,
            contact_cost_weight=contact_cost_weight,
            render_mode=render_mode,
        )
        self.observation_space = visual_observation_space()
        self.state_space = reacher_observation_space()  # what info["state"] holds
        self.description = DESCRIPTION

    def state(self) -> np.ndarray:
        """f32[4]: fingertip (x, y), shoulder and wrist velocity now (ReacherN's observation)."""
        return self._observation()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        state, info = super().reset(seed=seed, options=options)
        info["state"] = state
        return self.render(), info

    def step(self, action):
        state, reward, terminated, truncated, info = super().step(action)
        info["state"] = state
        return self.render(), reward, terminated, truncated, info
