"""Actor-critic learned in imagination: lambda-returns, percentile return normalisation, slow critic.

Continuous actions: the actor gradient flows back through the learned dynamics (the world model's parameters
are held fixed). Discrete actions: REINFORCE with the normalised advantage. The critic regresses two-hot onto
the lambda-returns plus a regulariser towards the slow (EMA) critic.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import nnx

from mamba_rl.dreamer.dists import (bounded_normal_params, categorical_entropy, normal_entropy, normal_log_prob,
                                    twohot_bins, twohot_loss, twohot_mean, unimix_logits)
from mamba_rl.dreamer.nets import MLP
from mamba_rl.dreamer.rssm import LatentState, features
from mamba_rl.dreamer.world_model import WorldModel


class Actor(nnx.Module):
    """An MLP of `layers` x `units` over latent features [..., feat_dim]. Discrete actions: a categorical mixed
    with `unimix` of the uniform; continuous: a normal of std in [min_std, max_std]. init and dtype as `RSSM`'s."""

    def __init__(self, feat_dim: int, action_dim: int, discrete: bool, *, layers: int, units: int, min_std: float,
                 max_std: float, unimix: float, init: str = "reference", dtype=jnp.float32, rngs: nnx.Rngs):
        self.discrete = discrete
        self.min_std, self.max_std, self.unimix = min_std, max_std, unimix
        out = action_dim if discrete else 2 * action_dim
        self.mlp = MLP(feat_dim, layers, units, out, init=init, dtype=dtype, rngs=rngs)

    def __call__(self, feat: jax.Array):
        """Discrete: log-probs [..., A]. Continuous: (mean, std) [..., A] each."""
        raw = self.mlp(feat)
        if self.discrete:
            return unimix_logits(raw, self.unimix)
        return bounded_normal_params(raw, self.min_std, self.max_std)

    def sample(self, feat: jax.Array, key: jax.Array):
        """Returns (action, entropy, log_prob). Discrete actions are one-hot with straight-through gradients;
        continuous ones reparameterised."""
        if self.discrete:
            log_probs = self(feat)
            index = jax.random.categorical(key, log_probs)
            onehot = jax.nn.one_hot(index, log_probs.shape[-1])
            probs = jnp.exp(log_probs)
            action = onehot + probs - jax.lax.stop_gradient(probs)
            return action, categorical_entropy(log_probs), jnp.sum(onehot * log_probs, -1)
        mean, std = self(feat)
        noise = jax.random.normal(key, mean.shape)
        action = mean + std * noise
        log_prob = normal_log_prob(action, mean, std)
        # Squash into [-1, 1] by rescaling (gradient kept), as the reference's bounded sample: imagined actions
        # must be ones the environment would execute.
        action = action / jax.lax.stop_gradient(jnp.maximum(jnp.abs(action), 1.0))
        return action, normal_entropy(std), log_prob

    def mode(self, feat: jax.Array) -> jax.Array:
        if self.discrete:
            log_probs = self(feat)
            return jax.nn.one_hot(jnp.argmax(log_probs, -1), log_probs.shape[-1])
        return self(feat)[0]


class Critic(nnx.Module):
    """An MLP of `layers` x `units` from latent features [..., feat_dim] to two-hot value logits over `bins`."""

    def __init__(self, feat_dim: int, *, layers: int, units: int, bins: int, init: str = "reference",
                 dtype=jnp.float32, rngs: nnx.Rngs):
        self.mlp = MLP(feat_dim, layers, units, bins, outscale=0.0, init=init, dtype=dtype, rngs=rngs)

    def __call__(self, feat: jax.Array) -> jax.Array:
        return self.mlp(feat)  # two-hot logits [..., bins]


def lambda_returns(reward: jax.Array, discount: jax.Array, value: jax.Array, lambda_: float) -> jax.Array:
    """TD(lambda) returns, time-major.

    reward [H, N]: reward of the transition t -> t+1; discount [H, N]: gamma * continue at t+1;
    value [H+1, N]. R_H = v_H; R_t = r_t + d_t ((1 - lambda) v_{t+1} + lambda R_{t+1}). Returns [H, N].
    """
    def step(next_return, inputs):
        r, d, v_next = inputs
        ret = r + d * ((1.0 - lambda_) * v_next + lambda_ * next_return)
        return ret, ret

    _, returns = jax.lax.scan(step, value[-1], (reward, discount, value[1:]), reverse=True)
    return returns


class ReturnNorm(NamedTuple):
    low: jax.Array  # EMA of the 5th percentile
    high: jax.Array  # EMA of the 95th percentile


def update_return_norm(norm: ReturnNorm, returns: jax.Array, decay: float) -> tuple[ReturnNorm, jax.Array]:
    """EMA of the 5th / 95th percentiles; returns (new norm, scale = max(1, P95 - P5))."""
    low = jnp.percentile(returns, 5.0)
    high = jnp.percentile(returns, 95.0)
    norm = ReturnNorm(decay * norm.low + (1 - decay) * low, decay * norm.high + (1 - decay) * high)
    return norm, jnp.maximum(1.0, norm.high - norm.low)


class Imagined(NamedTuple):
    feat: jax.Array  # [H+1, N, F]
    reward: jax.Array  # [H, N]
    discount: jax.Array  # [H, N] gamma * continue of the next state
    weight: jax.Array  # [H, N] cumulative discount up to t (no gradient)
    entropy: jax.Array  # [H, N]
    log_prob: jax.Array  # [H, N]


def imagine(world_model: WorldModel, actor: Actor, start: LatentState, start_cont: jax.Array, key: jax.Array, *,
            horizon: int, discount: float, bin_values: jax.Array) -> Imagined:
    """Roll the prior forward `horizon` transitions from start states [N, ...] under the actor.

    start_cont [N]: the start states' continue flags; bin_values: the reward head's two-hot bin centres
    (`twohot_bins`).
    """
    sg = jax.lax.stop_gradient

    # A Python loop (unrolled under jit): the horizon is short, and unrolling lets XLA fuse across steps,
    # which is markedly faster on CPU than a scan.
    state, feats, entropies, log_probs = start, [], [], []
    for step_key in jax.random.split(key, horizon):
        action_key, dyn_key = jax.random.split(step_key)
        feat = features(state)
        # The actor sees features without gradient; its gradient flows only through its actions.
        action, entropy, log_prob = actor.sample(sg(feat), action_key)
        state = world_model.rssm.img_step(state, action, dyn_key)
        feats.append(feat)
        entropies.append(entropy)
        log_probs.append(log_prob)
    feat = jnp.stack(feats + [features(state)], 0)  # [H+1, N, F]
    entropy, log_prob = jnp.stack(entropies, 0), jnp.stack(log_probs, 0)  # [H, N]
    reward = twohot_mean(world_model.reward_logits(feat[1:]), bin_values)  # [H, N]
    cont = jax.nn.sigmoid(world_model.cont_head(feat[1:])[..., 0])  # [H, N]
    disc = discount * cont
    # weight_t = prod_{j <= t} c_j * gamma^t (as the reference: cumprod(gamma * c) / gamma), with c_0 the start
    # state's true continue flag: an imagined state counts only if it and every state before it continue.
    conts = jnp.concatenate([start_cont[None], cont[:-1]], 0)  # [H, N] continue flags of states 0..H-1
    weight = sg(jnp.cumprod(discount * conts, 0) / discount)
    return Imagined(feat, reward, disc, weight, entropy, log_prob)


def actor_loss(actor: Actor, world_model: WorldModel, critic: Critic, norm: ReturnNorm, start: LatentState,
               start_cont: jax.Array, key: jax.Array, *, horizon: int, discount: float, lambda_: float,
               return_norm_decay: float, entropy_scale: float, bins: int, reinforce: bool):
    """Returns (loss, (imagined trajectory, lambda-returns, new return norm, metrics)).

    horizon: imagined transitions from each start state; bins: the reward and value heads' two-hot bin count;
    reinforce: REINFORCE with the normalised advantage, else the advantage's gradient through the dynamics.
    """
    bin_values = twohot_bins(bins)
    traj = imagine(world_model, actor, start, start_cont, key, horizon=horizon, discount=discount,
                   bin_values=bin_values)
    value = twohot_mean(critic(traj.feat), bin_values)  # [H+1, N]
    returns = lambda_returns(traj.reward, traj.discount, value, lambda_)  # [H, N]
    norm, scale = update_return_norm(norm, jax.lax.stop_gradient(returns), return_norm_decay)
    sg = jax.lax.stop_gradient
    advantage = (returns - sg(value[:-1])) / sg(scale)
    objective = traj.log_prob * sg(advantage) if reinforce else advantage
    loss = -jnp.mean(traj.weight * (objective + entropy_scale * traj.entropy))
    metrics = {"actor/loss": loss, "actor/entropy": jnp.mean(traj.entropy), "actor/return_scale": scale,
               "actor/imag_return": jnp.mean(returns), "actor/imag_reward": jnp.mean(traj.reward)}
    return loss, (traj, sg(returns), norm, metrics)


def critic_loss(critic: Critic, slow_critic: Critic, feat: jax.Array, returns: jax.Array, weight: jax.Array, *,
                bins: int, slow_critic_reg: float):
    """feat [H+1, N, F], returns [H, N], weight [H, N] (all without gradient) -> (loss, metrics).

    bins: the value head's two-hot bin count; slow_critic_reg: the weight of the regulariser towards the slow
    critic's values."""
    bin_values = twohot_bins(bins)
    logits = critic(feat[:-1])
    slow_target = jax.lax.stop_gradient(twohot_mean(slow_critic(feat[:-1]), bin_values))
    loss = twohot_loss(logits, returns, bin_values) + slow_critic_reg * twohot_loss(logits, slow_target, bin_values)
    loss = jnp.mean(weight * loss)
    return loss, {"critic/loss": loss, "critic/value": jnp.mean(twohot_mean(logits, bin_values))}
