"""RL2 end to end: training on PRN, the held-out evaluation (same tasks and protocol as the project's), learning a
bandit that needs memory."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mamba_rl.baselines import RL2, RL2Config, train_rl2
from mamba_rl.baselines.held_out import HeldOutEvaluator
from mamba_rl.baselines.rollout import PolicyObservation, action_features
from mamba_rl.config import Config
from mamba_rl.envs.core import FunctionalEnv
from mamba_rl.envs.families.rooms.env import Rooms
from mamba_rl.evaluate import HELD_OUT_SEED, run_meta_episodes, task_set_hash
from mamba_rl.run_setup import make_env


@pytest.mark.slow
def test_rl2_trains_on_prn_end_to_end_with_finite_metrics():
    rows = []
    result = train_rl2("PRN", total_steps=9_000, seed=0, num_tasks=16, eval_episodes=20, iterations_per_call=1,
                       log_fn=rows.append)
    assert len(result.history) == 2 and result.history[-1]["step"] == 2 * 16 * 300
    for row in result.history:
        for name in ("policy_loss", "value_loss", "entropy", "approx_kl", "grad_norm", "episode_return"):
            assert np.isfinite(row[f"train/{name}"]), (name, row)
        assert row["train/episodes"] == 16  # one whole meta-episode per task per iteration
    assert [e["step"] for e in result.evaluations] == [0, 9_600]
    assert all(np.isfinite(e["eval/return_mean"]) for e in result.evaluations)
    assert len(rows) == len(result.history) + len(result.evaluations)
    # the project's held-out tasks: the same hash as the Dreamer evaluation's
    project_tasks = make_env(Config(env_id="PRN"), 1, 0).sample_tasks(20, HELD_OUT_SEED)
    assert result.evaluations[-1]["task_set_hash"] == task_set_hash(project_tasks)
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(lambda x: bool(jnp.isfinite(x).all()), result.params))


def test_train_agent_stops_on_its_wall_clock_budget_with_a_final_evaluation():
    # the in-memory run loop: max_seconds=0 ends after the first chunk, which the final evaluation then scores
    rows = []
    result = train_rl2("PRN", total_steps=10 * 8 * 300, seed=0, num_tasks=8, eval_episodes=4, iterations_per_call=2,
                       max_seconds=0.0, eval_every_steps=10**9, log_fn=rows.append,
                       config=RL2Config().replace(num_minibatches=4))
    assert [r["step"] for r in result.history] == [2_400, 4_800]
    assert [r["train/updates"] for r in result.history] == [1, 2]
    assert [e["step"] for e in result.evaluations] == [0, 4_800]
    assert [r["step"] for r in rows] == [0, 2_400, 4_800, 4_800]  # as they came: evaluation, iterations, evaluation
    assert all(r["wall_time"] >= 0 and "cpu_time" in r for r in rows)


@pytest.mark.slow
def test_held_out_evaluation_matches_run_meta_episodes_on_rooms():
    """The jitted evaluation scores like `evaluate.run_meta_episodes` stepping the project's vector env."""
    env = Rooms(num_rooms=3)
    agent = RL2(env, RL2Config(num_tasks=8))
    params = agent.init(jax.random.PRNGKey(3)).params
    params = jax.tree_util.tree_map(lambda x: x * 4.0, params)  # a deterministic policy that moves around
    evaluator = HeldOutEvaluator(agent.meta_fn, agent.deterministic_step, agent.initial_carry, episodes=6)
    ours = evaluator(params)

    vector = make_env(Config(env_id="Rooms-3", time_in_obs=False), 6, 0)
    step = jax.jit(agent.deterministic_step)

    def policy_step(carry, obs, is_first):  # run_meta_episodes' interface; Rooms never ends a sub-episode early
        hidden, prev_action, steps = carry
        steps = np.where(is_first, 0, steps)
        prev_action = np.where(is_first[:, None], 0.0, prev_action)
        sub_start = (steps % env.sub_episode_length == 0) & (steps > 0)
        observation = PolicyObservation(jnp.asarray(obs), jnp.asarray(prev_action), jnp.asarray(sub_start),
                                        jnp.asarray(is_first))
        hidden, actions = step(params, hidden, observation)
        features = np.asarray(action_features(actions, env.action_dim, env.discrete))
        return np.asarray(actions), (hidden, features, steps + 1)

    carry = (agent.initial_carry(6), np.zeros((6, env.action_dim), np.float32), np.zeros(6, np.int64))
    theirs = run_meta_episodes(vector, evaluator.tasks, policy_step, carry)
    assert np.ptp(theirs.returns) > 0  # the policies do different things in different tasks
    np.testing.assert_allclose(ours.sub_returns, theirs.sub_returns, atol=1e-4)
    assert ours.task_set_hash == task_set_hash(vector.sample_tasks(6, HELD_OUT_SEED))


class BanditTask(NamedTuple):
    good_arm: jax.Array  # int32[]


class BanditState(NamedTuple):
    pulls: jax.Array  # int32[]


class TwoArmedBandit(FunctionalEnv):
    """One arm pays 1, the other 0; which one is the task. Sub-episodes of one pull, 10 per task: a policy that
    ignores the task expects 5, one that remembers the first pull's outcome 9.5."""

    obs_dim, action_dim, discrete = 1, 2, True
    sub_episode_length, num_sub_episodes = 1, 10

    def sample_task(self, key):
        return BanditTask(jax.random.randint(key, (), 0, 2, jnp.int32))

    def reset(self, key, task):
        return BanditState(jnp.array(0, jnp.int32))

    def step(self, key, state, action, task):
        reward = (jnp.asarray(action, jnp.int32) == task.good_arm).astype(jnp.float32)
        return BanditState(state.pulls + 1), reward, jnp.array(False)

    def observe(self, state):
        return jnp.zeros(1, jnp.float32)


@pytest.mark.slow
def test_rl2_learns_to_remember_the_good_arm():
    config = RL2Config(hidden_dim=32, head_units=(32,)).replace(entropy_coef=0.01, gamma=0.9)
    result = train_rl2(TwoArmedBandit(), total_steps=256 * 10 * 80, seed=0, num_tasks=256, config=config,
                       eval_episodes=200, eval_every_steps=10**9, iterations_per_call=40)
    final = result.evaluations[-1]
    assert final["eval/return_mean"] > 8.0, final  # a task-ignoring policy scores 5 at best on average
    assert final[f"eval/sub{TwoArmedBandit.num_sub_episodes}_mean"] > 0.9  # the last pull is (almost) always the good arm
