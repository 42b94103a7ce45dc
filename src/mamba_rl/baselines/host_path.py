"""Collection through a ``VectorMetaEnv`` for the envs without a functional form (the physics ones, user envs).

Each iteration runs whole meta-episodes: the N envs are reset into new tasks from their own task stream, then a
Python loop steps them, one jitted policy step per env step, until every env has filled its H rows of a
``rollout.Trajectory``: the arrays the functional ``collect`` gives the update, laid out as it lays them out, with
the policy inputs it builds (the previous action the env received, 0 at a task start; the sub-episode-start flag;
``task_start`` on a meta-episode's first observation, where the policy resets its recurrent state, and only
there). The agent's jitted ``learn`` then updates from them as after a functional window.

With an env that never ends a sub-episode early, each env's rows hold exactly its one meta-episode, as on the
functional path. One whose meta-episode ends before H steps starts a new one in a new task (the vector env's
auto-reset: the call that resets it is no transition and fills no row); the window cuts that one at row H and
bootstraps it from the critic, and the next iteration's reset drops its remainder. No meta-episode runs across
iterations, so a checkpoint holds no env state but the vector env's ``rng_state``.

The policy's key is split per step as the functional ``collect`` splits it: from the same key, parameters and
tasks both paths take the same actions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple, Sequence

import jax
import numpy as np

from mamba_rl.baselines.rollout import EpisodeStats, PolicyObservation, PolicyStep, Trajectory
from mamba_rl.envs.vector import StepBatch, VectorMetaEnv


class HostRollout(NamedTuple):
    """The host path's rollout state in an agent's state (where the functional path has a ``RolloutState``)."""

    key: jax.Array  # the policy's sampling key, carried across iterations and checkpoints


@dataclass(frozen=True)
class EnvShape:
    """An env without a functional form as the agents read it (their ``env``; ``MetaEpisodeFn`` takes it too)."""

    obs_dim: int  # the inner observation's size
    action_dim: int  # continuous: the action's size; discrete: the number of actions
    discrete: bool
    sub_episode_length: int  # T
    num_sub_episodes: int  # K

    @classmethod
    def of(cls, env: VectorMetaEnv) -> "EnvShape":
        """The shape of a vector env made without the reward and time features (its obs_dim is the inner one)."""
        return cls(env.obs_dim, env.action_dim, env.discrete, env.sub_episode_length, env.num_sub_episodes)


def keyed_policy_step(policy_step: PolicyStep):
    """``policy_step`` drawing its key as ``rollout.collect`` does: (params, carry, observation, key) ->
    (carry, action, env action, log_prob, value, next key)."""

    def step(params, carry, observation, key):
        key, act_key, _, _ = jax.random.split(key, 4)
        return (*policy_step(params, carry, observation, act_key), key)

    return step


def action_inputs(env_action: np.ndarray, action_dim: int, discrete: bool) -> np.ndarray:
    """``rollout.action_features`` on the host: f32[N, A] (one-hot for a discrete env)."""
    if discrete:
        return np.eye(action_dim, dtype=np.float32)[np.asarray(env_action)]
    return np.asarray(env_action, np.float32)


def first_view(obs: np.ndarray, action_dim: int) -> PolicyObservation:
    """The policy's view of the first observations f32[N, D] of new meta-episodes (``rollout.first_observation``)."""
    n = obs.shape[0]
    return PolicyObservation(np.asarray(obs, np.float32), np.zeros((n, action_dim), np.float32), np.zeros(n, bool),
                             np.ones(n, bool))


def view_after(step: StepBatch, sent: np.ndarray, sub_episode: np.ndarray) -> PolicyObservation:
    """What the policy sees after ``step``, given the action features f32[N, A] the envs received and the
    sub-episode int[N] each was in before it; an env the step reset (``is_first``) shows its first observation."""
    first = np.asarray(step.is_first, bool)
    prev_action = np.where(first[:, None], np.float32(0.0), sent).astype(np.float32)
    sub_episode_start = ~first & (step.sub_episode != sub_episode)
    return PolicyObservation(np.asarray(step.obs, np.float32), prev_action, sub_episode_start, first)


def _empty_window(horizon: int, n: int, obs_dim: int, action_dim: int, discrete: bool) -> Trajectory:
    def view():
        return PolicyObservation(np.zeros((horizon, n, obs_dim), np.float32),
                                 np.zeros((horizon, n, action_dim), np.float32), np.zeros((horizon, n), bool),
                                 np.zeros((horizon, n), bool))

    actions = np.zeros((horizon, n), np.int32) if discrete else np.zeros((horizon, n, action_dim), np.float32)
    return Trajectory(view(), actions, np.zeros((horizon, n), np.float32), np.zeros((horizon, n), np.float32),
                      np.zeros((horizon, n), np.float32), np.zeros((horizon, n), bool), view())


def _write(window: Any, rows: np.ndarray, envs: np.ndarray, values: Any) -> None:
    """window[row_i, env_i] = values[env_i] for each (row_i, env_i), leaf by leaf."""
    for leaf, value in zip(jax.tree_util.tree_leaves(window), jax.tree_util.tree_leaves(values)):
        leaf[rows, envs] = np.asarray(value)[envs]


def collect_meta_episodes(env: VectorMetaEnv, step_fn, params: Any, rollout: HostRollout, initial_carry: Any,
                          tasks: Sequence[Any] | None = None) -> tuple[HostRollout, Trajectory, np.ndarray,
                                                                      EpisodeStats]:
    """Whole meta-episodes of the N envs (reset into ``tasks``, else into the env's own next tasks): (rollout,
    trajectory [H, N] as numpy, bootstrap value f32[N], finished-episode stats); ``step_fn`` is a jitted
    ``keyed_policy_step``, ``initial_carry`` the policy's state [N, ...] before a task start."""
    n, horizon, action_dim = env.num_envs, env.meta_episode_length, env.action_dim
    window = _empty_window(horizon, n, env.obs_dim, action_dim, env.discrete)
    view = first_view(env.reset(tasks=tasks), action_dim)
    sub_episode = np.zeros(n, np.int32)
    rows = np.zeros(n, np.int64)  # rows filled per env
    bootstrapped = np.zeros(n, bool)
    last_value = np.zeros(n, np.float32)
    running_return = np.zeros(n, np.float32)
    return_sum, count = np.float32(0.0), 0
    carry, key = initial_carry, rollout.key
    while True:
        carry, action, to_env, log_prob, value, key = step_fn(params, carry, view, key)
        action, to_env, log_prob, value = (np.asarray(x) for x in (action, to_env, log_prob, value))
        full = rows >= horizon
        newly_full = full & ~bootstrapped
        last_value[newly_full] = value[newly_full]  # the critic at the observation after the env's last row
        bootstrapped |= full
        if bootstrapped.all():
            break
        step = env.step(to_env)
        after = view_after(step, action_inputs(to_env, action_dim, env.discrete), sub_episode)
        recording = np.flatnonzero(~full & ~step.is_first)  # an env the call reset took no action
        at = rows[recording]
        _write(window, at, recording, Trajectory(view, action, log_prob, value, step.reward, step.is_last, after))
        running_return[recording] += step.reward[recording]
        ended = recording[step.is_last[recording]]
        return_sum += running_return[ended].sum()
        count += len(ended)
        running_return[ended] = 0.0
        rows[recording] += 1
        sub_episode = np.asarray(step.sub_episode, np.int32)
        view = after
    stats = EpisodeStats(np.float32(return_sum), np.float32(count))
    return HostRollout(key), window, last_value, stats


class HostIterations:
    """``train_iterations`` for an agent over an env without a functional form: each iteration collects whole
    meta-episodes of ``env`` (the agent's ``num_tasks`` envs) on the host, then runs the agent's jitted ``learn``."""

    def __init__(self, agent: Any, env: VectorMetaEnv):
        if env.num_envs != agent.config.num_tasks:
            raise ValueError(f"the vector env has {env.num_envs} envs, the agent's num_tasks is "
                             f"{agent.config.num_tasks}")
        if agent.rollout_steps != env.meta_episode_length:
            raise ValueError(f"rollout_steps={agent.rollout_steps}: an env without a functional form is collected "
                             f"in whole meta-episodes of {env.meta_episode_length} steps (set rollout_steps=0)")
        self.agent, self.env = agent, env
        self.steps_per_iteration = agent.steps_per_iteration
        self._step = jax.jit(keyed_policy_step(agent.policy_step))
        self._initial_carry = agent.initial_carry(env.num_envs)

    def iteration(self, state: Any) -> tuple[Any, dict[str, Any]]:
        rollout, trajectory, last_value, episodes = collect_meta_episodes(self.env, self._step, state.params,
                                                                          state.rollout, self._initial_carry)
        return self.agent.learn(state, rollout, self._initial_carry, trajectory, last_value, episodes)

    def train_iterations(self, state: Any, num_iterations: int) -> tuple[Any, dict[str, np.ndarray]]:
        """As the agents' jitted ``train_iterations``: the state and every iteration's metrics (each [n])."""
        rows = []
        for _ in range(num_iterations):
            state, metrics = self.iteration(state)
            rows.append(jax.device_get(metrics))
        return state, jax.tree_util.tree_map(lambda *values: np.stack(values), *rows)

    def close(self) -> None:
        self.env.close()
