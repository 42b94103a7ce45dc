"""The baselines' host path (``baselines/host_path.py``): collection through a vector env for the envs without a
functional form, laid out as the functional rollout; its held-out evaluation; tiny runs on Reacher-1."""

import json

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mamba_rl import cli
from mamba_rl.baselines.host_path import EnvShape, HostRollout, collect_meta_episodes, keyed_policy_step
from mamba_rl.baselines.rl2 import RL2, RL2Config
from mamba_rl.baselines.rollout import RolloutState, collect, first_observation
from mamba_rl.baselines.varibad import first_meta_episode
from mamba_rl.envs.registry import make_functional, make_vector
from mamba_rl.envs.vector import GymnasiumVectorEnv
from mamba_rl.logger import read_metrics

NUM_TASKS = 4


def _gymnasium_vector(env_id: str, kwargs: dict) -> GymnasiumVectorEnv:
    return GymnasiumVectorEnv([lambda: gymnasium.make(env_id, **kwargs)] * NUM_TASKS, seed=0, reward_in_obs=True,
                              time_in_obs=False)


@pytest.mark.parametrize("env_id, kwargs, vector", [
    ("mamba_rl/PRN-v0", {"goal_radius": 2.0, "sub_episode_length": 10}, "functional"),
    ("mamba_rl/PRN-v0", {"goal_radius": 2.0, "sub_episode_length": 10}, "gymnasium"),
    ("mamba_rl/Rooms1-v0", {"sub_episode_length": 10}, "gymnasium"),  # discrete actions
])
def test_the_host_rollout_is_the_functional_rollout(env_id, kwargs, vector):
    """A functional env forced through the host path: from the same key, parameters and tasks, every array of the
    window (policy inputs, actions, log-probs, values, rewards, dones, next views) is the jitted collect's."""
    functional = make_functional(env_id, **kwargs)
    config = RL2Config(num_tasks=NUM_TASKS).replace(num_minibatches=2)
    reference = RL2(functional, config)
    env = make_vector(env_id, NUM_TASKS, 0, reward_in_obs=True, time_in_obs=False, **kwargs) \
        if vector == "functional" else _gymnasium_vector(env_id, kwargs)
    host = RL2(EnvShape(functional.obs_dim, functional.action_dim, functional.discrete,
                        functional.sub_episode_length, functional.num_sub_episodes), config)
    params = reference.init(jax.random.PRNGKey(1)).params
    tasks = env.sample_tasks(NUM_TASKS, seed=7)
    key = jax.random.PRNGKey(2)
    carry = host.initial_carry(NUM_TASKS)

    _, got, got_last, got_episodes = collect_meta_episodes(env, jax.jit(keyed_policy_step(host.policy_step)), params,
                                                           HostRollout(key), carry, tasks=tasks)
    stacked = jax.tree_util.tree_map(lambda *leaves: jnp.asarray(np.stack(leaves)), *tasks)
    meta_state, obs = jax.vmap(reference.meta_fn.reset)(jax.random.split(jax.random.PRNGKey(3), NUM_TASKS), stacked)
    start = RolloutState(meta_state, first_observation(obs, functional.action_dim), carry,
                         jnp.zeros(NUM_TASKS, jnp.float32), key)
    _, want, _, want_episodes = collect(reference.meta_fn, reference.policy_step, params, start,
                                        reference.meta_fn.meta_episode_length)
    env.close()

    names = ["obs", "prev_action", "sub_episode_start", "task_start", "actions", "log_probs", "values", "rewards",
             "dones", "next_obs", "next_prev_action", "next_sub_episode_start", "next_task_start"]
    for name, a, b in zip(names, jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        b = np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, name
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=name)
    assert got.dones[-1].all() and not got.dones[:-1].any()  # one whole meta-episode per task
    starts = [k * functional.sub_episode_length for k in range(1, functional.num_sub_episodes)]
    assert np.flatnonzero(got.observations.sub_episode_start[:, 0]).tolist() == starts
    assert np.abs(got.rewards).sum() > 0 or functional.discrete
    assert float(got_episodes.count) == float(want_episodes.count) == NUM_TASKS
    np.testing.assert_allclose(got_episodes.return_sum, want_episodes.return_sum, rtol=1e-5)
    assert got_last.shape == (NUM_TASKS,)


class _Stumbler(gymnasium.Env):
    """Every sub-episode terminates after 3 of its 5 steps, so a meta-episode (K = 2) is 6 steps of H = 10."""

    observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
    sub_episode_length, num_sub_episodes = 5, 2

    def sample_task(self, rng):
        return np.float32(rng.uniform())

    def set_task(self, task):
        self.task = task

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.array([self.t], np.float32), 1.0, self.t >= 3, False, {}


def _counting_step(params, carry, observation, key):
    """A policy whose recurrent state counts the steps since its last reset (a task start), reported as its value."""
    del params, key
    carry = jnp.where(observation.task_start, 0, carry + 1)  # int32[N]
    action = jnp.zeros((carry.shape[0], 1), jnp.float32)
    return carry, action, action, jnp.zeros(carry.shape[0]), carry.astype(jnp.float32)


def test_the_recurrent_state_runs_across_sub_episodes_and_restarts_with_each_task():
    env = GymnasiumVectorEnv([_Stumbler] * 2, seed=0, reward_in_obs=True, time_in_obs=False)
    step_fn = jax.jit(keyed_policy_step(_counting_step))
    carry = jnp.full(2, 100, jnp.int32)  # whatever came before: reset at the window's first (task-start) step
    _, window, last_value, episodes = collect_meta_episodes(env, step_fn, None, HostRollout(jax.random.PRNGKey(0)),
                                                            carry)
    first = window.observations
    # rows 0..5: the first meta-episode (sub-episodes of 3 steps); the call that resets the env fills no row; rows
    # 6..9: a new task, cut at the window's end
    np.testing.assert_array_equal(window.values[:, 0], [0, 1, 2, 3, 4, 5, 0, 1, 2, 3])  # kept at row 3, reset at 6
    assert np.flatnonzero(first.task_start[:, 0]).tolist() == [0, 6]
    assert np.flatnonzero(first.sub_episode_start[:, 0]).tolist() == [3, 9]
    assert np.flatnonzero(window.dones[:, 0]).tolist() == [5]  # the cut meta-episode is no done: bootstrapped
    assert last_value.tolist() == [4.0, 4.0]  # the critic at the observation after row 9
    assert not first.prev_action[first.task_start].any() and (window.rewards == 1.0).all()
    assert float(episodes.count) == 2 and float(episodes.return_sum) == 12.0
    assert np.asarray(first_meta_episode(window))[0].tolist() == [True] * 6 + [False] * 4  # VariBAD's decodable
    env.close()


def test_the_host_evaluation_scores_what_the_jitted_evaluation_scores():
    """On PRN forced through the host loop: the same held-out tasks (hash) and returns as the functional path."""
    from mamba_rl.baselines.held_out import HeldOutEvaluator, HostHeldOutEvaluator

    kwargs = {"goal_radius": 2.0, "sub_episode_length": 10}
    functional = make_functional("PRN", **kwargs)
    config = RL2Config(num_tasks=NUM_TASKS).replace(num_minibatches=2)
    agent = RL2(functional, config)
    params = agent.init(jax.random.PRNGKey(3)).params
    leaves, tree = jax.tree_util.tree_flatten(params)  # weights of scale ~0.5: a policy that moves
    keys = jax.random.split(jax.random.PRNGKey(4), len(leaves))
    params = tree.unflatten([0.5 * jax.random.normal(k, x.shape) for k, x in zip(keys, leaves)])
    want = HeldOutEvaluator(agent.meta_fn, agent.deterministic_step, agent.initial_carry, 6)(params)
    evaluator = HostHeldOutEvaluator(lambda n, seed: make_vector("PRN", n, seed, reward_in_obs=True, time_in_obs=False,
                                                                 **kwargs),
                                     agent.deterministic_step, agent.initial_carry, 6)
    got = evaluator(params)
    evaluator.close()
    assert got.task_set_hash == want.task_set_hash
    assert np.abs(want.sub_returns).min() > 0.1
    np.testing.assert_allclose(got.sub_returns, want.sub_returns, rtol=1e-4, atol=1e-4)


def test_the_host_path_defaults_apply_to_the_envs_without_a_functional_form():
    from mamba_rl.baselines.run import baseline_config
    from mamba_rl.config import make_config

    rl2 = baseline_config(make_config("rl2", "Reacher-1"))
    assert (rl2.num_tasks, rl2.ppo.num_minibatches) == (16, 8)
    humanoid = baseline_config(make_config("varibad", "HumanoidDir"))
    assert (humanoid.num_tasks, humanoid.belief.buffer_size) == (16, 200)
    assert baseline_config(make_config("hyperx", "Reacher-2")).belief.buffer_size == 1000
    assert baseline_config(make_config("rl2", "PRN")).num_tasks == 256  # the compiled path keeps its own
    assert baseline_config(make_config("rl2", "Reacher-1", {"baseline": {"num_tasks": 8}})).num_tasks == 8


REACHER = ["--env", "Reacher-1", "--set", "env_kwargs.sub_episode_length=20", "--set", "baseline.num_tasks=2",
           "--set", "baseline.num_minibatches=2", "--set", "eval_tasks=3", "--set", "eval_every=120",
           "--set", "checkpoint_every=120", "--set", "log_every=1", "--no-progress"]  # 2 tasks x H = 60 steps


def _check_run(run, steps: list[int], agent: str) -> list[dict]:
    from mamba_rl.checkpoint import Checkpointer

    config = json.loads((run / "config.json").read_text())
    assert config["agent"] == agent
    rows = read_metrics(run)
    train_rows = [r for r in rows if "train/episode_return" in r]
    assert [r["step"] for r in train_rows] == steps
    assert all(np.isfinite(v) for r in train_rows for k, v in r.items() if k.startswith("train/"))
    assert all(r["train/episodes"] == 2 for r in train_rows)  # one whole meta-episode per env and iteration
    assert [r["step"] for r in rows if "eval/return_mean" in r] == [0, *steps]
    final = json.loads((run / "eval_final.json").read_text())
    assert final["env_steps"] == steps[-1] and final["episodes"] == 3
    with Checkpointer(run / "checkpoints") as checkpointer:
        assert checkpointer.latest_step("latest") == steps[-1]
    return train_rows


@pytest.mark.slow
def test_rl2_on_reacher_trains_checkpoints_resumes_and_evaluates(tmp_path, capsys):
    run = tmp_path / "rl2"
    assert cli.main(["train", "--preset", "rl2", "--steps", "240", "--logdir", str(run), *REACHER]) == 0
    _check_run(run, [120, 240], "rl2")
    from mamba_rl.checkpoint import Checkpointer
    from mamba_rl.baselines.run import build_baseline
    from mamba_rl.run_setup import read_run_config

    with Checkpointer(run / "checkpoints") as checkpointer:
        agent = build_baseline(read_run_config(run))
        _, meta = checkpointer.restore("latest", agent.init(jax.random.PRNGKey(0)))
    assert meta["env_rng"]["resets"] == 2 * 2  # two iterations, each resetting the 2 envs into new tasks
    assert cli.main(["train", "--logdir", str(run), "--resume", "--steps", "360", "--no-progress"]) == 0
    _check_run(run, [120, 240, 360], "rl2")
    capsys.readouterr()
    assert cli.main(["eval", str(run), "--checkpoint", "latest", "--episodes", "3"]) == 0
    final = json.loads((run / "eval_final.json").read_text())
    written = json.loads((run / "eval_latest.json").read_text())
    assert written["task_set_hash"] == final["task_set_hash"]  # the same held-out tasks
    assert written["return_mean"] == pytest.approx(final["return_mean"], abs=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["varibad", "hyperx"])
def test_varibad_and_hyperx_on_reacher_train(tmp_path, preset):
    """(resuming a host-path run is the RL2 test's: the same code for every agent)"""
    run = tmp_path / preset
    small = ["--set", "baseline.buffer_size=8", "--set", "baseline.batch_tasks=2"]
    assert cli.main(["train", "--preset", preset, "--steps", "240", "--logdir", str(run), *REACHER, *small]) == 0
    train_rows = _check_run(run, [120, 240], preset)
    assert all(r["train/vae_loss"] > 0 for r in train_rows)
    if preset == "hyperx":  # the bonuses on the host path's windows, annealed over the budget
        assert [r["train/bonus_weight"] for r in train_rows] == [1.0, 0.5]
        assert all(r["train/rnd_bonus"] > 0 and r["train/vae_bonus"] > 0 for r in train_rows)
