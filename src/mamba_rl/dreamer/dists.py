"""Distributions and transforms of DreamerV3: symlog, two-hot, straight-through categoricals, bounded normals."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def symlog(x: jax.Array) -> jax.Array:
    return jnp.sign(x) * jnp.log1p(jnp.abs(x))


def symexp(x: jax.Array) -> jax.Array:
    return jnp.sign(x) * jnp.expm1(jnp.abs(x))


def twohot_bins(num_bins: int = 255, low: float = -20.0, high: float = 20.0) -> jax.Array:
    """Bin centres in symlog space; a value y is represented at symlog(y)."""
    return jnp.linspace(low, high, num_bins)


def twohot_encode(y: jax.Array, bins: jax.Array) -> jax.Array:
    """Two-hot encoding of symlog(y) over `bins`: [...] -> [..., num_bins], weights summing to 1."""
    x = jnp.clip(symlog(y), bins[0], bins[-1])
    above = jnp.clip(jnp.searchsorted(bins, x, side="right"), 1, len(bins) - 1)  # index of the bin above x
    below = above - 1
    span = bins[above] - bins[below]
    weight_above = jnp.clip((x - bins[below]) / span, 0.0, 1.0)
    return (jax.nn.one_hot(below, len(bins)) * (1.0 - weight_above)[..., None]
            + jax.nn.one_hot(above, len(bins)) * weight_above[..., None])


def twohot_mean(logits: jax.Array, bins: jax.Array) -> jax.Array:
    """Expected value of a two-hot head: [..., num_bins] -> [...], decoded back through symexp."""
    return symexp(jnp.sum(jax.nn.softmax(logits, -1) * bins, -1))


def twohot_loss(logits: jax.Array, target: jax.Array, bins: jax.Array) -> jax.Array:
    """Cross-entropy of the head against the two-hot encoding of `target`: [..., num_bins], [...] -> [...]."""
    target_probs = jax.lax.stop_gradient(twohot_encode(target, bins))
    return -jnp.sum(target_probs * jax.nn.log_softmax(logits, -1), -1)


def unimix_logits(logits: jax.Array, unimix: float) -> jax.Array:
    """Mix a categorical with `unimix` of the uniform distribution; returns log-probabilities."""
    if unimix <= 0.0:
        return jax.nn.log_softmax(logits, -1)
    probs = jax.nn.softmax(logits, -1)
    probs = (1.0 - unimix) * probs + unimix / logits.shape[-1]
    return jnp.log(probs)


def straight_through_gumbel(log_probs: jax.Array, gumbel: jax.Array) -> jax.Array:
    """One-hot sample (Gumbel-max with given noise) whose gradient is that of the probabilities: [..., C]."""
    index = jnp.argmax(log_probs + gumbel, -1)
    sample = jax.nn.one_hot(index, log_probs.shape[-1], dtype=log_probs.dtype)
    probs = jnp.exp(log_probs)
    return sample + probs - jax.lax.stop_gradient(probs)


def straight_through_sample(key: jax.Array, log_probs: jax.Array) -> jax.Array:
    """One-hot sample with straight-through gradients: [..., C] -> [..., C]."""
    return straight_through_gumbel(log_probs, jax.random.gumbel(key, log_probs.shape))


def categorical_mode(log_probs: jax.Array) -> jax.Array:
    """One-hot of the most likely class, with straight-through gradients: [..., C] -> [..., C]."""
    sample = jax.nn.one_hot(jnp.argmax(log_probs, -1), log_probs.shape[-1], dtype=log_probs.dtype)
    probs = jnp.exp(log_probs)
    return sample + probs - jax.lax.stop_gradient(probs)


def categorical_kl(log_p: jax.Array, log_q: jax.Array) -> jax.Array:
    """KL(p || q) of categoricals given log-probabilities [..., C] -> [...]."""
    return jnp.sum(jnp.exp(log_p) * (log_p - log_q), -1)


def categorical_entropy(log_p: jax.Array) -> jax.Array:
    return -jnp.sum(jnp.exp(log_p) * log_p, -1)


def bounded_normal_params(raw: jax.Array, min_std: float, max_std: float) -> tuple[jax.Array, jax.Array]:
    """Actor head output [..., 2A] -> (mean in [-1, 1], std in [min_std, max_std]), as the reference code."""
    mean_raw, std_raw = jnp.split(raw, 2, axis=-1)
    mean = jnp.tanh(mean_raw)
    std = (max_std - min_std) * jax.nn.sigmoid(std_raw + 2.0) + min_std
    return mean, std


def normal_log_prob(x: jax.Array, mean: jax.Array, std: jax.Array) -> jax.Array:
    """Log-density of a diagonal normal, summed over the last axis."""
    z = (x - mean) / std
    return jnp.sum(-0.5 * z**2 - jnp.log(std) - 0.5 * jnp.log(2.0 * jnp.pi), -1)


def normal_entropy(std: jax.Array) -> jax.Array:
    return jnp.sum(0.5 * jnp.log(2.0 * jnp.pi * jnp.e) + jnp.log(std), -1)
