"""Tests for the Rooms belief picture (mamba_rl.viz.rooms_belief): the paths it queries the world model along, the
reward it reads on arrival, and one traced meta-episode of an (untrained) agent drawn to PNG."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mamba_rl.config import make_config
from mamba_rl.dreamer.agent import DreamerAgent
from mamba_rl.dreamer.dists import twohot_bins, twohot_mean
from mamba_rl.dreamer.rssm import LatentState, features
from mamba_rl.envs.families.rooms.env import MOVES, ROOM_SIZE, goal_cells, is_floor, map_width
from mamba_rl.evaluate import Policy
from mamba_rl.run_setup import make_env
from mamba_rl.viz.rooms_belief import (
    STAY,
    default_snapshot_steps,
    draw_policy_belief,
    floor_cells,
    plot_belief,
    predicted_arrival_rewards,
    rooms_env,
    shortest_paths,
    trace_belief,
)

TINY = dict(deter=32, hidden=16, stoch=4, classes=4, units=16, encoder_units=32, encoder_layers=1, bins=31,
            head_layers=1, env_kwargs={"sub_episode_length": 12, "num_sub_episodes": 2})


@pytest.fixture(scope="module")
def policy():
    config = make_config("mamba", "Rooms-2", TINY)
    agent = DreamerAgent(config, obs_dim=4, action_dim=5, discrete=True)  # (x, y) + last reward + time
    return Policy(agent, agent.init_state())


def test_floor_cells_are_the_rooms_and_corridors():
    cells = floor_cells(3)
    assert len(cells) == 3 * 9 + 2 * 3
    assert all(bool(is_floor(jnp.array(c), 3)) for c in cells)
    assert (3, 0) not in cells and (4, 1) in cells  # a corridor runs along the middle row only


def test_shortest_paths_reach_their_cell_in_the_fewest_moves():
    start = (1, 0)
    paths = shortest_paths(2, start)
    assert set(paths) == set(floor_cells(2))
    assert paths[start] == [STAY]
    for target, path in paths.items():
        cell = np.array(start)
        for action in path:
            cell = cell + np.asarray(MOVES[action])
            assert bool(is_floor(jnp.asarray(cell), 2))
        assert tuple(cell) == target
    assert len(paths[(2, 2)]) == 3  # inside a room: the Manhattan distance
    assert len(paths[(6, 2)]) == 1 + 5 + 1  # out through the corridor (middle row), then up: 7 moves


@pytest.mark.slow
def test_the_reward_is_read_at_each_paths_arrival_step(policy):
    agent = policy.agent
    # The reward head starts at zero (every prediction 0): perturb every weight so that the steps differ.
    leaves, tree = jax.tree_util.tree_flatten(policy.state.world_model)
    keys = jax.random.split(jax.random.PRNGKey(0), len(leaves))
    params = jax.tree_util.tree_unflatten(tree, [leaf + 0.3 * jax.random.normal(k, leaf.shape)
                                                 for leaf, k in zip(leaves, keys)])
    rssm_state = agent.world_model(params).rssm.initial_state(())
    deter, stoch = rssm_state.deter, rssm_state.stoch
    actions = jax.nn.one_hot(jnp.array([[2, 1, 0], [3, 0, 0]]), 5)  # [2 paths, L = 3, A]
    lengths = jnp.array([2, 1])
    key = jax.random.PRNGKey(3)
    got = predicted_arrival_rewards(agent, params, deter, stoch, actions, lengths, key, 1)

    world_model, bins = agent.world_model(params), twohot_bins(agent.config.bins)
    state = LatentState(jnp.stack([deter, deter]), jnp.stack([stoch, stoch]))
    per_step = []
    for step, step_key in enumerate(jax.random.split(key, 3)):
        state = world_model.rssm.img_step(state, actions[:, step], step_key)
        per_step.append(twohot_mean(world_model.reward_logits(features(state)), bins))
    expected = jnp.array([per_step[1][0], per_step[0][1]])  # path 0 arrives after 2 steps, path 1 after 1
    np.testing.assert_allclose(np.asarray(got), np.asarray(expected), rtol=1e-5, atol=1e-6)
    assert not np.isclose(float(per_step[1][0]), float(per_step[2][0]))  # the step read does matter


@pytest.mark.slow
def test_a_traced_meta_episode_and_its_picture(policy, tmp_path):
    env = rooms_env(policy.config.env_id, policy.config.env_kwargs)
    assert env is not None and env.num_rooms == 2
    assert rooms_env("PRN") is None
    steps = default_snapshot_steps(12, 2)
    assert steps == [0, 4, 8, 12, 16, 20]
    trace = trace_belief(policy, 2, 12, 2, task_seed=1)
    vector = make_env(policy.config, 1, 0)
    try:  # the task of the meta-episode pictures and of `mamba-rl eval` for that seed: the held-out set's first
        first, second = vector.sample_tasks(2, 1)
    finally:
        vector.close()
    np.testing.assert_array_equal(trace.goals, np.asarray(goal_cells(first.goal_corners)))
    assert not np.array_equal(np.asarray(first.goal_corners), np.asarray(second.goal_corners))  # a check that bites
    horizon = 24
    assert trace.cells.shape == (horizon + 1, 2) and trace.rewards.shape == (horizon,)
    assert trace.maps.shape == (len(steps), ROOM_SIZE, map_width(2))
    floor = np.zeros((ROOM_SIZE, map_width(2)), bool)
    for x, y in floor_cells(2):
        floor[y, x] = True
    assert np.isfinite(trace.maps[:, floor]).all() and np.isnan(trace.maps[:, ~floor]).all()
    for step, reward_map in zip(trace.snapshot_steps, trace.maps):  # the timeline is the map at the own cell
        x, y = trace.cells[step]
        assert trace.own_cell_prediction[step] == pytest.approx(float(reward_map[y, x]))
    moves = np.abs(np.diff(trace.cells, axis=0)).sum(-1)  # one cell per step, or a reset to the start
    restarted = np.diff(trace.sub_episode) == 1
    assert np.all((moves <= 1) | restarted)
    assert np.all(np.isclose(trace.rewards, -0.1) | np.isclose(trace.rewards, 1.0))
    path = plot_belief(trace, tmp_path / "belief.png", "untrained agent")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="snapshot steps"):
        trace_belief(policy, 2, 12, 2, snapshot_steps=[25])


def test_the_belief_picture_says_why_a_model_free_baseline_has_none(tmp_path):
    class BaselineOnRooms:  # what the picture reads first of a trained policy: its config
        config = make_config("rl2", "Rooms-3")

    with pytest.raises(ValueError, match=r"model-free baseline \(rl2\) has none"):
        draw_policy_belief(BaselineOnRooms(), tmp_path / "belief.png")
    assert not (tmp_path / "belief.png").exists()
