"""Escape Room: the wall and its door both ways, reward, start and task distributions, the Gymnasium face,
vectorisation and the scripted reference policy."""

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mamba_rl.envs  # noqa: F401  (registers the ids)
from env_checks import (
    assert_face_matches_functional,
    check_registered_env,
    held_out_tasks,
    mean_meta_episode_return,
    run_whole_meta_episode,
)
from mamba_rl.envs.families.escape_room.env import EscapeRoom, EscapeRoomState, EscapeRoomTask, wall_crossings
from mamba_rl.envs.families.escape_room.policy import escape_room_reference_policy, escape_room_reference_policy_init
from mamba_rl.envs.meta import MetaEpisodeFn
from mamba_rl.envs.registry import make_functional, make_vector

KEY = jax.random.key(0)
ENV = EscapeRoom()
DOOR_UP = EscapeRoomTask(door_angle=jnp.array(np.pi / 2, jnp.float32))  # door around (0, 1)
DOOR_RIGHT = EscapeRoomTask(door_angle=jnp.array(0.0, jnp.float32))  # door around (1, 0): (0, 1) is wall


def _step(position, action, task):
    state = EscapeRoomState(jnp.asarray(position, jnp.float32))
    state, reward, terminated = ENV.step(KEY, state, jnp.asarray(action, jnp.float32), task)
    assert not terminated
    return np.asarray(state.position), float(reward)


def _polar(radius, angle):
    return radius * np.array([np.cos(angle), np.sin(angle)], np.float32)


def test_moves_a_tenth_of_the_clipped_action_inside_the_room():
    position, reward = _step([0.1, 0.2], [5.0, -0.5], DOOR_UP)
    np.testing.assert_allclose(position, [0.2, 0.15], atol=1e-7)
    assert reward == 0.0


def test_the_wall_stops_a_step_just_inside_in_the_direction_it_aimed():
    position, reward = _step([0.0, 0.95], [0.0, 1.0], DOOR_RIGHT)
    np.testing.assert_allclose(position, [0.0, 0.99], atol=1e-6)
    assert reward == 0.0
    proposed = np.array([0.4, 1.0])  # an oblique push from (0.3, 0.9)
    position, reward = _step([0.3, 0.9], [1.0, 1.0], DOOR_RIGHT)
    np.testing.assert_allclose(position, 0.99 * proposed / np.linalg.norm(proposed), atol=1e-6)
    assert reward == 0.0


def test_the_door_lets_the_step_through_unchanged():
    position, reward = _step([0.0, 0.95], [0.3, 1.0], DOOR_UP)
    np.testing.assert_allclose(position, [0.03, 1.05], atol=1e-6)
    assert reward == 1.0


@pytest.mark.parametrize("offset, passes", [(np.pi / 16 - 0.01, True), (np.pi / 16 + 0.01, False)])
def test_the_door_is_pi_over_8_wide(offset, passes):
    for side in (1, -1):  # both edges
        angle = np.pi / 2 + side * offset
        position, reward = _step(_polar(0.95, angle), _polar(1.0, angle), DOOR_UP)  # radially out
        assert reward == float(passes)
        np.testing.assert_allclose(np.linalg.norm(position), 1.05 if passes else 0.99, atol=1e-5)


def test_the_crossing_point_decides_not_where_the_step_aims():
    # from just inside the wall at angle 1.3 (the door starts at pi/2 - pi/16 ~ 1.374), slide towards the door
    start = _polar(0.999, 1.3)
    tangent, outward = np.array([-np.sin(1.3), np.cos(1.3)]), np.array([np.cos(1.3), np.sin(1.3)])
    action = (tangent + 0.2 * outward).astype(np.float32)
    proposed = start + 0.1 * action
    _, _, exits, crossing = wall_crossings(jnp.asarray(start), jnp.asarray(proposed))
    assert exits and np.arctan2(crossing[1], crossing[0]) < np.pi / 2 - np.pi / 16  # crosses the wall
    assert abs(np.arctan2(proposed[1], proposed[0]) - np.pi / 2) < np.pi / 16  # ... though it aims in the door
    position, reward = _step(start, action, DOOR_UP)
    assert reward == 0.0
    np.testing.assert_allclose(position, 0.99 * proposed / np.linalg.norm(proposed), atol=1e-6)
    # which is how sliding along the wall works: the next outward push now goes through
    _, reward = _step(position, outward, DOOR_UP)
    assert reward == 1.0


def test_coming_back_in_works_only_through_the_door():
    position, reward = _step([0.0, 1.05], [0.0, -1.0], DOOR_UP)  # back in through the door
    np.testing.assert_allclose(position, [0.0, 0.95], atol=1e-6)
    assert reward == 0.0
    position, reward = _step([0.0, 1.05], [0.0, -1.0], DOOR_RIGHT)  # the wall blocks from outside too
    np.testing.assert_allclose(position, [0.0, 1.01], atol=1e-6)
    assert reward == 1.0
    proposed = np.array([0.15, 0.95])
    position, _ = _step([0.05, 1.05], [1.0, -1.0], DOOR_RIGHT)
    np.testing.assert_allclose(position, 1.01 * proposed / np.linalg.norm(proposed), atol=1e-6)


def test_a_chord_through_the_disk_is_judged_at_both_crossings():
    # from (-0.05, 0.999) to (0.05, 0.999), both just outside: dips into the disk around (0, 1) and out again
    start, action = np.array([-0.05, 0.999]), np.array([1.0, 0.0])
    enters, _, exits, _ = wall_crossings(jnp.asarray(start), jnp.asarray(start + 0.1 * action))
    assert enters and exits
    position, _ = _step(start, action, DOOR_UP)  # both crossings in the door: passes
    np.testing.assert_allclose(position, [0.05, 0.999], atol=1e-6)
    position, reward = _step(start, action, DOOR_RIGHT)  # entry blocked: stays just outside
    np.testing.assert_allclose(np.linalg.norm(position), 1.01, atol=1e-6)
    assert reward == 1.0
    door_left_of_up = EscapeRoomTask(door_angle=jnp.array(np.pi / 2 + np.pi / 16 - 0.01, jnp.float32))
    position, reward = _step(start, action, door_left_of_up)  # enters through the door, exit is wall
    np.testing.assert_allclose(np.linalg.norm(position), 0.99, atol=1e-6)
    assert reward == 0.0


def test_outside_the_room_the_plane_is_free():
    position, reward = _step([0.0, 1.5], [-1.0, 1.0], DOOR_RIGHT)
    np.testing.assert_allclose(position, [-0.1, 1.6], atol=1e-6)
    assert reward == 1.0
    position, _ = _step([3.0, -3.0], [1.0, 1.0], DOOR_RIGHT)
    np.testing.assert_allclose(position, [3.1, -2.9], atol=1e-6)


@pytest.mark.parametrize(
    "position, expected", [((0, 0), 0), ((0.7, 0.7), 0), ((0, 1.0), 0), ((0, 1.01), 1), ((2, -3), 1)]
)
def test_reward_is_one_exactly_outside(position, expected):
    assert float(ENV.reward(jnp.asarray(position, jnp.float32))) == expected


def test_starts_fill_the_unit_disk_with_uniform_radius():
    starts = np.asarray(jax.vmap(lambda key: ENV.reset(key, DOOR_UP).position)(jax.random.split(KEY, 4000)))
    radius = np.linalg.norm(starts, axis=-1)
    assert radius.max() <= 1.0 + 1e-6
    assert radius.min() < 0.01 and radius.max() > 0.99
    assert abs(radius.mean() - 0.5) < 0.02  # r ~ U(0, 1), not sqrt(U)
    angles = np.arctan2(starts[:, 1], starts[:, 0])
    counts, _ = np.histogram(angles, bins=8, range=(-np.pi, np.pi))
    assert counts.min() > 0.8 * len(starts) / 8  # every direction
    # every sub-episode draws its own start (from the reset key), in the same task
    meta = MetaEpisodeFn(EscapeRoom(sub_episode_length=1))
    meta_state, obs = meta.reset(KEY, DOOR_UP)
    meta_state, next_obs, _, _, sub_episode_start = meta.step(jax.random.key(1), meta_state, jnp.zeros(2))
    assert sub_episode_start and not np.allclose(obs[:2], next_obs[:2])


def test_door_centres_cover_zero_to_pi():
    doors = np.asarray(jax.vmap(ENV.sample_task)(jax.random.split(KEY, 2000)).door_angle)
    assert doors.min() >= 0.0 and doors.max() <= np.pi
    assert doors.min() < 0.02 and doors.max() > np.pi - 0.02
    assert abs(doors.mean() - np.pi / 2) < 0.1


def test_random_walks_leave_only_through_the_door():
    rng = np.random.default_rng(3)
    tasks = jax.vmap(ENV.sample_task)(jax.random.split(KEY, 64))
    positions = np.zeros((64, 2), np.float32)
    crossings = 0
    step = jax.jit(jax.vmap(lambda state, action, task: ENV.step(KEY, state, action, task)))
    for _ in range(300):
        action = rng.uniform(-1, 1, size=(64, 2)).astype(np.float32) + 0.3 * positions  # drift outwards
        state, _, _ = step(EscapeRoomState(jnp.asarray(positions)), jnp.asarray(action), tasks)
        new = np.asarray(state.position)
        crossed = (np.linalg.norm(positions, axis=-1) <= 1) != (np.linalg.norm(new, axis=-1) <= 1)
        for i in np.flatnonzero(crossed):
            enters, entry, exits, exit_point = wall_crossings(jnp.asarray(positions[i]), jnp.asarray(new[i]))
            crossing = np.asarray(entry if enters else exit_point)
            offset = np.angle(np.exp(1j * (np.arctan2(crossing[1], crossing[0]) - float(tasks.door_angle[i]))))
            assert abs(offset) <= np.pi / 16 + 1e-4
        crossings += len(np.flatnonzero(crossed))
        positions = new
    assert crossings >= 20  # the walks do get out (and some back in)


def test_gymnasium_face_agrees_with_the_functional_env_step_for_step():
    assert_face_matches_functional(
        EscapeRoom(sub_episode_length=40),
        40,
        lambda rng: rng.uniform(-2, 2, size=2).astype(np.float32),
        start_state=lambda obs, task: EscapeRoomState(jnp.asarray(obs)),
    )


@pytest.mark.filterwarnings("ignore:.*Box observation space m:UserWarning")  # the plane is unbounded
def test_gymnasium_checker_passes():
    check_registered_env("mamba_rl/EscapeRoom-v0")


def test_registered_ids_and_render():
    env = make_functional("EscapeRoom")
    assert isinstance(env, EscapeRoom) and (env.sub_episode_length, env.num_sub_episodes) == (60, 2)
    face = gymnasium.make("mamba_rl/EscapeRoom-v0", render_mode="rgb_array", sub_episode_length=5)
    face.reset(seed=0)
    image = face.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    colours = {tuple(c) for c in image.reshape(-1, 3)}
    assert {(60, 60, 60), (90, 200, 90), (220, 40, 40)} <= colours  # wall, door, robot


def test_vector_env_runs_whole_meta_episodes():
    vector = make_vector("EscapeRoom", num_envs=4, seed=0)
    obs = vector.reset()
    assert obs.shape == (4, 4) and vector.meta_episode_length == 120

    def check_step(t, previous, batch):
        assert (batch.sub_episode == (t + 1 >= 60)).all()
        if t != 59:  # (at the boundary the obs is the next sub-episode's start)
            np.testing.assert_array_equal(batch.reward, np.linalg.norm(batch.obs[:, :2], axis=-1) > 1)

    run_whole_meta_episode(
        vector,
        obs,
        lambda rng: rng.uniform(-1, 1, size=(4, 2)).astype(np.float32),
        119,
        np.zeros((4, 2), np.float32),
        check_step,
    )


def _forgetful(policy_state, obs):
    """The reference search, with its memory wiped at every sub-episode start (never exploits the door)."""
    fresh = escape_room_reference_policy_init()._replace(steps=policy_state.steps)
    policy_state = jax.tree_util.tree_map(
        lambda wiped, kept: jnp.where(policy_state.steps % 60 == 0, wiped, kept), fresh, policy_state
    )
    return escape_room_reference_policy(policy_state, obs)


@pytest.mark.slow
def test_reference_policy_finds_and_remembers_the_door():
    held_out = held_out_tasks(ENV, 200, seed=12345)
    init = escape_room_reference_policy_init()
    reference = mean_meta_episode_return(ENV, escape_room_reference_policy, init, held_out, seed=7)
    forgetful = mean_meta_episode_return(ENV, _forgetful, init, held_out, seed=7)
    straight_up = mean_meta_episode_return(
        ENV, lambda state, obs: (jnp.array([0.0, 1.0]), state), init, held_out, seed=7
    )
    # ~89 over 1000 tasks: ~38 in the search sub-episode (reach the end of the upper half, slide on average
    # a quarter of the arc) and ~51 in the second (straight to the door, ~9 steps); 80 is that less a margin
    assert reference >= 80.0
    assert reference > forgetful + 8.0  # remembering the door is worth ~12
    assert straight_up < 0.35 * reference  # the door is overhead in 1 task out of 8
