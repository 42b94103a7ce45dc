"""Rooms-N's scripted reference policy: search the corners of each room in a fixed order, then revisit the
remembered goals directly (near Bayes-optimal)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mamba_rl.envs.families.rooms.env import (
    CORNER_OFFSETS,
    CORRIDOR_ROW,
    ROOM_PITCH,
    ROOM_SIZE,
    observation_scale,
)


# corners in the order the search visits them, entering a room at the middle of its left edge: the two
# left corners first (1 and 2 steps away), then the right ones, which are on the way out
SEARCH_ORDER = jnp.array([0, 1, 2, 3], jnp.int32)
STAY, UP, RIGHT, DOWN, LEFT = range(5)


class RoomsPolicyState(NamedTuple):
    """Memory of the reference policy (carried across the whole meta-episode)."""

    steps: jax.Array  # int32: actions taken so far in the meta-episode
    goals_reached: jax.Array  # int32: goals reached in this sub-episode (read from the rewards)
    search_index: jax.Array  # int32: position in SEARCH_ORDER of the next corner to try in the current room
    known_corners: jax.Array  # int32[N]: each room's goal corner once found, else -1


def rooms_reference_policy_init(num_rooms: int = 3) -> RoomsPolicyState:
    """The reference policy's memory at the start of a meta-episode (vmap or broadcast it for a batch)."""
    return RoomsPolicyState(
        steps=jnp.array(0, jnp.int32),
        goals_reached=jnp.array(0, jnp.int32),
        search_index=jnp.array(0, jnp.int32),
        known_corners=jnp.full((num_rooms,), -1, jnp.int32),
    )


def _move_towards(cell: jax.Array, target: jax.Array) -> jax.Array:
    """A shortest-path action from ``cell`` to ``target`` (a room cell): int32[].

    Inside the target's room any Manhattan path works (horizontal first); from elsewhere, first get to the
    corridor row, then go along it.
    """
    x, y = cell[0], cell[1]
    target_x, target_y = target[0], target[1]
    same_room = (x // ROOM_PITCH == target_x // ROOM_PITCH) & (x % ROOM_PITCH < ROOM_SIZE)
    horizontal = jnp.where(target_x > x, RIGHT, LEFT)
    vertical = jnp.where(target_y > y, UP, DOWN)
    in_room_action = jnp.where(x != target_x, horizontal, jnp.where(y != target_y, vertical, STAY))
    corridor_vertical = jnp.where(CORRIDOR_ROW > y, UP, DOWN)
    travel_action = jnp.where(y != CORRIDOR_ROW, corridor_vertical, horizontal)
    return jnp.where(same_room, in_room_action, travel_action).astype(jnp.int32)


def rooms_reference_policy(
    policy_state: RoomsPolicyState,
    obs: jax.Array,
    key: jax.Array | None = None,
    *,
    num_rooms: int = 3,
    sub_episode_length: int = 100,
) -> tuple[jax.Array, RoomsPolicyState]:
    """One step of the scripted Rooms-N policy: ``(action int32[], next policy_state)``.

    ``obs`` is the augmented observation [x_norm, y_norm, last_reward, ...] (reward_in_obs=True). Room by room,
    it goes to the goal's corner if known, else tries the corners in ``SEARCH_ORDER``; a +1 reward says the
    agent stands on the goal it was after (the env pays only the next goal in order), which is remembered for
    later sub-episodes. After the last goal it stays on it. Pure; ``key`` is unused.
    """
    del key
    cell = jnp.round(obs[:2] * observation_scale(num_rooms)).astype(jnp.int32)
    last_reward = obs[2]
    new_sub_episode = policy_state.steps % sub_episode_length == 0
    goals_reached = jnp.where(new_sub_episode, 0, policy_state.goals_reached)
    search_index = jnp.where(new_sub_episode, 0, policy_state.search_index)
    room = jnp.minimum(goals_reached, num_rooms - 1)
    room_left = ROOM_PITCH * room

    # a reward on the first step of a sub-episode belongs to the previous one
    found = ~new_sub_episode & (last_reward > 0) & (goals_reached < num_rooms)
    found_corner = jnp.argmax(jnp.all(CORNER_OFFSETS + jnp.array([room_left, 0]) == cell, axis=-1)).astype(jnp.int32)
    known_corners = jnp.where(
        found, policy_state.known_corners.at[room].set(found_corner), policy_state.known_corners
    )
    searched_here = ~found & (goals_reached < num_rooms) & jnp.all(
        cell == CORNER_OFFSETS[SEARCH_ORDER[jnp.minimum(search_index, 3)]] + jnp.array([room_left, 0])
    )
    search_index = jnp.where(found, 0, search_index + searched_here.astype(jnp.int32))
    goals_reached = goals_reached + found.astype(jnp.int32)

    room = jnp.minimum(goals_reached, num_rooms - 1)
    known = known_corners[room]
    corner = jnp.where(known >= 0, known, SEARCH_ORDER[jnp.minimum(search_index, 3)])
    target = CORNER_OFFSETS[corner] + jnp.array([ROOM_PITCH * room, 0])
    action = jnp.where(goals_reached >= num_rooms, STAY, _move_towards(cell, target))
    next_state = RoomsPolicyState(policy_state.steps + 1, goals_reached, search_index, known_corners)
    return action.astype(jnp.int32), next_state
