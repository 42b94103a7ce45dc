"""Rooms-N: layout, walls and corridors, goal order and rewards, start and task distributions, the Gymnasium
face, vectorisation and the scripted reference policy."""

import functools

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
    meta_episode_returns,
    run_whole_meta_episode,
)
from mamba_rl.envs.meta import MetaEpisodeFn
from mamba_rl.envs.registry import make_functional, make_vector
from mamba_rl.envs.families.rooms.env import Rooms, RoomsState, RoomsTask, goal_cells, is_floor
from mamba_rl.envs.families.rooms.policy import rooms_reference_policy, rooms_reference_policy_init

KEY = jax.random.key(0)
STAY, UP, RIGHT, DOWN, LEFT = range(5)
ENV = Rooms(num_rooms=3)
# goals: room 1 top-left (0, 2), room 2 bottom-right (8, 0), room 3 top-right (14, 2)
TASK = RoomsTask(goal_corners=jnp.array([1, 3, 2], jnp.int32))


def _walk(env, task, actions, cell=(0, 1), goals_reached=0):
    """Step ``actions`` from ``cell``; returns the list of (cell, reward) after each step."""
    state = RoomsState(jnp.array(cell, jnp.int32), jnp.array(goals_reached, jnp.int32))
    visited = []
    for action in actions:
        state, reward, terminated = env.step(KEY, state, jnp.array(action), task)
        assert not terminated
        visited.append((tuple(int(v) for v in state.cell), round(float(reward), 6)))
    return visited


def test_layout_has_3x3_rooms_joined_by_3_cell_corridors_in_the_middle_row():
    picture = [
        "".join("#" if is_floor(jnp.array([x, y]), 3) else "." for x in range(-1, 17)) for y in range(3, -2, -1)
    ]  # rows y = 3 (top) .. -1, columns x = -1 .. 16; '#' = floor
    assert picture == [
        "..................",
        ".###...###...###..",
        ".###############..",
        ".###...###...###..",
        "..................",
    ]
    assert ENV.width == 15 and Rooms(num_rooms=1).width == 3 and Rooms(num_rooms=8).width == 45


def test_moves_into_walls_or_off_the_map_stay_in_place():
    assert _walk(ENV, TASK, [LEFT]) == [((0, 1), -0.1)]  # off the map on the left
    assert _walk(ENV, TASK, [RIGHT], cell=(2, 0)) == [((2, 0), -0.1)]  # into the wall beside the corridor
    assert _walk(ENV, TASK, [UP, DOWN], cell=(4, 1)) == [((4, 1), -0.1), ((4, 1), -0.1)]  # corridor walls
    assert _walk(ENV, TASK, [UP], cell=(1, 2)) == [((1, 2), -0.1)]  # off the top
    assert _walk(ENV, TASK, [DOWN], cell=(1, 0)) == [((1, 0), -0.1)]  # off the bottom
    assert _walk(ENV, TASK, [RIGHT], cell=(14, 1)) == [((14, 1), -0.1)]  # off the right end
    assert _walk(ENV, TASK, [STAY], cell=(7, 1)) == [((7, 1), -0.1)]


def test_the_corridor_leads_from_one_room_to_the_next():
    visited = _walk(ENV, TASK, [RIGHT] * 14)
    assert [cell for cell, _ in visited] == [(x, 1) for x in range(1, 15)]
    assert all(reward == -0.1 for _, reward in visited)  # no goal on the middle row


def test_start_is_the_middle_of_the_left_edge_of_room_1():
    state = ENV.reset(KEY, TASK)
    np.testing.assert_array_equal(state.cell, [0, 1])
    np.testing.assert_array_equal(ENV.observe(state), [0.0, 0.5])
    np.testing.assert_allclose(ENV.observe(RoomsState(jnp.array([14, 2]), jnp.array(0))), [1.0, 1.0])


def test_goals_sit_in_random_corners_of_each_room():
    corners = np.asarray(jax.vmap(ENV.sample_task)(jax.random.split(KEY, 800)).goal_corners)  # int32[800, 3]
    assert corners.shape == (800, 3) and corners.min() >= 0 and corners.max() <= 3
    for room in range(3):
        counts = np.bincount(corners[:, room], minlength=4)
        assert counts.min() > 150  # uniform over the four corners
    cells = np.asarray(goal_cells(TASK.goal_corners))
    np.testing.assert_array_equal(cells, [[0, 2], [8, 0], [14, 2]])
    for corner in range(4):
        x, y = np.asarray(goal_cells(jnp.full(3, corner, jnp.int32)))[1]
        assert x in (6, 8) and y in (0, 2)  # a corner of room 2


def test_goals_pay_in_order_once_and_the_last_one_every_step():
    to_goal_2 = [RIGHT] * 8 + [DOWN]  # ends on (8, 0)
    visited = _walk(ENV, TASK, to_goal_2)
    assert visited[-1] == ((8, 0), -0.1)  # goal 2 before goal 1: nothing
    assert all(reward == -0.1 for _, reward in visited)

    path = [UP]  # goal 1 at (0, 2): +1
    path += [DOWN, UP]  # leave and come back: goal 1 pays only once
    path += [DOWN] + [RIGHT] * 8 + [DOWN]  # goal 2 at (8, 0): +1
    path += [UP] + [RIGHT] * 6 + [UP]  # goal 3 at (14, 2): +1
    path += [STAY, STAY]  # the last goal pays every step
    path += [DOWN, UP]  # ... also after leaving and coming back
    visited = _walk(ENV, TASK, path)
    rewards = [reward for _, reward in visited]
    assert visited[0] == ((0, 2), 1.0)
    assert rewards[1:3] == [-0.1, -0.1]
    assert visited[12] == ((8, 0), 1.0) and rewards[3:12] == [-0.1] * 9
    assert visited[20] == ((14, 2), 1.0) and rewards[13:20] == [-0.1] * 7
    assert rewards[21:] == [1.0, 1.0, -0.1, 1.0]


def test_goal_order_restarts_every_sub_episode():
    meta = MetaEpisodeFn(Rooms(num_rooms=2, sub_episode_length=3))
    task = RoomsTask(goal_corners=jnp.array([0, 0], jnp.int32))  # goal 1 at (0, 0): one step down
    meta_state, _ = meta.reset(KEY, task)
    rewards = []
    for action in [DOWN, STAY, STAY, DOWN, STAY, STAY]:
        meta_state, _, reward, _, _ = meta.step(KEY, meta_state, jnp.array(action))
        rewards.append(round(float(reward), 6))
    assert rewards == [1.0, -0.1, -0.1, 1.0, -0.1, -0.1]


def test_one_room_pays_its_goal_every_step():
    env = Rooms(num_rooms=1)
    visited = _walk(env, RoomsTask(goal_corners=jnp.array([3], jnp.int32)), [RIGHT, RIGHT, DOWN, STAY, STAY])
    assert [reward for _, reward in visited] == [-0.1, -0.1, 1.0, 1.0, 1.0]


def test_gymnasium_face_agrees_with_the_functional_env_step_for_step():
    assert_face_matches_functional(Rooms(num_rooms=2, sub_episode_length=60), 60, lambda rng: rng.integers(0, 5))


@pytest.mark.filterwarnings("ignore:.*Box observation space m:UserWarning")  # observation_space_of is unbounded
def test_gymnasium_checker_passes():
    check_registered_env("mamba_rl/Rooms3-v0")


def test_ids_for_one_to_eight_rooms_and_the_num_rooms_kwarg():
    for n in range(1, 9):
        assert make_functional(f"Rooms-{n}").num_rooms == n
        assert gymnasium.make(f"mamba_rl/Rooms{n}-v0").unwrapped.functional_env.num_rooms == n
    env = Rooms(num_rooms=5)
    assert (env.sub_episode_length, env.num_sub_episodes, env.action_dim, env.discrete) == (100, 2, 5, True)
    with pytest.raises(ValueError, match="num_rooms"):
        Rooms(num_rooms=0)


def test_render_draws_walls_goals_and_agent():
    face = gymnasium.make("mamba_rl/Rooms2-v0", render_mode="rgb_array")
    face.reset(seed=0)
    image = face.render()
    assert image.dtype == np.uint8 and image.shape == (36, 9 * 12, 3)
    colours = {tuple(c) for c in image.reshape(-1, 3)}
    assert {(60, 60, 60), (90, 200, 90), (220, 40, 40), (255, 255, 255)} <= colours


def test_vector_env_runs_whole_meta_episodes():
    vector = make_vector("Rooms-3", num_envs=4, seed=0)
    obs = vector.reset()
    assert obs.shape == (4, 4) and vector.discrete and vector.action_dim == 5

    def check_step(t, previous, batch):
        assert (np.isclose(batch.reward, -0.1) | np.isclose(batch.reward, 1.0)).all()

    run_whole_meta_episode(
        vector,
        obs,
        lambda rng: rng.integers(0, 5, size=4),
        199,
        np.eye(5, dtype=np.float32)[[0, 1, 2, 3]],  # one-hot actions work too
        check_step,
    )


def _forgetful(policy_state, obs):
    """The reference search, forgetting the goals at every sub-episode start (never exploits them)."""
    wipe = policy_state.steps % 100 == 0
    known = jnp.where(wipe, -1, policy_state.known_corners)
    return rooms_reference_policy(policy_state._replace(known_corners=known), obs)


def test_reference_policy_searches_then_remembers_the_goals():
    held_out = held_out_tasks(ENV, 200, seed=12345)
    init = rooms_reference_policy_init(3)
    reference = np.asarray(
        meta_episode_returns(ENV, functools.partial(rooms_reference_policy, num_rooms=3), init, held_out)
    )
    forgetful = np.asarray(meta_episode_returns(ENV, _forgetful, init, held_out))
    always_right = np.asarray(
        meta_episode_returns(ENV, lambda state, obs: (jnp.array(RIGHT), state), init, held_out)
    )
    # Exact bounds for this script on Rooms-3: sub-episode 1 finds the last goal by step 31 at worst (corners
    # 1, 3, 5, 7 steps into a room; 12 steps through rooms 1 and 2 at worst) and sub-episode 2 by step 19
    # (8 steps a room, then 1 or 3): every task returns >= 151.6; the mean is ~160.4 (the paper: ~156-159)
    assert reference.min() >= 151.5
    assert reference.mean() >= 158.0
    assert reference.mean() > forgetful.mean() + 4.0  # remembering is worth ~6.6 (8 steps vs ~10 a room)
    np.testing.assert_allclose(always_right, -20.0, atol=1e-3)  # never on a corner: -0.1 on all 200 steps
