"""Evaluation on held-out task sets: total and per-sub-episode returns; a trained MAMBA / Dreamer agent as a policy."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.config import Config
from mamba_rl.dreamer.agent import DreamerAgent, PolicyCarry, TrainState
from mamba_rl.envs.observations import IMAGE_KEY, VECTOR_KEY, Observation, vector_part
from mamba_rl.envs.vector import VectorMetaEnv
from mamba_rl.run_setup import make_env

HELD_OUT_SEED = 1_000_003  # fixed across runs so that every run is scored on the same tasks
EVAL_BATCH = 100  # meta-episodes evaluated side by side


def task_set_hash(tasks: Sequence[Any]) -> str:
    """A content hash of a task set: the first 16 hex digits of a SHA-256 over the tasks in order, each task's
    pytree leaves in JAX's flattening order as (key path, dtype, shape, little-endian bytes). The same tasks give
    the same hash on any machine; another seed, count, order or task value gives another."""
    digest = hashlib.sha256()
    for task in tasks:
        digest.update(b"task;")
        for path, leaf in jax.tree_util.tree_flatten_with_path(task)[0]:
            array = np.asarray(leaf)
            if array.dtype == object:  # a task leaf numpy cannot hold as numbers: its repr stands in
                data = repr(leaf).encode()
            else:
                array = np.ascontiguousarray(array, dtype=array.dtype.newbyteorder("<"))
                data = array.tobytes()
            digest.update(f"{jax.tree_util.keystr(path)};{array.dtype.str};{array.shape};{len(data)};".encode())
            digest.update(data)
    return digest.hexdigest()[:16]


@dataclass
class EvalResult:
    returns: np.ndarray  # [n] total return of each meta-episode
    sub_returns: np.ndarray  # [n, K] return of each sub-episode
    task_set_hash: str | None = None  # `task_set_hash` of the tasks evaluated, in order

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"episodes": int(len(self.returns)), "return_mean": float(self.returns.mean()),
                               "return_std": float(self.returns.std())}
        for k in range(self.sub_returns.shape[1]):
            out[f"sub{k + 1}_mean"] = float(self.sub_returns[:, k].mean())
            out[f"sub{k + 1}_std"] = float(self.sub_returns[:, k].std())
        if self.task_set_hash is not None:
            out["task_set_hash"] = self.task_set_hash
        return out

    def record(self) -> dict[str, Any]:
        """The summary as lists, with every meta-episode's total and per-sub-episode returns (JSON types)."""
        return {"return_mean": float(self.returns.mean()), "return_std": float(self.returns.std()),
                "sub_means": self.sub_returns.mean(0).tolist(),  # [K]
                "sub_stds": self.sub_returns.std(0).tolist(),  # [K]
                "returns": self.returns.tolist(),  # [n]
                "sub_returns": self.sub_returns.tolist()}  # [n][K]


class SubEpisodeTally:
    """The rewards of one meta-episode per env, summed by the sub-episode they were earned in: `add(step)` after
    each env step (a reset's step and an env past its meta-episode's last step add nothing)."""

    def __init__(self, num_envs: int, num_sub_episodes: int):
        self.sub = np.zeros(num_envs, np.int64)  # [N] sub-episode of the next reward
        self.done = np.zeros(num_envs, bool)  # [N] meta-episode over
        self.sub_returns = np.zeros((num_envs, num_sub_episodes))  # [N, K]

    def add(self, step) -> None:
        live = ~self.done & ~step.is_first
        np.add.at(self.sub_returns, (np.flatnonzero(live), self.sub[live]), step.reward[live])
        self.done |= step.is_last
        self.sub = np.where(live, step.sub_episode, self.sub)


def padded_tasks(tasks: list, num_envs: int) -> list:
    """`tasks` repeated to fill `num_envs` envs (the last round of an evaluation is short)."""
    return [tasks[i % len(tasks)] for i in range(num_envs)]


class NonFiniteEnvironmentOutput(ValueError):
    """The environment returned a NaN or infinite reward or observation during an evaluation."""

    def __init__(self, problem: tuple[str, str], env_id: str | None = None):
        self.problem = problem
        source = "the environment" if env_id is None else f"the environment {env_id}"
        super().__init__(f"{source} returned a non-finite {problem[0]} during an evaluation ({problem[1]}); check "
                         f"the environment's step()")


def non_finite_output(step) -> tuple[str, str] | None:
    """('reward', 'env 1: [inf]') / ('observation', 'env 0: [nan, ...]') where a step holds NaN or inf, else None."""
    for name, values in (("reward", step.reward), ("observation", vector_part(step.obs))):
        values = np.asarray(values, np.float64).reshape(len(step.reward), -1)  # [N, ...]
        bad = ~np.isfinite(values).all(-1)
        if bad.any():
            return name, f"env {', '.join(map(str, np.flatnonzero(bad)[:4]))}: {values[bad][0][:6].tolist()}"
    return None


def run_meta_episodes(env: VectorMetaEnv, tasks: list, policy_step: Callable, carry: Any,
                      on_step: Callable[[], None] | None = None) -> EvalResult:
    """Run one meta-episode per task (len(tasks) <= env.num_envs) and record rewards by sub-episode.

    policy_step(carry, obs [N, D], is_first [N]) -> (actions, carry); on_step() is called after every env step.
    """
    n = len(tasks)
    obs = env.reset(tasks=padded_tasks(tasks, env.num_envs))
    is_first = np.ones(env.num_envs, bool)
    tally = SubEpisodeTally(env.num_envs, env.num_sub_episodes)
    while not tally.done[:n].all():
        actions, carry = policy_step(carry, obs, is_first)
        step = env.step(actions)
        problem = non_finite_output(step)
        if problem is not None:  # before the policy sees it (it would come back as NaN actions)
            raise NonFiniteEnvironmentOutput(problem)
        tally.add(step)
        obs, is_first = step.obs, step.is_first
        if on_step is not None:
            on_step()
    return EvalResult(tally.sub_returns[:n].sum(-1), tally.sub_returns[:n])


class Policy:
    """A trained agent with its recurrent state: `act(obs, is_first) -> actions` for N environments."""

    def __init__(self, agent: DreamerAgent, state: TrainState, seed: int = 0, explore: bool = False):
        self.agent, self.state, self.explore = agent, state, explore
        self.key = jax.random.PRNGKey(seed)
        self.carry: PolicyCarry | None = None

    @property
    def config(self) -> Config:
        return self.agent.config

    def reset(self, num_envs: int) -> None:
        self.carry = self.agent.init_carry(num_envs)

    def act_with_carry(self, carry: PolicyCarry, obs: np.ndarray, is_first: np.ndarray):
        """`act` with the recurrent state passed in and returned (for `run_meta_episodes`): (env actions, carry)."""
        self.key, key = jax.random.split(self.key)
        actions, carry = self.agent.act(self.state.world_model, self.state.actor, carry,
                                        jax.tree_util.tree_map(jnp.asarray, obs), jnp.asarray(is_first), key,
                                        explore=self.explore)
        return self.agent.env_actions(actions), carry

    def act(self, obs: Observation, is_first: np.ndarray) -> np.ndarray:
        """obs f32[N, D] (augmented as the env gives it; image envs: the {"vector", "image"} dict), is_first
        bool[N] -> actions."""
        obs = self._checked(obs)
        num_envs = vector_part(obs).shape[0]
        if self.carry is None or self.carry.deter.shape[0] != num_envs:
            self.reset(num_envs)
        actions, self.carry = self.act_with_carry(self.carry, obs, np.asarray(is_first, bool))
        return actions

    def _checked(self, obs: Observation) -> Observation:
        image_shape = self.agent.image_shape
        if image_shape is not None:
            if not isinstance(obs, dict) or set(obs) != {VECTOR_KEY, IMAGE_KEY}:
                shape = ", ".join(map(str, image_shape))
                raise ValueError(f"this agent was trained on an image env: pass {{'{VECTOR_KEY}': f32[N, "
                                 f"{self.agent.obs_dim}], '{IMAGE_KEY}': uint8[N, {shape}]}}")
            vector, image = np.asarray(obs[VECTOR_KEY], np.float32), np.asarray(obs[IMAGE_KEY])
            if image.ndim != 4 or image.shape[1:] != image_shape or image.shape[0] != vector.shape[0]:
                raise ValueError(f"expected images of shape (N, {', '.join(map(str, image_shape))}), got {image.shape}")
        else:
            vector = np.asarray(obs, np.float32)
        if vector.ndim != 2 or vector.shape[1] != self.agent.obs_dim:
            raise ValueError(f"expected observations of shape (N, {self.agent.obs_dim}), got {vector.shape}")
        return vector if image_shape is None else {VECTOR_KEY: vector, IMAGE_KEY: image.astype(np.uint8, copy=False)}


def evaluate_policy(policy: Policy, episodes: int = 1000, seed: int = HELD_OUT_SEED, batch: int = EVAL_BATCH,
                    on_progress: Callable[[int, int], None] | None = None) -> EvalResult:
    """Mean behaviour over `episodes` held-out tasks drawn from `seed` (the same seed, the same tasks); the result
    carries the tasks' `task_set_hash`, so that two evaluations can be checked to have scored the same tasks.
    on_progress(steps_done, steps_total) follows the env steps (`episodes / batch` rounds of at most H steps)."""
    if hasattr(policy, "held_out_evaluation"):  # a model-free baseline: all tasks in one jitted rollout
        result = policy.held_out_evaluation(episodes, seed)
        if on_progress is not None:
            on_progress(1, 1)
        return result
    config = policy.config
    num_envs = min(batch, episodes)
    env = make_env(config, num_envs, seed)
    tasks = env.sample_tasks(episodes, seed)
    rounds = -(-episodes // num_envs)
    total, done = rounds * env.meta_episode_length, 0

    def step_done() -> None:
        nonlocal done
        done += 1
        on_progress(done, total)

    results = []
    for round_index, start in enumerate(range(0, episodes, num_envs)):
        chunk = tasks[start:start + num_envs]
        try:
            results.append(run_meta_episodes(env, chunk, policy.act_with_carry, policy.agent.init_carry(num_envs),
                                             on_step=None if on_progress is None else step_done))
        except NonFiniteEnvironmentOutput as error:
            env.close()
            raise NonFiniteEnvironmentOutput(error.problem, config.env_id) from None
        if on_progress is not None:  # a round can end early (terminations): the next starts at its share
            done = (round_index + 1) * env.meta_episode_length
            on_progress(done, total)
    env.close()
    return EvalResult(np.concatenate([r.returns for r in results]),
                      np.concatenate([r.sub_returns for r in results]), task_set_hash(tasks))


__all__ = ["EvalResult", "Policy", "SubEpisodeTally", "evaluate_policy",
           "run_meta_episodes", "task_set_hash", "HELD_OUT_SEED"]
