"""PRN (Point Robot Navigation): find a hidden goal on the upper half of the unit circle, then return to it.

The robot starts every sub-episode at the origin. An action in [-1, 1]^2 is clipped and moves the robot by
0.1 * action. The goal sits on the upper half circle of radius 1 (angle ~ U(0, pi)); the reward is
1 - distance inside the goal radius (0.2) and 0 outside, so the agent must search in the first sub-episode
and exploit what it learnt in the following ones. The position is NOT clipped to a box: the plane is
unbounded, as in the reference implementation (a robot that wanders off simply earns nothing).

Also here: ``render`` (plain numpy drawing) and ``prn_reference_policy``, a scripted near Bayes-optimal
policy used as a sanity bar for learned agents.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.envs.core import FunctionalEnv, check_episode_lengths

STEP_SCALE = 0.1  # displacement per unit of (clipped) action


class PointRobotTask(NamedTuple):
    goal: jax.Array  # f32[2], on the upper half of the unit circle


class PointRobotState(NamedTuple):
    position: jax.Array  # f32[2]


class PointRobotNavigation(FunctionalEnv):
    """PRN as a functional env. Observation: position f32[2]; action: f32[2] in [-1, 1]^2."""

    obs_dim = 2
    action_dim = 2
    discrete = False
    description = "Point robot: find a goal on the upper half circle (reward 1 - dist within goal_radius)"

    def __init__(self, goal_radius: float = 0.2, sub_episode_length: int = 100, num_sub_episodes: int = 3):
        if goal_radius <= 0:
            raise ValueError(f"goal_radius must be > 0, got {goal_radius}")
        check_episode_lengths(sub_episode_length, num_sub_episodes)
        self.goal_radius = float(goal_radius)
        self.sub_episode_length = int(sub_episode_length)
        self.num_sub_episodes = int(num_sub_episodes)

    def sample_task(self, key: jax.Array) -> PointRobotTask:
        angle = jax.random.uniform(key, (), minval=0.0, maxval=jnp.pi)
        return PointRobotTask(goal=jnp.stack([jnp.cos(angle), jnp.sin(angle)]))

    def reset(self, key: jax.Array, task: PointRobotTask) -> PointRobotState:
        del key, task  # the start is always the origin
        return PointRobotState(position=jnp.zeros(2, jnp.float32))

    def step(self, key, state: PointRobotState, action, task: PointRobotTask):
        del key  # deterministic dynamics
        displacement = STEP_SCALE * jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)  # f32[2]
        position = state.position + displacement
        return PointRobotState(position), self.reward(position, task), jnp.array(False)

    def reward(self, position: jax.Array, task: PointRobotTask) -> jax.Array:
        """1 - distance to the goal inside ``goal_radius``, else 0 (f32 scalar)."""
        distance = jnp.linalg.norm(position - task.goal)
        return jnp.where(distance <= self.goal_radius, 1.0 - distance, 0.0).astype(jnp.float32)

    def observe(self, state: PointRobotState) -> jax.Array:
        return state.position.astype(jnp.float32)

    def render(self, state: PointRobotState, task: PointRobotTask, size: int = 128) -> np.ndarray:
        return draw_point_robot(np.asarray(state.position), np.asarray(task.goal), self.goal_radius, size)


# ----------------------------------------------------------------------------------------------
# Rendering
# ----------------------------------------------------------------------------------------------

_VIEW_X = (-1.5, 1.5)  # world window shown by render (positions outside are drawn at the border)
_VIEW_Y = (-0.75, 1.75)


def draw_point_robot(position: np.ndarray, goal: np.ndarray, goal_radius: float, size: int = 128) -> np.ndarray:
    """uint8[size, size, 3]: white plane, grey half circle, green goal disk, red robot."""
    xs = np.linspace(*_VIEW_X, size)
    ys = np.linspace(*_VIEW_Y, size)[::-1]  # image row 0 is the top
    grid_x, grid_y = np.meshgrid(xs, ys)  # f32[size, size] each
    pixel = (_VIEW_X[1] - _VIEW_X[0]) / size
    image = np.full((size, size, 3), 255, np.uint8)

    radius = np.hypot(grid_x, grid_y)
    arc = (np.abs(radius - 1.0) < pixel) & (grid_y >= 0)
    image[arc] = (150, 150, 150)
    goal_disk = np.hypot(grid_x - goal[0], grid_y - goal[1]) <= goal_radius
    image[goal_disk] = (120, 200, 120)
    shown = np.clip(position, [_VIEW_X[0], _VIEW_Y[0]], [_VIEW_X[1], _VIEW_Y[1]])
    robot = np.hypot(grid_x - shown[0], grid_y - shown[1]) <= 0.05
    image[robot] = (220, 40, 40)
    return image


# ----------------------------------------------------------------------------------------------
# Scripted reference policy
# ----------------------------------------------------------------------------------------------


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


def _action_towards(position: jax.Array, target: jax.Array) -> jax.Array:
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
    action = _action_towards(position, target)
    next_state = PRNPolicyState(policy_state.steps + 1, sweep_angle.astype(jnp.float32), goal_known, goal)
    return action.astype(jnp.float32), next_state
