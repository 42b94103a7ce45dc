"""PRN's scripted reference policy: sweep the half circle until the reward shows the goal, then go straight to it.

Near Bayes-optimal; a sanity bar for learned agents (its held-out return is beside every learning curve).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mamba_rl.envs.families.prn.env import STEP_SCALE


class PRNPolicyState(NamedTuple):
    """Memory of the reference policy (carried across the whole meta-episode)."""

    steps: jax.Array  # int32: actions taken so far in the meta-episode
    sweep_angle: jax.Array  # f32: angle of the next point to visit on the arc while searching
    goal_known: jax.Array  # bool
    goal: jax.Array  # f32[2]: the goal, once known


def prn_reference_policy_init() -> PRNPolicyState:
    """The reference policy's memory at the start of a meta-episode (vmap or broadcast it for a batch)."""
    return PRNPolicyState(
        steps=jnp.array(0, jnp.int32),
        sweep_angle=jnp.array(0.0, jnp.float32),
        goal_known=jnp.array(False),
        goal=jnp.zeros(2, jnp.float32),
    )


def action_towards(position: jax.Array, target: jax.Array) -> jax.Array:
    """The action that gets closest to ``target`` in one step (full speed along the clipped box)."""
    wanted = (target - position) / STEP_SCALE  # f32[2], in action units
    overshoot = jnp.maximum(jnp.max(jnp.abs(wanted)), 1.0)
    return wanted / overshoot


def _goal_from_reading(position: jax.Array, distance: jax.Array) -> jax.Array:
    """The unit-circle point at ``distance`` from ``position``, on the counter-clockwise side (sweep direction)."""
    rho = jnp.maximum(jnp.linalg.norm(position), 1e-6)
    phi = jnp.arctan2(position[1], position[0])
    # |g - p|^2 = d^2 with |g| = 1  =>  rho * cos(theta - phi) = (1 + rho^2 - d^2) / 2
    cos_offset = jnp.clip((1.0 + rho**2 - distance**2) / (2.0 * rho), -1.0, 1.0)
    theta = jnp.clip(phi + jnp.arccos(cos_offset), 0.0, jnp.pi)
    return jnp.stack([jnp.cos(theta), jnp.sin(theta)])


def _remember_goal(policy_state: PRNPolicyState, obs: jax.Array, sub_episode_length: int):
    """(new_sub_episode, goal_known, goal): the first positive reward pins the goal exactly (reward = 1 - distance,
    goal on the unit circle). A reward read on the first step of a sub-episode belongs to the previous
    sub-episode's last position, so it is ignored."""
    position, last_reward = obs[:2], obs[2]
    new_sub_episode = policy_state.steps % sub_episode_length == 0
    discovered = ~policy_state.goal_known & ~new_sub_episode & (last_reward > 0)
    goal_known = policy_state.goal_known | discovered
    goal = jnp.where(discovered, _goal_from_reading(position, 1.0 - last_reward), policy_state.goal)
    return new_sub_episode, goal_known, goal


def prn_reference_policy(
    policy_state: PRNPolicyState,
    obs: jax.Array,
    key: jax.Array | None = None,
    *,
    sub_episode_length: int = 100,
    reach_tolerance: float = 0.02,
    sweep_radius: float = 1.0,
    advance_when_past: bool = False,
) -> tuple[jax.Array, PRNPolicyState]:
    """One step of the scripted PRN policy: ``(action f32[2], next policy_state)``.

    ``obs`` is the augmented observation [x, y, last_reward, ...] (MetaEpisodeFn with reward_in_obs=True;
    a time feature after it is ignored). While the goal is unknown it runs to (sweep_radius, 0) and sweeps the
    arc of that radius counter-clockwise, moving the sweep point on once the robot is within
    ``reach_tolerance`` of it (the goal disk is 0.2 wide), or with ``advance_when_past`` also once the robot is
    near the arc and already past the point in angle. The first positive reward gives the goal exactly (reward
    = 1 - distance and the goal is on the unit circle), after which it goes straight to the goal, in this and
    every later sub-episode. Sub-episode boundaries are counted with ``sub_episode_length``. Pure; ``key`` is
    unused.
    """
    del key
    position = obs[:2]
    new_sub_episode, goal_known, goal = _remember_goal(policy_state, obs, sub_episode_length)

    sweep_angle = jnp.where(new_sub_episode, 0.0, policy_state.sweep_angle)
    sweep_point = sweep_radius * jnp.stack([jnp.cos(sweep_angle), jnp.sin(sweep_angle)])
    reached = jnp.linalg.norm(position - sweep_point) < reach_tolerance
    if advance_when_past:
        near_arc = jnp.linalg.norm(position) > sweep_radius - reach_tolerance
        reached = reached | (near_arc & (jnp.arctan2(position[1], position[0]) > sweep_angle))
    # advance by one step of the clipped box's speed along the arc's tangent (faster on the diagonals)
    tangent_speed = 0.95 * STEP_SCALE / jnp.maximum(jnp.abs(jnp.sin(sweep_angle)), jnp.abs(jnp.cos(sweep_angle)))
    sweep_angle = jnp.where(reached, jnp.minimum(sweep_angle + tangent_speed, jnp.pi), sweep_angle)
    sweep_point = sweep_radius * jnp.stack([jnp.cos(sweep_angle), jnp.sin(sweep_angle)])

    target = jnp.where(goal_known, goal, sweep_point)
    action = action_towards(position, target)
    next_state = PRNPolicyState(policy_state.steps + 1, sweep_angle.astype(jnp.float32), goal_known, goal)
    return action.astype(jnp.float32), next_state
