"""PRN (Point Robot Navigation): find a hidden goal on the upper half of the unit circle, then return to it.

The robot starts every sub-episode at the origin. An action in [-1, 1]^2 is clipped and moves the robot by
0.1 * action. The goal sits on the upper half circle of radius 1 (angle ~ U(0, pi)); the reward is
1 - distance inside the goal radius (0.2) and 0 outside, so the agent must search in the first sub-episode
and exploit what it learnt in the following ones. The position is NOT clipped to a box: the plane is
unbounded, as in the reference implementation (a robot that wanders off simply earns nothing).

Also here: ``render`` (plain numpy drawing). The scripted reference policy is in ``policy.py``.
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
