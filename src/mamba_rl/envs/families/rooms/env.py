"""Rooms-N: a row of N 3x3 rooms joined by corridors; find the goal hidden in a corner of each room, in order.

Layout (cells, x to the right, y upwards): room i (0-based) spans columns 6i .. 6i+2 and rows 0 .. 2; between
room i and room i+1 runs a corridor of 3 cells, columns 6i+3 .. 6i+5, in the middle row (y = 1) only. The
map is 6N - 3 cells wide and 3 high; every other cell is wall. Actions: 0 stay, 1 up (y+1), 2 right (x+1),
3 down (y-1), 4 left (x-1); a move into a wall or off the map leaves the agent where it is.

Task: one goal per room, in one of its four corners: corner index 0 = bottom-left, 1 = top-left,
2 = top-right, 3 = bottom-right (int32[N], i.i.d. uniform). Every sub-episode starts at the middle of the
left edge of room 1, cell (0, 1).

Reward, after each move: +1 if the agent stands on goal i and goals 1 .. i-1 were all reached earlier in
this sub-episode, else -0.1. Goals 1 .. N-1 pay once per sub-episode (reaching one moves the target on);
goal N pays on every step the agent stands on it once all earlier goals were reached (also after leaving
and coming back). A goal reached out of order pays -0.1 and does not count. T = 100, K = 2 (the paper's
text does not give T, K or the exact layout; docs/environments.md lists the choices).

Observation: the normalised position (x / (W - 1), y / 2) in [0, 1]^2, where W = 6N - 3 is the map width.

Also here: ``render``. The scripted reference policy is in ``policy.py``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.envs.core import FunctionalEnv, check_episode_lengths

ROOM_SIZE = 3
ROOM_PITCH = 6  # columns from one room's left edge to the next one's: 3 room columns + 3 corridor columns
CORRIDOR_ROW = 1
START_CELL = (0, 1)
GOAL_REWARD = 1.0
STEP_PENALTY = -0.1

# action index -> (dx, dy)
MOVES = jnp.array([[0, 0], [0, 1], [1, 0], [0, -1], [-1, 0]], jnp.int32)
# corner index -> (dx, dy) inside a room: bottom-left, top-left, top-right, bottom-right
CORNER_OFFSETS = jnp.array([[0, 0], [0, 2], [2, 2], [2, 0]], jnp.int32)


class RoomsTask(NamedTuple):
    goal_corners: jax.Array  # int32[N]: the corner (0..3) holding each room's goal


class RoomsState(NamedTuple):
    cell: jax.Array  # int32[2]: (x, y)
    goals_reached: jax.Array  # int32[]: goals reached in order in this sub-episode, 0..N


def map_width(num_rooms: int) -> int:
    return ROOM_PITCH * num_rooms - (ROOM_PITCH - ROOM_SIZE)


def goal_cells(goal_corners: jax.Array) -> jax.Array:
    """The cell of each room's goal: int32[N, 2]."""
    room_left = ROOM_PITCH * jnp.arange(goal_corners.shape[0], dtype=jnp.int32)  # int32[N]
    return CORNER_OFFSETS[goal_corners] + jnp.stack([room_left, jnp.zeros_like(room_left)], -1)


def observation_scale(num_rooms: int) -> jax.Array:
    """f32[2]: what ``observe`` divides the cell by (the largest x and y)."""
    return jnp.array([map_width(num_rooms) - 1, ROOM_SIZE - 1], jnp.float32)


def is_floor(cell: jax.Array, num_rooms: int) -> jax.Array:
    """Whether ``cell`` int32[2] is inside the map and not a wall (bool[])."""
    x, y = cell[0], cell[1]
    on_map = (x >= 0) & (x < map_width(num_rooms)) & (y >= 0) & (y < ROOM_SIZE)
    in_room = (x % ROOM_PITCH) < ROOM_SIZE
    return on_map & (in_room | (y == CORRIDOR_ROW))


class Rooms(FunctionalEnv):
    """Rooms-N as a functional env. Observation: normalised (x, y) f32[2]; action: one of 5 (discrete)."""

    obs_dim = 2
    action_dim = 5
    discrete = True

    def __init__(self, num_rooms: int = 3, sub_episode_length: int = 100, num_sub_episodes: int = 2):
        if num_rooms < 1:
            raise ValueError(f"num_rooms must be >= 1, got {num_rooms}")
        check_episode_lengths(sub_episode_length, num_sub_episodes)
        self.num_rooms = int(num_rooms)
        self.sub_episode_length = int(sub_episode_length)
        self.num_sub_episodes = int(num_sub_episodes)
        self.width = map_width(self.num_rooms)
        self.description = (
            f"Rooms-{self.num_rooms}: a row of {self.num_rooms} 3x3 room(s); visit the goal hidden in a corner "
            "of each room, in order"
        )

    def sample_task(self, key: jax.Array) -> RoomsTask:
        return RoomsTask(goal_corners=jax.random.randint(key, (self.num_rooms,), 0, 4, jnp.int32))

    def reset(self, key: jax.Array, task: RoomsTask) -> RoomsState:
        del key, task  # the start is always the same cell
        return RoomsState(cell=jnp.array(START_CELL, jnp.int32), goals_reached=jnp.array(0, jnp.int32))

    def step(self, key, state: RoomsState, action, task: RoomsTask):
        del key  # deterministic dynamics
        wanted = state.cell + MOVES[jnp.clip(jnp.asarray(action, jnp.int32), 0, self.action_dim - 1)]
        cell = jnp.where(is_floor(wanted, self.num_rooms), wanted, state.cell)
        # the goal that pays now: the next one in order, or the last one once all are reached
        current_goal = goal_cells(task.goal_corners)[jnp.minimum(state.goals_reached, self.num_rooms - 1)]
        on_goal = jnp.all(cell == current_goal)
        reward = jnp.where(on_goal, GOAL_REWARD, STEP_PENALTY).astype(jnp.float32)
        goals_reached = jnp.minimum(state.goals_reached + on_goal.astype(jnp.int32), self.num_rooms)
        return RoomsState(cell, goals_reached), reward, jnp.array(False)

    def observe(self, state: RoomsState) -> jax.Array:
        return state.cell.astype(jnp.float32) / observation_scale(self.num_rooms)

    def render(self, state: RoomsState, task: RoomsTask, cell_pixels: int = 12) -> np.ndarray:
        return draw_rooms(
            np.asarray(state.cell), np.asarray(goal_cells(jnp.asarray(task.goal_corners))), int(state.goals_reached),
            self.num_rooms, cell_pixels,
        )


# ----------------------------------------------------------------------------------------------
# Rendering
# ----------------------------------------------------------------------------------------------

WALL_COLOUR = (60, 60, 60)
FLOOR_COLOUR = (255, 255, 255)
GOAL_COLOUR = (90, 200, 90)  # goals still to reach
REACHED_GOAL_COLOUR = (190, 230, 190)
AGENT_COLOUR = (220, 40, 40)


def draw_rooms(
    cell: np.ndarray, goals: np.ndarray, goals_reached: int, num_rooms: int, cell_pixels: int = 12
) -> np.ndarray:
    """uint8[3 * cell_pixels, width * cell_pixels, 3]: walls dark, goals green (pale once reached), agent red."""
    width = map_width(num_rooms)
    colours = np.empty((ROOM_SIZE, width, 3), np.uint8)  # [row from the top, x]
    for y in range(ROOM_SIZE):
        for x in range(width):
            floor = bool(is_floor(np.array([x, y]), num_rooms))
            colours[ROOM_SIZE - 1 - y, x] = FLOOR_COLOUR if floor else WALL_COLOUR
    for index, (x, y) in enumerate(goals):
        colours[ROOM_SIZE - 1 - y, x] = REACHED_GOAL_COLOUR if index < goals_reached else GOAL_COLOUR
    image = np.repeat(np.repeat(colours, cell_pixels, 0), cell_pixels, 1)
    x, y = int(cell[0]), int(cell[1])
    top, left, margin = (ROOM_SIZE - 1 - y) * cell_pixels, x * cell_pixels, cell_pixels // 4
    image[top + margin : top + cell_pixels - margin, left + margin : left + cell_pixels - margin] = AGENT_COLOUR
    return image
