"""PRN-Wind's scripted reference policy: PRN's, with a sweep that tolerates the wind (it re-aims every step and
accepts a looser "reached the sweep point" test, since the wind jitters the robot by ~0.03 a step)."""

from __future__ import annotations

import jax

from mamba_rl.envs.families.prn.policy import PRNPolicyState, prn_reference_policy, prn_reference_policy_init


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
