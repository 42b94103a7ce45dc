"""Recurrent PPO over whole meta-episodes: GAE, the clipped loss, reward normalisation, the minibatch update.

Data is time-major: a sequence leaf is [T, N, ...] (T steps of N parallel tasks), a per-task leaf (the recurrent
state at the start of the window) is [N, ...]. Minibatches are drawn over tasks, never over time, so every
minibatch holds whole sequences and the recurrent policy is re-run over them from their stored initial state in
every epoch (``evaluate_fn``); its hidden states are never reused from collection.

Conventions follow the original recurrent PPO of the baselines (``BASELINES.md``): ``done_t`` means step t ended
the episode (no bootstrap from t + 1); the value loss is ``0.5 * max(squared error, clipped squared error)`` with
the same clip range as the ratio; advantages are normalised once over the whole batch before minibatching; the
loss is ``policy + value_coef * value - entropy_coef * entropy``. Deviation: rewards are scaled by a running
standard deviation of the discounted return updated once per batch (the original updates it every step; the
statistics are the same up to their order of accumulation).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax


@dataclass(frozen=True)
class PPOConfig:
    gamma: float = 0.99
    gae_lambda: float = 0.9
    clip_ratio: float = 0.1
    clip_value_loss: bool = True  # clip the value prediction to old_value +- clip_ratio
    value_coef: float = 0.5
    entropy_coef: float = 1e-3
    lr: float = 7e-4
    adam_eps: float = 1e-5
    max_grad_norm: float = 0.5
    epochs: int = 2
    num_minibatches: int = 8
    normalize_advantages: bool = True
    normalize_rewards: bool = True
    reward_clip: float = 10.0  # bound of the normalised reward


def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    """Adam after global grad-norm clipping."""
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.lr, eps=config.adam_eps))


# ----------------------------------------------------------------------------------------------
# Advantages
# ----------------------------------------------------------------------------------------------


def generalized_advantages(
    rewards: jax.Array, values: jax.Array, dones: jax.Array, last_value: jax.Array, gamma: float, gae_lambda: float
) -> tuple[jax.Array, jax.Array]:
    """GAE: ``(advantages [T, B], returns [T, B])`` from rewards, values, dones [T, B] and ``last_value`` [B], the
    value of the observation after the last step (used only where the last step did not end the episode)."""
    not_done = 1.0 - dones.astype(jnp.float32)  # [T, B]
    next_values = jnp.concatenate([values[1:], last_value[None]], axis=0)  # [T, B]
    deltas = rewards + gamma * next_values * not_done - values  # [T, B]

    def backward(next_advantage, step):
        delta, continues = step
        advantage = delta + gamma * gae_lambda * continues * next_advantage
        return advantage, advantage

    _, advantages = jax.lax.scan(backward, jnp.zeros_like(last_value), (deltas, not_done), reverse=True)
    return advantages, advantages + values


# ----------------------------------------------------------------------------------------------
# Loss
# ----------------------------------------------------------------------------------------------


def ppo_loss(
    log_probs: jax.Array,
    old_log_probs: jax.Array,
    advantages: jax.Array,
    values: jax.Array,
    old_values: jax.Array,
    returns: jax.Array,
    entropy: jax.Array,
    config: PPOConfig,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """The clipped PPO objective (to minimise) and its parts; every argument has the same shape."""
    log_ratio = log_probs - old_log_probs
    ratio = jnp.exp(log_ratio)
    clipped_ratio = jnp.clip(ratio, 1.0 - config.clip_ratio, 1.0 + config.clip_ratio)
    policy_loss = -jnp.mean(jnp.minimum(ratio * advantages, clipped_ratio * advantages))
    squared_error = jnp.square(values - returns)
    if config.clip_value_loss:
        clipped_values = old_values + jnp.clip(values - old_values, -config.clip_ratio, config.clip_ratio)
        squared_error = jnp.maximum(squared_error, jnp.square(clipped_values - returns))
    value_loss = 0.5 * jnp.mean(squared_error)
    mean_entropy = jnp.mean(entropy)
    loss = policy_loss + config.value_coef * value_loss - config.entropy_coef * mean_entropy
    metrics = {
        "policy_loss": policy_loss,
        "value_loss": value_loss,
        "entropy": mean_entropy,
        "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
        "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > config.clip_ratio).astype(jnp.float32)),
    }
    return loss, metrics


# ----------------------------------------------------------------------------------------------
# Reward normalisation
# ----------------------------------------------------------------------------------------------


class RunningMeanStd(NamedTuple):
    mean: jax.Array  # f32[]
    var: jax.Array  # f32[]
    count: jax.Array  # f32[]


def init_running_stats() -> RunningMeanStd:
    return RunningMeanStd(jnp.array(0.0, jnp.float32), jnp.array(1.0, jnp.float32), jnp.array(1e-4, jnp.float32))


def update_running_stats(stats: RunningMeanStd, samples: jax.Array) -> RunningMeanStd:
    """Merge a batch of samples (any shape) into the running mean and variance (parallel-variance formula)."""
    batch_count = jnp.asarray(samples.size, jnp.float32)
    batch_mean, batch_var = jnp.mean(samples), jnp.var(samples)
    total = stats.count + batch_count
    delta = batch_mean - stats.mean
    mean = stats.mean + delta * batch_count / total
    m2 = stats.var * stats.count + batch_var * batch_count + jnp.square(delta) * stats.count * batch_count / total
    return RunningMeanStd(mean, m2 / total, total)


class RewardNormalizer(NamedTuple):
    discounted_return: jax.Array  # f32[N]: running discounted return of each task's episode in progress
    stats: RunningMeanStd  # of the discounted returns


def init_reward_normalizer(num_tasks: int) -> RewardNormalizer:
    return RewardNormalizer(jnp.zeros(num_tasks, jnp.float32), init_running_stats())


def normalize_rewards(
    normalizer: RewardNormalizer, rewards: jax.Array, dones: jax.Array, gamma: float, clip: float
) -> tuple[RewardNormalizer, jax.Array]:
    """Rewards [T, N] divided by the running std of the discounted return (updated with this batch), clipped."""

    def accumulate(discounted, step):
        reward, done = step
        discounted = gamma * discounted + reward
        return jnp.where(done, 0.0, discounted), discounted

    discounted, returns = jax.lax.scan(accumulate, normalizer.discounted_return, (rewards, dones))  # returns [T, N]
    stats = update_running_stats(normalizer.stats, returns)
    scaled = jnp.clip(rewards / jnp.sqrt(stats.var + 1e-8), -clip, clip)
    return RewardNormalizer(discounted, stats), scaled


def window_targets(normalizer: RewardNormalizer, rewards: jax.Array, values: jax.Array, dones: jax.Array,
                   last_value: jax.Array, config: PPOConfig,
                   bonus: jax.Array | None = None) -> tuple[RewardNormalizer, jax.Array, jax.Array]:
    """A collected window's PPO targets: the rewards [T, N] normalised (if configured), plus ``bonus`` [T, N] (an
    intrinsic reward, already scaled) where given, then GAE: ``(normalizer, advantages [T, N], returns [T, N])``."""
    if config.normalize_rewards:
        normalizer, rewards = normalize_rewards(normalizer, rewards, dones, config.gamma, config.reward_clip)
    if bonus is not None:
        rewards = rewards + bonus
    advantages, returns = generalized_advantages(rewards, values, dones, last_value, config.gamma, config.gae_lambda)
    return normalizer, advantages, returns


def window_metrics(episodes: Any, returns: jax.Array, values: jax.Array,
                   normalizer: RewardNormalizer) -> dict[str, jax.Array]:
    """Per-iteration diagnostics: the mean return of the meta-episodes that ended (``episodes``: a
    ``rollout.EpisodeStats``), the value function's explained variance, the reward normaliser's scale."""
    return {"episode_return": episodes.return_sum / jnp.maximum(episodes.count, 1.0), "episodes": episodes.count,
            "explained_variance": 1.0 - jnp.var(returns - values) / (jnp.var(returns) + 1e-8),
            "reward_scale": jnp.sqrt(normalizer.stats.var + 1e-8)}


def check_minibatches(num_tasks: int, config: PPOConfig) -> None:
    """ValueError unless the tasks split evenly into minibatches (a minibatch holds whole meta-episodes)."""
    if num_tasks % config.num_minibatches:
        raise ValueError(f"num_tasks={num_tasks} must be a multiple of num_minibatches={config.num_minibatches}")


# ----------------------------------------------------------------------------------------------
# Update
# ----------------------------------------------------------------------------------------------


class PPOBatch(NamedTuple):
    inputs: Any  # pytree of [T, N, ...]: what the policy sees at each step
    initial_carry: Any  # pytree of [N, ...]: the recurrent state before the first step
    actions: jax.Array  # [T, N, ...]
    log_probs: jax.Array  # [T, N]
    values: jax.Array  # [T, N]
    advantages: jax.Array  # [T, N]
    returns: jax.Array  # [T, N]


# evaluate_fn(params, initial_carry [B, ...], inputs [T, B, ...], actions [T, B, ...])
#   -> (log_probs [T, B], entropy [T, B], values [T, B])
EvaluateFn = Callable[[Any, Any, Any, jax.Array], tuple[jax.Array, jax.Array, jax.Array]]


def _select_tasks(batch: PPOBatch, task_ids: jax.Array) -> PPOBatch:
    """The minibatch of the tasks ``task_ids`` [B]: axis 1 of sequence leaves, axis 0 of the initial carry."""
    sequences = jax.tree_util.tree_map(lambda leaf: leaf[:, task_ids], batch._replace(initial_carry=None))
    return sequences._replace(initial_carry=jax.tree_util.tree_map(lambda leaf: leaf[task_ids], batch.initial_carry))


def ppo_update(
    params: Any,
    opt_state: optax.OptState,
    optimizer: optax.GradientTransformation,
    evaluate_fn: EvaluateFn,
    batch: PPOBatch,
    key: jax.Array,
    config: PPOConfig,
) -> tuple[Any, optax.OptState, dict[str, jax.Array]]:
    """``config.epochs`` passes of ``config.num_minibatches`` minibatches of whole task sequences; returns the new
    params, optimiser state and the metrics averaged over every minibatch step."""
    num_tasks = batch.log_probs.shape[1]
    if num_tasks % config.num_minibatches:
        raise ValueError(f"{num_tasks} tasks cannot be split into {config.num_minibatches} equal minibatches")
    if config.normalize_advantages:
        advantages = batch.advantages
        batch = batch._replace(advantages=(advantages - advantages.mean()) / (advantages.std() + 1e-5))

    def loss_fn(params, minibatch: PPOBatch):
        log_probs, entropy, values = evaluate_fn(params, minibatch.initial_carry, minibatch.inputs, minibatch.actions)
        return ppo_loss(log_probs, minibatch.log_probs, minibatch.advantages, values, minibatch.values,
                        minibatch.returns, entropy, config)

    def minibatch_step(carry, task_ids):
        params, opt_state = carry
        (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, _select_tasks(batch, task_ids))
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        return (params, opt_state), {**metrics, "grad_norm": optax.tree.norm(grads)}

    def epoch(carry, epoch_key):
        task_ids = jax.random.permutation(epoch_key, num_tasks).reshape(config.num_minibatches, -1)  # [M, N / M]
        return jax.lax.scan(minibatch_step, carry, task_ids)

    (params, opt_state), metrics = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, config.epochs))
    return params, opt_state, jax.tree_util.tree_map(jnp.mean, metrics)
