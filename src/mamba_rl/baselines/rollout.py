"""Jitted collection over N parallel tasks of a functional env (``MetaEpisodeFn``), PureJaxRL style.

``collect`` is one ``jax.lax.scan`` over T steps: the policy acts on all N tasks, every meta-episode advances one
step, and a meta-episode that ends (``is_last``) is replaced in the same step by a new one in a freshly sampled
task, whose first observation carries ``task_start=True`` (the policy resets its recurrent state there and only
there). With T equal to the meta-episode length H and an env that never ends a sub-episode early, every window
holds exactly one whole meta-episode per task, and every window starts in new tasks.

What the policy sees at each step (``PolicyObservation``): the meta-episode observation (inner observation and last
reward, plus t / H if enabled), the previous action the env received (one-hot when discrete; 0 at a task start)
and whether this observation starts a new sub-episode. The rollout state persists across windows, so a meta-episode
longer than a window continues in the next one and is bootstrapped from the critic at the window's end.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from mamba_rl.envs.meta import MetaEpisodeFn, MetaState, MetaTransition


class PolicyObservation(NamedTuple):
    obs: jax.Array  # f32[N, D]: the meta-episode observation
    prev_action: jax.Array  # f32[N, A]: the last action the env received (one-hot if discrete); 0 at a task start
    sub_episode_start: jax.Array  # bool[N]: obs is the first of a sub-episode after the first
    task_start: jax.Array  # bool[N]: obs is the first of a meta-episode (a new task)


class RolloutState(NamedTuple):
    meta_state: MetaState  # leaves [N, ...]
    observation: PolicyObservation  # [N, ...]: what the policy sees next
    carry: Any  # the policy's recurrent state [N, ...] after the last step (reset by the policy at task starts)
    episode_return: jax.Array  # f32[N]: return of each meta-episode so far
    key: jax.Array


class Trajectory(NamedTuple):
    observations: PolicyObservation  # [T, N, ...]
    actions: jax.Array  # [T, N, A] (continuous, unclipped samples) or int32[T, N] (discrete)
    log_probs: jax.Array  # [T, N]
    values: jax.Array  # [T, N]
    rewards: jax.Array  # [T, N]
    dones: jax.Array  # bool[T, N]: the step ended its meta-episode
    next_observations: PolicyObservation  # [T, N, ...]: what the step led to, before a new task replaced it


class EpisodeStats(NamedTuple):
    return_sum: jax.Array  # f32[]: summed return of the meta-episodes that ended in the window
    count: jax.Array  # f32[]: how many ended


# policy_step(params, carry, observation [N], key) -> (carry, action, env_action, log_prob [N], value [N])
PolicyStep = Callable[[Any, Any, PolicyObservation, jax.Array], tuple[Any, jax.Array, jax.Array, jax.Array, jax.Array]]


def action_features(env_action: jax.Array, action_dim: int, discrete: bool) -> jax.Array:
    """The previous-action input: one-hot f32[N, A] for a discrete env, the clipped action itself otherwise."""
    if discrete:
        return jax.nn.one_hot(env_action, action_dim, dtype=jnp.float32)
    return env_action.astype(jnp.float32)


def first_observation(obs: jax.Array, action_dim: int) -> PolicyObservation:
    """The policy's view of the first observations [N, D] of new meta-episodes."""
    num_tasks = obs.shape[0]
    return PolicyObservation(obs, jnp.zeros((num_tasks, action_dim), jnp.float32), jnp.zeros(num_tasks, bool),
                             jnp.ones(num_tasks, bool))


def start_meta_episodes(meta_fn: MetaEpisodeFn, key: jax.Array, num_tasks: int) -> tuple[MetaState, jax.Array]:
    """``num_tasks`` new meta-episodes in freshly sampled tasks: (meta_state [N], obs [N, D])."""
    task_key, reset_key = jax.random.split(key)
    tasks = jax.vmap(meta_fn.env.sample_task)(jax.random.split(task_key, num_tasks))
    return jax.vmap(meta_fn.reset)(jax.random.split(reset_key, num_tasks), tasks)


def advance(meta_fn: MetaEpisodeFn, key: jax.Array, meta_state: MetaState, env_action: jax.Array):
    """One meta step of every task: (transition [N], the policy's next view, ignoring meta-episode ends)."""
    num_tasks = env_action.shape[0]
    moved: MetaTransition = jax.vmap(meta_fn.transition)(jax.random.split(key, num_tasks), meta_state, env_action)
    prev_action = action_features(env_action, meta_fn.env.action_dim, meta_fn.env.discrete)
    view = PolicyObservation(moved.obs, prev_action, moved.sub_episode_start, jnp.zeros(num_tasks, bool))
    return moved, view


def start_rollout(meta_fn: MetaEpisodeFn, num_tasks: int, key: jax.Array, initial_carry: Any) -> RolloutState:
    start_key, key = jax.random.split(key)
    meta_state, obs = start_meta_episodes(meta_fn, start_key, num_tasks)
    observation = first_observation(obs, meta_fn.env.action_dim)
    return RolloutState(meta_state, observation, initial_carry, jnp.zeros(num_tasks, jnp.float32), key)


def _select(mask: jax.Array, on_true: Any, on_false: Any) -> Any:
    """Per task (leading axis): ``on_true`` where ``mask`` [N], else ``on_false``."""
    def pick(a, b):
        return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)
    return jax.tree_util.tree_map(pick, on_true, on_false)


def collect(
    meta_fn: MetaEpisodeFn, policy_step: PolicyStep, params: Any, state: RolloutState, num_steps: int
) -> tuple[RolloutState, Trajectory, jax.Array, EpisodeStats]:
    """``num_steps`` steps of all tasks: (next state, trajectory [T, N], bootstrap value [N], finished-episode
    stats). The bootstrap value is the critic's at the observation after the window (used where it continues)."""
    num_tasks = state.episode_return.shape[0]

    def one_step(state: RolloutState, _):
        key, act_key, env_key, start_key = jax.random.split(state.key, 4)
        carry, action, to_env, log_prob, value = policy_step(params, state.carry, state.observation, act_key)
        moved, view = advance(meta_fn, env_key, state.meta_state, to_env)
        done = moved.is_last  # [N]
        # new tasks for the meta-episodes that ended (a real branch: computed only on the steps that need it)
        fresh_state, fresh_obs = jax.lax.cond(
            jnp.any(done), lambda: start_meta_episodes(meta_fn, start_key, num_tasks),
            lambda: (moved.meta_state, moved.obs),
        )
        meta_state = _select(done, fresh_state, moved.meta_state)
        observation = _select(done, first_observation(fresh_obs, meta_fn.env.action_dim), view)
        episode_return = state.episode_return + moved.reward
        finished = (jnp.sum(jnp.where(done, episode_return, 0.0)), jnp.sum(done.astype(jnp.float32)))
        next_state = RolloutState(meta_state, observation, carry, jnp.where(done, 0.0, episode_return), key)
        step = Trajectory(state.observation, action, log_prob, value, moved.reward, done, view)
        return next_state, (step, finished)

    state, (trajectory, (return_sums, counts)) = jax.lax.scan(one_step, state, None, length=num_steps)
    # the sampled action is discarded: only the value is used
    _, _, _, _, last_value = policy_step(params, state.carry, state.observation, jax.random.fold_in(state.key, 1))
    return state, trajectory, last_value, EpisodeStats(return_sums.sum(), counts.sum())
