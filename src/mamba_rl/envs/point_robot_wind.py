"""PRN-Wind: Point Robot Navigation with a random wind blowing on every step.

Identical to PRN (``point_robot.py``: goal on the upper half circle, reward 1 - distance within 0.2, start at
the origin, unbounded plane, T=100, K=3) except that each step draws a wind vector w ~ N(0, wind_std^2 I_2)
from the step key and adds it to the action BEFORE the clip to [-1, 1]^2 and the x0.1 scale:

    position' = position + 0.1 * clip(action + w, -1, 1)

so one step still moves at most 0.1 per axis, however strong the wind. ``wind_std=0`` gives PRN exactly.

Also here: ``prn_wind_reference_policy``, the PRN scripted policy made robust to the wind (it re-aims every
step and accepts a looser "reached the sweep point" test, since the wind jitters the robot by ~0.03 a step).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mamba_rl.envs.point_robot import (
    STEP_SCALE,
    PointRobotNavigation,
    PointRobotState,
    PointRobotTask,
    PRNPolicyState,
    prn_reference_policy,
    prn_reference_policy_init,
)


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


# ----------------------------------------------------------------------------------------------
# Scripted reference policy
# ----------------------------------------------------------------------------------------------

prn_wind_reference_policy_init = prn_reference_policy_init

_REACH_TOLERANCE = 0.06  # the wind moves the robot by ~0.03 per step: PRN's 0.02 would stall the sweep
_SWEEP_RADIUS = 0.95  # sweep slightly inside the arc: the goal disk (0.2) still covers it, fewer misses


def prn_wind_reference_policy(
    policy_state: PRNPolicyState,
    obs: jax.Array,
    key: jax.Array | None = None,
    *,
    sub_episode_length: int = 100,
) -> tuple[jax.Array, PRNPolicyState]:
    """One step of the scripted PRN-Wind policy: ``prn_reference_policy`` with a wind-tolerant sweep (the
    sweep point advances once the robot is within ``_REACH_TOLERANCE`` of it or already past it in angle, on
    an arc of radius ``_SWEEP_RADIUS``). The reward still pins the goal exactly: it is computed at the
    observed position. ``obs`` = [x, y, last_reward, ...]. Pure; ``key`` is unused."""
    return prn_reference_policy(policy_state, obs, key, sub_episode_length=sub_episode_length,
                                reach_tolerance=_REACH_TOLERANCE, sweep_radius=_SWEEP_RADIUS, advance_when_past=True)
