"""Network building blocks: dense layers with LayerNorm + SiLU, MLPs, heads, and the vector encoder / decoder."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from mamba_rl.dreamer.dists import symlog


class NormDense(nnx.Module):
    """Linear (no bias) -> LayerNorm -> SiLU, the DreamerV3 hidden layer."""

    def __init__(self, in_features: int, out_features: int, *, rngs: nnx.Rngs):
        self.linear = nnx.Linear(in_features, out_features, use_bias=False, rngs=rngs)
        self.norm = nnx.LayerNorm(out_features, epsilon=1e-3, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return jax.nn.silu(self.norm(self.linear(x)))


class MLP(nnx.Module):
    """`layers` NormDense layers of `units`, then an optional linear output layer."""

    def __init__(self, in_features: int, layers: int, units: int, out_features: int | None = None,
                 *, zero_output: bool = False, rngs: nnx.Rngs):
        sizes = [in_features] + [units] * layers
        self.hidden = nnx.List([NormDense(a, b, rngs=rngs) for a, b in zip(sizes[:-1], sizes[1:])])
        # Zero-initialised reward and value heads start by predicting 0, which keeps early returns sane.
        init = nnx.initializers.zeros_init() if zero_output else nnx.initializers.lecun_normal()
        self.out = (None if out_features is None
                    else nnx.Linear(sizes[-1], out_features, kernel_init=init, rngs=rngs))

    def __call__(self, x: jax.Array) -> jax.Array:
        for layer in self.hidden:
            x = layer(x)
        return x if self.out is None else self.out(x)


class VectorEncoder(nnx.Module):
    """symlog(obs) -> MLP embedding."""

    def __init__(self, obs_dim: int, layers: int, units: int, *, rngs: nnx.Rngs):
        self.mlp = MLP(obs_dim, layers, units, rngs=rngs)
        self.embed_dim = units

    def __call__(self, obs: jax.Array) -> jax.Array:
        return self.mlp(symlog(obs))


class VectorDecoder(nnx.Module):
    """Latent features -> reconstruction of symlog(obs); trained with a squared error in symlog space."""

    def __init__(self, feat_dim: int, obs_dim: int, layers: int, units: int, *, rngs: nnx.Rngs):
        self.mlp = MLP(feat_dim, layers, units, obs_dim, rngs=rngs)

    def __call__(self, feat: jax.Array) -> jax.Array:
        return self.mlp(feat)

    def loss(self, feat: jax.Array, obs: jax.Array) -> jax.Array:
        """[..., F], [..., D] -> [...]: squared error summed over observation dimensions."""
        return jnp.sum((self(feat) - symlog(obs)) ** 2, -1)
