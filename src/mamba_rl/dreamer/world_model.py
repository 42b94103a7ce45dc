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

from mamba_rl.dreamer.dists import categorical_kl, twohot_bins, twohot_loss
from mamba_rl.dreamer.nets import MLP, ImageVectorDecoder, ImageVectorEncoder, VectorDecoder, VectorEncoder
from mamba_rl.dreamer.rssm import RSSM, LatentState, features


class WorldModel(nnx.Module):
    """obs_dim: the (vector part of the) observation; image_shape: (H, W, C) of an image env, else None.

    The encoder and decoder are MLPs of `encoder_layers` x `encoder_units` (image envs: beside a conv net of
    `cnn_depth` first channels, `conv_chunk` frames at a time, 0 = all); the reward and continue heads MLPs of
    `head_layers` x `head_units`, the reward head's output two-hot logits over `bins`. reward_head_input:
    'features' (the reward head reads [stoch, deter]) or 'deter' (the deterministic state only). init and dtype
    as `RSSM`'s.

    With `reconstruction_window` w > 0 it also has the reference's local-reconstruction heads (`multi_decoder`,
    `multi_reward`, `multi_cont`): the same architectures as the main heads, on [latent features, an encoder
    embedding of a neighbouring step], predicting the step after that neighbour (see `window_pairs`).
    """

    def __init__(self, obs_dim: int, action_dim: int, image_shape: tuple[int, int, int] | None = None, *,
                 deter: int, hidden: int, stoch: int, classes: int, unimix: float, encoder_layers: int,
                 encoder_units: int, head_layers: int, head_units: int, bins: int, reward_head_input: str,
                 reconstruction_window: int, cnn_depth: int | None = None, conv_chunk: int = 0,
                 init: str = "reference", dtype=jnp.float32, rngs: nnx.Rngs):
        if image_shape is not None and cnn_depth is None:
            raise ValueError("an image world model (image_shape given) needs cnn_depth")
        feat_dim = stoch * classes + deter
        kw = dict(init=init, dtype=dtype, rngs=rngs)
        # creation order (encoder, RSSM, decoder, heads) fixes how the seed initialises each part
        if image_shape is None:
            self.encoder = VectorEncoder(obs_dim, encoder_layers, encoder_units, **kw)
        else:
            self.encoder = ImageVectorEncoder(image_shape, obs_dim, cnn_depth, encoder_layers, encoder_units,
                                              chunk=conv_chunk, **kw)
        self.rssm = RSSM(self.encoder.embed_dim, action_dim, deter=deter, hidden=hidden, stoch=stoch,
                         classes=classes, unimix=unimix, **kw)

        def heads(in_dim: int, reward_dim: int):
            if image_shape is None:
                decoder = VectorDecoder(in_dim, obs_dim, encoder_layers, encoder_units, **kw)
            else:
                decoder = ImageVectorDecoder(in_dim, image_shape, obs_dim, cnn_depth, encoder_layers,
                                             encoder_units, chunk=conv_chunk, **kw)
            reward = MLP(reward_dim, head_layers, head_units, bins, outscale=0.0, **kw)
            cont = MLP(in_dim, head_layers, head_units, 1, **kw)
            return decoder, reward, cont

        # With reward_in_obs the posterior's stoch holds the step's reward, and a head on [stoch, deter] learns to
        # copy it; 'deter' makes the head predict it from what the prior knows, as it must in imagination.
        self.reward_from_deter = deter if reward_head_input == "deter" else 0
        self.decoder, self.reward_head, self.cont_head = heads(feat_dim, self.reward_from_deter or feat_dim)
        self.window = reconstruction_window
        if self.window:
            pair_dim = feat_dim + self.encoder.embed_dim
            self.multi_decoder, self.multi_reward_head, self.multi_cont_head = heads(pair_dim, pair_dim)

    def reward_logits(self, feat: jax.Array) -> jax.Array:
        """Features [..., S*C + D] -> two-hot reward logits [..., bins] (from the deter part if so configured)."""
        return self.reward_head(feat[..., -self.reward_from_deter:] if self.reward_from_deter else feat)


class Batch(NamedTuple):
    obs: jax.Array | dict  # [B, T, D]; image envs: {"vector": [B, T, D], "image": uint8 [B, T, H, W, C]}
    action: jax.Array  # [B, T, A] action that led to obs (zeros at is_first)
    reward: jax.Array  # [B, T] reward received with obs
    is_first: jax.Array  # [B, T] bool
    is_terminal: jax.Array  # [B, T] bool
    mask: jax.Array  # [B, T] 1 for real steps, 0 for padding


def sample_indices(key: jax.Array, mask: jax.Array, count: int, special: jax.Array | None = None,
                   special_fraction: float = 0.0) -> jax.Array:
    """`count` uniform indices per sequence among its valid steps; count 0 = every step. [B, T] -> [B, count].

    With `special` [B, T] bool and `special_fraction` f > 0, the first round(f * count) indices of each sequence
    are drawn uniformly among its special steps instead (among its valid steps where it has none).
    """
    batch, length = mask.shape
    if count == 0:
        return jnp.broadcast_to(jnp.arange(length), (batch, length))
    valid = jnp.maximum(jnp.sum(mask, -1), 1.0)  # [B]
    u = jax.random.uniform(key, (batch, count))
    index = jnp.minimum((u * valid[:, None]).astype(jnp.int32), length - 1)
    n_special = int(round(count * special_fraction))
    if special is None or n_special == 0:
        return index
    special = special & (mask > 0)
    allowed = jnp.where(jnp.any(special, -1, keepdims=True), special, mask > 0)  # [B, T]
    logits = jnp.where(allowed, 0.0, -jnp.inf)[:, None, :]  # [B, 1, T]
    # fold_in keeps the uniform draw (and so every run without the option) on the key's own stream
    picked = jax.random.categorical(jax.random.fold_in(key, 1), logits, shape=(batch, n_special))  # [B, n]
    return index.at[:, :n_special].set(picked.astype(index.dtype))


def unusual_reward_steps(reward: jax.Array, mask: jax.Array) -> jax.Array:
    """[B, T] -> [B, T] bool: valid steps whose reward differs from the sequence's median reward (PRN's goal
    steps among zeros, Rooms' goals among the -0.1 step costs)."""
    median = jnp.nanmedian(jnp.where(mask > 0, reward, jnp.nan), -1, keepdims=True)  # [B, 1]
    return (jnp.abs(reward - median) > 1e-6) & (mask > 0)


def gather_time(x: jax.Array, index: jax.Array) -> jax.Array:
    """x [B, T, ...], index [B, L] -> [B, L, ...]"""
    return jax.vmap(lambda xb, ib: xb[ib])(x, index)


def window_pairs(index: jax.Array, length: int, window: int, pairing: str):
    """Index pattern of the local-reconstruction heads for L sampled steps and a window of w (odd).

    index [B, L] -> (latent [B, L*w] positions into the L sampled latents, embed_time [B, L*w], target_time
    [B, L*w], valid [B, L*w] bool). Entry n = l*w + k (k = 0..w-1) takes the embedding of step
    index[l] + k - (w-1)/2 and predicts step index[l] + k - (w-1)/2 + 1; it is valid when that target lies in
    1..T-1 (the first step has no predecessor; embeddings outside the sequence only meet invalid targets).
    pairing 'reference': the latent is the (n mod L)-th sampled one, as the reference's `feat.repeat(1, w, 1)`
    tiles the latents while `tools.py: window_data_repeat` interleaves the windows (`models.py:
    WorldModel._compute_prediction_losses`), so for L = 64, w = 3 all but 4 of the 192 entries pair the latent
    of another random step of the same sequence; 'local': the latent of step index[l] itself.
    """
    batch, count = index.shape
    n = jnp.arange(count * window)  # [L*w]
    centre = n // window  # l
    offset = n % window - (window - 1) // 2  # k - (w-1)/2
    latent = n % count if pairing == "reference" else centre
    embed_time = index[:, centre] + offset[None]  # [B, L*w]
    target_time = embed_time + 1
    valid = (target_time >= 1) & (target_time <= length - 1)
    embed_time = jnp.where((embed_time >= 0) & (embed_time < length), embed_time, 0)  # padding copies step 0
    return (jnp.broadcast_to(latent, (batch, count * window)), embed_time, jnp.clip(target_time, 0, length - 1),
            valid)


def _head_losses(decoder, reward_logits, cont_head, feat: jax.Array, obs, reward: jax.Array, is_terminal: jax.Array,
                 bins: jax.Array) -> dict[str, jax.Array]:
    """Per-entry losses of one set of heads on inputs feat [B, N, F'] and targets [B, N, ...] -> {name: [B, N]}."""
    cont_target = 1.0 - is_terminal.astype(jnp.float32)
    return {"decoder": decoder.loss(feat, obs), "reward": twohot_loss(reward_logits(feat), reward, bins),
            "cont": _bernoulli_loss(cont_head(feat)[..., 0], cont_target)}


def world_model_loss(model: WorldModel, batch: Batch, key: jax.Array, *, loss_indices: int,
                     reward_index_fraction: float, kl_steps: str, free_bits: float, dyn_scale: float,
                     rep_scale: float, bins: int, reconstruction_pairing: str, scan_unroll: int = 1):
    """Returns (loss, (posterior states [B, T, ...], metrics)).

    The prediction losses are taken at `loss_indices` (L) random steps per sequence (0 = every step), the first
    round(`reward_index_fraction` * L) of them among the steps of unusual reward (`sample_indices`); the KL terms
    (`kl_loss`) at every step (kl_steps='all') or at the L steps ('indices'). bins: the reward head's two-hot
    bin count; reconstruction_pairing: see `window_pairs`; scan_unroll: the RSSM scan's (the same result).

    The loss is, as the reference's, the sum of: the prediction losses' masked means over the L indices; the
    KL terms' masked means over every step or over the L indices; and the local-reconstruction heads' means
    over their L*w entries (edge entries count as zeros, as the reference's).
    """
    observe_key, index_key = jax.random.split(key)
    embed = model.encoder(batch.obs)  # [B, T, E]
    states, post_log_probs = model.rssm.observe(embed, batch.action, batch.is_first, observe_key, unroll=scan_unroll)
    special = unusual_reward_steps(batch.reward, batch.mask) if reward_index_fraction > 0 else None
    index = sample_indices(index_key, batch.mask, loss_indices, special, reward_index_fraction)  # [B, L]
    take = lambda x: gather_time(x, index)  # noqa: E731
    picked = LatentState(take(states.deter), take(states.stoch))
    feat = features(picked)  # [B, L, F]
    weight = take(batch.mask)  # [B, L]
    bin_values = twohot_bins(bins)

    losses = _head_losses(model.decoder, model.reward_logits, model.cont_head, feat,
                          jax.tree_util.tree_map(take, batch.obs), take(batch.reward), take(batch.is_terminal),
                          bin_values)
    metrics = {f"wm/{name}": _masked_mean(value, weight) for name, value in losses.items()}

    if kl_steps == "all":
        post, prior_deter, kl_weight = post_log_probs, states.deter, batch.mask  # [B, T, ...]
    else:
        post, prior_deter, kl_weight = take(post_log_probs), picked.deter, weight  # [B, L, ...]
    kl, kl_metrics = kl_loss(post, model.rssm.prior_log_probs(prior_deter), kl_weight, free_bits=free_bits,
                             dyn_scale=dyn_scale, rep_scale=rep_scale)
    loss = _masked_mean(sum(losses.values()), weight) + kl
    metrics.update(kl_metrics)

    if model.window:
        multi_means = _reconstruction_losses(model, batch, embed, feat, index, weight, bin_values,
                                             reconstruction_pairing)
        metrics.update(multi_means)
        loss = loss + sum(multi_means.values())
    metrics["wm/loss"] = loss
    return loss, (states, metrics)


def kl_loss(post: jax.Array, prior: jax.Array, weight: jax.Array, *, free_bits: float, dyn_scale: float,
            rep_scale: float) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Log-probs post, prior [B, N, S, C], weight [B, N] -> (the masked mean of the dynamics and representation
    KL terms, each clipped below at `free_bits` nats, metrics)."""
    sg = jax.lax.stop_gradient
    dyn_kl = jnp.sum(categorical_kl(sg(post), prior), -1)  # [B, N] summed over latent variables
    rep_kl = jnp.sum(categorical_kl(post, sg(prior)), -1)
    loss = dyn_scale * jnp.maximum(dyn_kl, free_bits) + rep_scale * jnp.maximum(rep_kl, free_bits)
    metrics = {"wm/dyn_kl": _masked_mean(dyn_kl, weight), "wm/rep_kl": _masked_mean(rep_kl, weight),
               "wm/post_entropy": _masked_mean(-jnp.sum(jnp.exp(post) * post, (-1, -2)), weight)}
    return _masked_mean(loss, weight), metrics


def _reconstruction_losses(model: WorldModel, batch: Batch, embed: jax.Array, feat: jax.Array, index: jax.Array,
                           weight: jax.Array, bins: jax.Array, pairing: str) -> dict[str, jax.Array]:
    """The local-reconstruction heads' losses {wm/multi_*: scalar}: embed [B, T, E], the sampled steps' feat
    [B, L, F], index [B, L] and weight [B, L]."""
    length = batch.mask.shape[1]
    latent, embed_time, target_time, valid = window_pairs(index, length, model.window, pairing)
    pair_feat = jnp.concatenate([gather_time(feat, latent), gather_time(embed, embed_time)], -1)  # [B, Lw, F+E]
    at_target = lambda x: gather_time(x, target_time)  # noqa: E731
    multi = _head_losses(model.multi_decoder, model.multi_reward_head, model.multi_cont_head, pair_feat,
                         jax.tree_util.tree_map(at_target, batch.obs), at_target(batch.reward),
                         at_target(batch.is_terminal), bins)
    centre_weight = jnp.repeat(weight, model.window, axis=1)  # [B, L*w]: the entry's centre step is real
    # edge or padding targets, and padding latents (loss_indices=0 takes every step), count as zeros
    entry_weight = valid * at_target(batch.mask) * gather_time(weight, latent)
    return {f"wm/multi_{name}": _masked_mean(value * entry_weight, centre_weight) for name, value in multi.items()}


def _masked_mean(x: jax.Array, weight: jax.Array) -> jax.Array:
    return jnp.sum(x * weight) / jnp.maximum(jnp.sum(weight), 1.0)


def _bernoulli_loss(logit: jax.Array, target: jax.Array) -> jax.Array:
    return -(target * jax.nn.log_sigmoid(logit) + (1.0 - target) * jax.nn.log_sigmoid(-logit))
