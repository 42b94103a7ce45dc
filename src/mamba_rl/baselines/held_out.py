"""Held-out evaluation of a recurrent baseline on the project's fixed task set, in one jitted rollout.

The tasks are the ones every mamba-rl evaluation scores (``evaluate.HELD_OUT_SEED``, drawn by the functional vector
env's ``sample_tasks``, so they match ``run_setup.make_env(...).sample_tasks``); the result is an
``evaluate.EvalResult`` carrying their ``task_set_hash``. Each task runs one meta-episode with the policy's
deterministic action; a reward counts towards the sub-episode it was earned in, as in ``run_meta_episodes``.

An env without a functional form is scored by ``HostHeldOutEvaluator`` on the tasks and in the rounds of
``evaluate.evaluate_policy`` (its env's ``sample_tasks``, batches of ``EVAL_BATCH`` envs), stepped on the host with
the policy's deterministic step jitted and its inputs built as the host training path builds them.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.baselines.host_path import action_inputs, first_view, view_after
from mamba_rl.baselines.rollout import PolicyObservation, advance, first_observation
from mamba_rl.envs.meta import MetaEpisodeFn
from mamba_rl.envs.vector import FunctionalVectorEnv, VectorMetaEnv
from mamba_rl.evaluate import EVAL_BATCH, HELD_OUT_SEED, EvalResult, SubEpisodeTally, padded_tasks, task_set_hash

# deterministic_step(params, carry [N, ...], observation [N]) -> (carry, env action [N, ...])
DeterministicStep = Callable[[Any, Any, PolicyObservation], tuple[Any, jax.Array]]


def held_out_tasks(meta_fn: MetaEpisodeFn, episodes: int, seed: int = HELD_OUT_SEED) -> list:
    """The held-out tasks of ``meta_fn``'s env, as ``evaluate_policy`` draws them."""
    return FunctionalVectorEnv(meta_fn, num_envs=1, seed=0).sample_tasks(episodes, seed)


def run_deterministic(meta_fn: MetaEpisodeFn, deterministic_step: DeterministicStep, params: Any,
                      initial_carry: Any, tasks: Any, key: jax.Array) -> jax.Array:
    """One meta-episode in each stacked task (leaves [n, ...]): the returns of each sub-episode, f32[n, K]."""
    num_tasks = jax.tree_util.tree_leaves(tasks)[0].shape[0]
    num_sub = meta_fn.num_sub_episodes
    reset_key, key = jax.random.split(key)
    meta_state, obs = jax.vmap(meta_fn.reset)(jax.random.split(reset_key, num_tasks), tasks)
    start = (meta_state, first_observation(obs, meta_fn.env.action_dim), initial_carry, jnp.ones(num_tasks, bool),
             jnp.zeros((num_tasks, num_sub), jnp.float32), key)

    def step(loop, _):
        meta_state, observation, carry, running, sub_returns, key = loop
        key, env_key = jax.random.split(key)
        carry, to_env = deterministic_step(params, carry, observation)
        moved, view = advance(meta_fn, env_key, meta_state, to_env)
        earned = jnp.where(running, moved.reward, 0.0)[:, None]  # [n, 1]
        sub_returns = sub_returns + earned * jax.nn.one_hot(meta_state.sub_episode, num_sub)  # [n, K]
        return (moved.meta_state, view, carry, running & ~moved.is_last, sub_returns, key), None

    loop, _ = jax.lax.scan(step, start, None, length=meta_fn.meta_episode_length)
    return loop[4]


class HeldOutEvaluator:
    """``evaluator(params) -> EvalResult`` on ``episodes`` fixed held-out tasks (compiled once)."""

    def __init__(self, meta_fn: MetaEpisodeFn, deterministic_step: DeterministicStep,
                 initial_carry: Callable[[int], Any], episodes: int = 100, seed: int = HELD_OUT_SEED):
        self.tasks = held_out_tasks(meta_fn, episodes, seed)
        self.task_set_hash = task_set_hash(self.tasks)
        self._stacked = jax.tree_util.tree_map(lambda *leaves: jnp.asarray(np.stack(leaves)), *self.tasks)
        self._carry = initial_carry(episodes)
        self._run = jax.jit(lambda params, carry, tasks, key: run_deterministic(
            meta_fn, deterministic_step, params, carry, tasks, key))

    def __call__(self, params: Any) -> EvalResult:
        sub_returns = np.asarray(self._run(params, self._carry, self._stacked, jax.random.PRNGKey(0)), np.float64)
        return EvalResult(sub_returns.sum(-1), sub_returns, self.task_set_hash)

    def close(self) -> None:
        """Nothing to release (``HostHeldOutEvaluator``'s interface)."""


def run_host_meta_episodes(env: VectorMetaEnv, tasks: list, step_fn: Callable, params: Any,
                           initial_carry: Any) -> np.ndarray:
    """One meta-episode per task (len(tasks) <= env.num_envs) with the jitted ``deterministic_step`` ``step_fn``:
    the returns of each sub-episode, f64[len(tasks), K] (``evaluate.run_meta_episodes``'s bookkeeping)."""
    n = len(tasks)
    view = first_view(env.reset(tasks=padded_tasks(tasks, env.num_envs)), env.action_dim)
    carry = initial_carry
    tally = SubEpisodeTally(env.num_envs, env.num_sub_episodes)
    while not tally.done[:n].all():
        carry, to_env = step_fn(params, carry, view)
        to_env = np.asarray(to_env)
        step = env.step(to_env)
        sub = tally.sub.astype(np.int32)  # [N] the sub-episode the step was taken in
        tally.add(step)
        view = view_after(step, action_inputs(to_env, env.action_dim, env.discrete), sub)
    return tally.sub_returns[:n]


class HostHeldOutEvaluator:
    """``evaluator(params) -> EvalResult`` on ``episodes`` fixed held-out tasks of an env without a functional form;
    ``make_env(num_envs, seed)`` builds its vector env (made on the first call and kept)."""

    def __init__(self, make_env: Callable[[int, int], VectorMetaEnv], deterministic_step: DeterministicStep,
                 initial_carry: Callable[[int], Any], episodes: int = 100, seed: int = HELD_OUT_SEED):
        self._make_env, self.episodes, self.seed = make_env, episodes, seed
        self.num_envs = min(EVAL_BATCH, episodes)
        self._carry = initial_carry(self.num_envs)
        self._step = jax.jit(deterministic_step)
        self._env: VectorMetaEnv | None = None
        self.tasks: list | None = None

    def __call__(self, params: Any) -> EvalResult:
        if self._env is None:
            self._env = self._make_env(self.num_envs, self.seed)
            self.tasks = self._env.sample_tasks(self.episodes, self.seed)
        rounds = [run_host_meta_episodes(self._env, self.tasks[start:start + self.num_envs], self._step, params,
                                         self._carry) for start in range(0, self.episodes, self.num_envs)]
        sub_returns = np.concatenate(rounds)
        return EvalResult(sub_returns.sum(-1), sub_returns, task_set_hash(self.tasks))

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None
