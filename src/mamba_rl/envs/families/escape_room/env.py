"""Escape Room: a point robot in a circular room of radius 1 must find the one door and get out.

Dynamics as PRN: an action in [-1, 1]^2 is clipped and moves the robot by 0.1 * action. Every sub-episode
starts at s = r (sin phi, cos phi) with r ~ U(0, 1), phi ~ U(-pi, pi), drawn from the reset key (r uniform,
not sqrt-uniform, so starts crowd the centre, as in the reference setup). The task is the door: an arc of
angular width pi/8 in the wall |s| = 1, centred at theta ~ U(0, pi), where angles are measured the usual
way (point (cos theta, sin theta)), so the door is on the upper half of the wall. Reward: 1 if |s| > 1
after the step, else 0. T = 60, K = 2; the episode never terminates early.

The wall, with our choices made explicit:

* Leaving (from |s| <= 1 to |s'| > 1): the step crosses the wall at the segment's exit point. If that
  point's angle lies within the door the step goes through unchanged; otherwise the robot ends at
  0.99 * s'/|s'|, just inside the wall, in the direction of where it tried to go. Pushing outwards and
  sideways therefore slides the robot along the wall.
* Coming back (from |s| > 1): the wall blocks from outside too, symmetrically. A step whose segment enters
  the disk at an angle outside the door ends at 1.01 * s'/|s'|, just outside; through the door it enters.
* A step can touch the disk twice (entering and leaving again on one short chord); each crossing is
  judged on its own: a blocked entry stops it outside, an allowed entry followed by a blocked exit stops
  it inside.
* Outside the room the plane is free and unbounded.

Also here: ``render``. The scripted reference policy is in ``policy.py``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.envs.core import FunctionalEnv, check_episode_lengths
from mamba_rl.envs.families.prn.env import STEP_SCALE  # same point-robot action scale

ROOM_RADIUS = 1.0
DOOR_WIDTH = jnp.pi / 8  # angular width of the door (= its arc length on the unit wall)
INSIDE_STOP = 0.99  # a blocked exit ends at this radius
OUTSIDE_STOP = 1.01  # a blocked entry ends at this radius


class EscapeRoomTask(NamedTuple):
    door_angle: jax.Array  # f32[]: centre of the door, in [0, pi]


class EscapeRoomState(NamedTuple):
    position: jax.Array  # f32[2]


def angle_difference(a: jax.Array, b: jax.Array) -> jax.Array:
    """a - b wrapped to [-pi, pi)."""
    return (a - b + jnp.pi) % (2 * jnp.pi) - jnp.pi


def in_door(point: jax.Array, door_angle: jax.Array) -> jax.Array:
    """Whether the angle of ``point`` f32[2] lies within the door (bool[])."""
    angle = jnp.arctan2(point[1], point[0])
    return jnp.abs(angle_difference(angle, door_angle)) <= DOOR_WIDTH / 2


def wall_crossings(start: jax.Array, end: jax.Array):
    """Where the segment start -> end meets the wall: (enters, entry_point, exits, exit_point).

    With p(t) = start + t (end - start), |p(t)| = 1 has roots t_in <= t_out; the segment enters the disk
    at t_in if it starts outside and 0 <= t_in <= 1, and leaves at t_out if it reaches that root within
    the step (t_in <= 1 when starting outside, always when starting inside) and ends outside.
    """
    delta = end - start  # f32[2]
    a = jnp.maximum(jnp.dot(delta, delta), 1e-12)
    b = jnp.dot(start, delta)
    c = jnp.dot(start, start) - ROOM_RADIUS**2
    discriminant = b * b - a * c
    root = jnp.sqrt(jnp.maximum(discriminant, 0.0))
    t_in, t_out = (-b - root) / a, (-b + root) / a
    starts_outside = c > 0
    ends_outside = jnp.dot(end, end) > ROOM_RADIUS**2
    meets_circle = discriminant > 0
    enters = starts_outside & meets_circle & (t_in >= 0) & (t_in <= 1)
    exits = ends_outside & meets_circle & (~starts_outside | enters)
    return enters, start + t_in * delta, exits, start + t_out * delta


class EscapeRoom(FunctionalEnv):
    """Escape Room as a functional env. Observation: position f32[2]; action: f32[2] in [-1, 1]^2."""

    obs_dim = 2
    action_dim = 2
    discrete = False
    description = "Escape Room: find the door (width pi/8, upper half) in a circular wall; reward 1 outside"

    def __init__(self, sub_episode_length: int = 60, num_sub_episodes: int = 2):
        check_episode_lengths(sub_episode_length, num_sub_episodes)
        self.sub_episode_length = int(sub_episode_length)
        self.num_sub_episodes = int(num_sub_episodes)

    def sample_task(self, key: jax.Array) -> EscapeRoomTask:
        return EscapeRoomTask(door_angle=jax.random.uniform(key, (), minval=0.0, maxval=jnp.pi))

    def reset(self, key: jax.Array, task: EscapeRoomTask) -> EscapeRoomState:
        del task
        radius_key, angle_key = jax.random.split(key)
        radius = jax.random.uniform(radius_key, (), minval=0.0, maxval=1.0)
        phi = jax.random.uniform(angle_key, (), minval=-jnp.pi, maxval=jnp.pi)
        return EscapeRoomState(position=radius * jnp.stack([jnp.sin(phi), jnp.cos(phi)]))

    def step(self, key, state: EscapeRoomState, action, task: EscapeRoomTask):
        del key  # deterministic dynamics
        start = state.position
        proposed = start + STEP_SCALE * jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)  # f32[2]
        position = self.move(start, proposed, task.door_angle)
        return EscapeRoomState(position), self.reward(position), jnp.array(False)

    @staticmethod
    def move(start: jax.Array, proposed: jax.Array, door_angle: jax.Array) -> jax.Array:
        """Where a step from ``start`` towards ``proposed`` ends, given the wall and its door."""
        enters, entry_point, exits, exit_point = wall_crossings(start, proposed)
        entry_blocked = enters & ~in_door(entry_point, door_angle)
        exit_blocked = exits & ~entry_blocked & ~in_door(exit_point, door_angle)
        direction = proposed / jnp.maximum(jnp.linalg.norm(proposed), 1e-6)
        position = jnp.where(exit_blocked, INSIDE_STOP * direction, proposed)
        return jnp.where(entry_blocked, OUTSIDE_STOP * direction, position).astype(jnp.float32)

    @staticmethod
    def reward(position: jax.Array) -> jax.Array:
        """1 outside the room, 0 inside (f32[])."""
        return (jnp.linalg.norm(position) > ROOM_RADIUS).astype(jnp.float32)

    def observe(self, state: EscapeRoomState) -> jax.Array:
        return state.position.astype(jnp.float32)

    def render(self, state: EscapeRoomState, task: EscapeRoomTask, size: int = 128) -> np.ndarray:
        return draw_escape_room(np.asarray(state.position), float(task.door_angle), size)


# ----------------------------------------------------------------------------------------------
# Rendering
# ----------------------------------------------------------------------------------------------

_VIEW = (-1.6, 1.6)  # world window shown by render, both axes (positions outside are drawn at the border)
WALL_COLOUR = (60, 60, 60)
DOOR_COLOUR = (90, 200, 90)
ROBOT_COLOUR = (220, 40, 40)


def draw_escape_room(position: np.ndarray, door_angle: float, size: int = 128) -> np.ndarray:
    """uint8[size, size, 3]: white plane, dark circular wall, green door, red robot."""
    coords = np.linspace(*_VIEW, size)
    grid_x, grid_y = np.meshgrid(coords, coords[::-1])  # f32[size, size] each; image row 0 is the top
    pixel = (_VIEW[1] - _VIEW[0]) / size
    image = np.full((size, size, 3), 255, np.uint8)

    on_wall = np.abs(np.hypot(grid_x, grid_y) - ROOM_RADIUS) < 1.5 * pixel
    offset = np.angle(np.exp(1j * (np.arctan2(grid_y, grid_x) - door_angle)))  # wrapped to (-pi, pi]
    door = on_wall & (np.abs(offset) <= float(DOOR_WIDTH) / 2)
    image[on_wall & ~door] = WALL_COLOUR
    image[door] = DOOR_COLOUR
    shown = np.clip(position, _VIEW[0], _VIEW[1])
    image[np.hypot(grid_x - shown[0], grid_y - shown[1]) <= 0.05] = ROBOT_COLOUR
    return image
