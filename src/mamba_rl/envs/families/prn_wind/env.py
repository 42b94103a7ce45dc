"""PRN-Wind: Point Robot Navigation with a random wind blowing on every step.

Identical to PRN (``families/prn``: goal on the upper half circle, reward 1 - distance within 0.2, start at
the origin, unbounded plane, T=100, K=3) except that each step draws a wind vector w ~ N(0, wind_std^2 I_2)
from the step key and adds it to the action BEFORE the clip to [-1, 1]^2 and the x0.1 scale:

    position' = position + 0.1 * clip(action + w, -1, 1)

so one step still moves at most 0.1 per axis, however strong the wind. ``wind_std=0`` gives PRN exactly.

The scripted reference policy (PRN's, made robust to the wind) is in ``policy.py``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mamba_rl.envs.families.prn.env import STEP_SCALE, PointRobotNavigation, PointRobotState, PointRobotTask


class PointRobotWind(PointRobotNavigation):
    """PRN with Gaussian wind added to the action before the clip. Same observation, action and task."""

    description = "Point robot with Gaussian wind on the action: find a goal on the upper half circle"

    def __init__(
        self,
        wind_std: float = 0.3,
        goal_radius: float = 0.2,
        sub_episode_length: int = 100,
        num_sub_episodes: int = 3,
    ):
        super().__init__(goal_radius, sub_episode_length, num_sub_episodes)
        if wind_std < 0:
            raise ValueError(f"wind_std must be >= 0, got {wind_std}")
        self.wind_std = float(wind_std)

    def step(self, key, state: PointRobotState, action, task: PointRobotTask):
        wind = self.wind_std * jax.random.normal(key, (2,), jnp.float32)  # f32[2], in action units
        windy_action = jnp.asarray(action, jnp.float32) + wind
        displacement = STEP_SCALE * jnp.clip(windy_action, -1.0, 1.0)  # f32[2]
        position = state.position + displacement
        return PointRobotState(position), self.reward(position, task), jnp.array(False)
