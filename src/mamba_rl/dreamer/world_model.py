"""The world model (encoder, RSSM, decoder, reward and continue heads) and its loss.

MAMBA takes the loss at L random time indices of each (full meta-episode) sequence; Dreamer at every step of
its sub-sequences. Both run the RSSM over the whole sequence first, so the latent at an index has seen all the
steps before it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import nnx

from mamba_rl.config import Config
from mamba_rl.dreamer.dists import categorical_kl, twohot_bins, twohot_loss
from mamba_rl.dreamer.nets import MLP, ImageVectorDecoder, ImageVectorEncoder, VectorDecoder, VectorEncoder
from mamba_rl.dreamer.rssm import RSSM, LatentState, features


class WorldModel(nnx.Module):
    """obs_dim: the (vector part of the) observation; image_shape: (H, W, C) of an image env, else None."""

    def __init__(self, obs_dim: int, action_dim: int, config: Config, image_shape: tuple[int, int, int] | None = None,
                 *, rngs: nnx.Rngs):
        c = config
        feat_dim = c.stoch * c.classes + c.deter
        dtype = jnp.dtype(c.compute_dtype)
        # creation order (encoder, RSSM, decoder) fixes how the seed initialises each part
        if image_shape is None:
            self.encoder = VectorEncoder(obs_dim, c.encoder_layers, c.encoder_units, dtype=dtype, rngs=rngs)
        else:
            self.encoder = ImageVectorEncoder(image_shape, obs_dim, c.cnn_depth, c.encoder_layers, c.encoder_units,
                                              dtype=dtype, rngs=rngs)
        self.rssm = RSSM(self.encoder.embed_dim, action_dim, deter=c.deter, hidden=c.hidden, stoch=c.stoch,
                         classes=c.classes, unimix=c.unimix, dtype=dtype, rngs=rngs)
        if image_shape is None:
            self.decoder = VectorDecoder(feat_dim, obs_dim, c.encoder_layers, c.encoder_units, dtype=dtype, rngs=rngs)
        else:
            self.decoder = ImageVectorDecoder(feat_dim, image_shape, obs_dim, c.cnn_depth, c.encoder_layers,
                                              c.encoder_units, dtype=dtype, rngs=rngs)
        self.reward_head = MLP(feat_dim, c.head_layers, c.units, c.bins, zero_output=True, dtype=dtype, rngs=rngs)
        self.cont_head = MLP(feat_dim, c.head_layers, c.units, 1, dtype=dtype, rngs=rngs)


class Batch(NamedTuple):
    obs: jax.Array | dict  # [B, T, D]; image envs: {"vector": [B, T, D], "image": uint8 [B, T, H, W, C]}
    action: jax.Array  # [B, T, A] action that led to obs (zeros at is_first)
    reward: jax.Array  # [B, T] reward received with obs
    is_first: jax.Array  # [B, T] bool
    is_terminal: jax.Array  # [B, T] bool
    mask: jax.Array  # [B, T] 1 for real steps, 0 for padding


def sample_indices(key: jax.Array, mask: jax.Array, count: int) -> jax.Array:
    """`count` uniform indices per sequence among its valid steps; count 0 = every step. [B, T] -> [B, count]."""
    batch, length = mask.shape
    if count == 0:
        return jnp.broadcast_to(jnp.arange(length), (batch, length))
    valid = jnp.maximum(jnp.sum(mask, -1), 1.0)  # [B]
    u = jax.random.uniform(key, (batch, count))
    return jnp.minimum((u * valid[:, None]).astype(jnp.int32), length - 1)


def gather_time(x: jax.Array, index: jax.Array) -> jax.Array:
    """x [B, T, ...], index [B, L] -> [B, L, ...]"""
    return jax.vmap(lambda xb, ib: xb[ib])(x, index)


def world_model_loss(model: WorldModel, batch: Batch, key: jax.Array, config: Config):
    """Returns (loss, (posterior states [B, T, ...], metrics)). Loss terms are masked means over L indices."""
    observe_key, index_key = jax.random.split(key)
    embed = model.encoder(batch.obs)  # [B, T, E]
    states, post_log_probs = model.rssm.observe(embed, batch.action, batch.is_first, observe_key,
                                                unroll=config.scan_unroll)
    index = sample_indices(index_key, batch.mask, config.wm_indices)  # [B, L]
    take = lambda x: gather_time(x, index)  # noqa: E731
    picked = LatentState(take(states.deter), take(states.stoch))
    feat = features(picked)  # [B, L, F]
    weight = take(batch.mask)  # [B, L]

    decoder_loss = model.decoder.loss(feat, jax.tree_util.tree_map(take, batch.obs))
    reward_loss = twohot_loss(model.reward_head(feat), take(batch.reward), twohot_bins(config.bins))
    cont_target = 1.0 - take(batch.is_terminal).astype(jnp.float32)
    cont_logit = model.cont_head(feat)[..., 0]
    cont_loss = _bernoulli_loss(cont_logit, cont_target)

    post = take(post_log_probs)  # [B, L, S, C]
    prior = model.rssm.prior_log_probs(picked.deter)  # [B, L, S, C]
    sg = jax.lax.stop_gradient
    dyn_kl = jnp.sum(categorical_kl(sg(post), prior), -1)  # [B, L], summed over latent variables
    rep_kl = jnp.sum(categorical_kl(post, sg(prior)), -1)
    dyn_loss = jnp.maximum(dyn_kl, config.free_bits)
    rep_loss = jnp.maximum(rep_kl, config.free_bits)

    total = (decoder_loss + reward_loss + cont_loss + config.dyn_scale * dyn_loss + config.rep_scale * rep_loss)
    mean = lambda x: jnp.sum(x * weight) / jnp.maximum(jnp.sum(weight), 1.0)  # noqa: E731
    loss = mean(total)
    metrics = {
        "wm/loss": loss, "wm/decoder": mean(decoder_loss), "wm/reward": mean(reward_loss),
        "wm/cont": mean(cont_loss), "wm/dyn_kl": mean(dyn_kl), "wm/rep_kl": mean(rep_kl),
        "wm/post_entropy": mean(-jnp.sum(jnp.exp(post) * post, (-1, -2))),
    }
    return loss, (states, metrics)


def _bernoulli_loss(logit: jax.Array, target: jax.Array) -> jax.Array:
    return -(target * jax.nn.log_sigmoid(logit) + (1.0 - target) * jax.nn.log_sigmoid(-logit))
