"""Escape Room's scripted reference policy: slide along the upper half of the wall from its nearest end until out;
afterwards go straight to the remembered door."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mamba_rl.envs.families.escape_room.env import ROOM_RADIUS, wall_crossings
from mamba_rl.envs.families.prn.env import STEP_SCALE
from mamba_rl.envs.families.prn.policy import action_towards


_SLIDE_START = 0.99  # radius of the point, at the chosen end of the upper half, where sliding starts (at the wall)
_OUTWARD_PUSH = 0.5  # outward part of the sliding action (relative to the tangential part)
_DOOR_INNER = 0.85  # waypoint radius in front of the remembered door
_DOOR_OUTER = 1.3  # target radius beyond the remembered door


class EscapeRoomPolicyState(NamedTuple):
    """Memory of the reference policy (carried across the whole meta-episode)."""

    steps: jax.Array  # int32: actions taken so far in the meta-episode
    sliding: jax.Array  # bool: reached the chosen end of the upper half; now sliding along the wall
    slide_direction: jax.Array  # f32: +1 counter-clockwise (from angle 0), -1 clockwise (from angle pi)
    previous_position: jax.Array  # f32[2]
    door_known: jax.Array  # bool
    door_angle: jax.Array  # f32: where to go through the door, once known


def escape_room_reference_policy_init() -> EscapeRoomPolicyState:
    """The reference policy's memory at the start of a meta-episode (vmap or broadcast it for a batch)."""
    return EscapeRoomPolicyState(
        steps=jnp.array(0, jnp.int32),
        sliding=jnp.array(False),
        slide_direction=jnp.array(1.0, jnp.float32),
        previous_position=jnp.zeros(2, jnp.float32),
        door_known=jnp.array(False),
        door_angle=jnp.array(0.0, jnp.float32),
    )


def _unit(angle: jax.Array) -> jax.Array:
    return jnp.stack([jnp.cos(angle), jnp.sin(angle)])


def _slide_action(position: jax.Array, direction: jax.Array) -> jax.Array:
    """Push along the wall (tangent, sign ``direction``) and a little outwards, at full box speed."""
    outward = position / jnp.maximum(jnp.linalg.norm(position), 1e-6)
    tangent = direction * jnp.stack([-outward[1], outward[0]])
    wanted = tangent + _OUTWARD_PUSH * outward
    return wanted / jnp.max(jnp.abs(wanted))


def _door_approach_action(position: jax.Array, door_angle: jax.Array) -> jax.Array:
    """Head for a point just inside the door, then straight out through it (and keep going)."""
    inner, outer = _DOOR_INNER * _unit(door_angle), _DOOR_OUTER * _unit(door_angle)
    far_from_door = (jnp.linalg.norm(position - inner) > 1.5 * STEP_SCALE) & (jnp.linalg.norm(position) <= 1.0)
    return action_towards(position, jnp.where(far_from_door, inner, outer))


def _remember_door(policy_state: EscapeRoomPolicyState, position: jax.Array, outside: jax.Array,
                   new_sub_episode: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(door_known, door_angle): the first step that gets out fixes the door where it crossed the wall, pi/32
    further along the slide."""
    # where the previous step crossed the wall (meaningful only on the step that got out)
    _, _, _, crossing = wall_crossings(policy_state.previous_position, position)
    just_escaped = outside & ~policy_state.door_known & ~new_sub_episode
    lead_in = jnp.where(policy_state.sliding, policy_state.slide_direction * jnp.pi / 32, 0.0)
    door_angle = jnp.where(just_escaped, jnp.arctan2(crossing[1], crossing[0]) + lead_in, policy_state.door_angle)
    return policy_state.door_known | just_escaped, door_angle


def escape_room_reference_policy(
    policy_state: EscapeRoomPolicyState,
    obs: jax.Array,
    key: jax.Array | None = None,
    *,
    sub_episode_length: int = 60,
) -> tuple[jax.Array, EscapeRoomPolicyState]:
    """One step of the scripted Escape Room policy: ``(action f32[2], next policy_state)``.

    ``obs`` is the (augmented) observation starting [x, y, ...]. While the door is unknown: run to the wall at
    the nearer end of the upper half (angle pi if x < 0, else 0), then slide along the wall over the upper
    half towards the other end (pushing along it and a little outwards) until outside. The first step that
    gets out fixes the door: the angle where that step crossed the wall, moved pi/32 further along the slide
    (sliding meets the door's leading edge first, or starts inside the door when it covers the end; pi/32 is
    half the door's half-width, a margin both ways). Once outside it stays put; in later sub-episodes it
    goes straight to the remembered door. Sub-episode boundaries are counted with
    ``sub_episode_length``. Pure; ``key`` is unused.
    """
    del key
    position = obs[:2]
    new_sub_episode = policy_state.steps % sub_episode_length == 0
    outside = jnp.linalg.norm(position) > ROOM_RADIUS
    door_known, door_angle = _remember_door(policy_state, position, outside, new_sub_episode)

    slide_direction = jnp.where(new_sub_episode, jnp.where(position[0] < 0, -1.0, 1.0), policy_state.slide_direction)
    # the wall is first touched AT the end (not on the way there), so the first way out found is the door's
    # edge that the slide meets first, or the end itself when the door covers it
    slide_start = _SLIDE_START * _unit(jnp.where(slide_direction < 0, jnp.pi, 0.0))
    at_slide_start = jnp.linalg.norm(position - slide_start) < 0.5 * STEP_SCALE
    sliding = (policy_state.sliding & ~new_sub_episode) | at_slide_start

    search_action = jnp.where(
        sliding, _slide_action(position, slide_direction), action_towards(position, slide_start)
    )
    action = jnp.where(door_known, _door_approach_action(position, door_angle), search_action)
    action = jnp.where(outside & ~new_sub_episode, 0.0, action)  # out: stay (the plane outside is free)
    next_state = EscapeRoomPolicyState(
        steps=policy_state.steps + 1,
        sliding=sliding,
        slide_direction=slide_direction.astype(jnp.float32),
        previous_position=position.astype(jnp.float32),
        door_known=door_known,
        door_angle=door_angle.astype(jnp.float32),
    )
    return action.astype(jnp.float32), next_state
