"""Recurrent state-space model: a LayerNorm GRU (deterministic state) with discrete stochastic latents.

State s_t = (deter h_t [D], stoch z_t [S, C] one-hot). One step:
    h_t = GRU(h_{t-1}, img_in(z_{t-1}, a_{t-1}))      prior   p(z_t | h_t)
    posterior q(z_t | h_t, e_t) with e_t the observation embedding.

Each layer over several inputs is one linear over their concatenation, as in the reference
(`networks.py: RSSM`, `GRUCell`), initialised as a whole; its input parts can also be projected one at a time
(`ConcatLinear.part`), so that the parts that do not depend on the recurrent state (the embedding and the
action) are projected for the whole sequence in one large matmul before the scan, and the prior, which depends
only on h_t, is computed after the scan.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import nnx

from mamba_rl.dreamer.dists import categorical_mode, straight_through_gumbel, straight_through_sample, unimix_logits
from mamba_rl.dreamer.nets import ConcatLinear, NormDense, hidden_init, norm


class LatentState(NamedTuple):
    deter: jax.Array  # [..., D]
    stoch: jax.Array  # [..., S, C] one-hot (straight-through)


def features(state: LatentState) -> jax.Array:
    """[..., D], [..., S, C] -> [..., S*C + D]: the input of every head."""
    stoch = state.stoch.reshape(*state.stoch.shape[:-2], -1)
    return jnp.concatenate([stoch, state.deter], -1)


class RSSM(nnx.Module):
    def __init__(self, embed_dim: int, action_dim: int, *, deter: int, hidden: int, stoch: int, classes: int,
                 unimix: float, init: str = "reference", dtype=jnp.float32, rngs: nnx.Rngs):
        """dtype: the matmul dtype (float32, or DreamerV3's bfloat16); states, norms and log-probs stay float32.
        init: 'reference' or 'lecun' (see `nets`)."""
        self.deter_dim, self.stoch_dim, self.classes, self.unimix = deter, stoch, classes, unimix
        flat = stoch * classes
        # img_in: [z, a] -> hidden
        self.img_in = ConcatLinear((flat, action_dim), hidden, init=init, dtype=dtype, rngs=rngs)
        self.img_in_norm = norm(hidden, rngs=rngs)
        # LayerNorm GRU: [x, h] -> (reset, candidate, update)
        self.gru = ConcatLinear((hidden, deter), 3 * deter, init=init, dtype=dtype, rngs=rngs)
        self.gru_norm = norm(3 * deter, rngs=rngs)
        # prior: h -> logits
        self.prior_hidden = NormDense(deter, hidden, init=init, dtype=dtype, rngs=rngs)
        self.prior_out = nnx.Linear(hidden, flat, kernel_init=hidden_init(init), dtype=dtype, rngs=rngs)
        # posterior: [h, e] -> logits
        self.post_in = ConcatLinear((deter, embed_dim), hidden, init=init, dtype=dtype, rngs=rngs)
        self.post_norm = norm(hidden, rngs=rngs)
        self.post_out = nnx.Linear(hidden, flat, kernel_init=hidden_init(init), dtype=dtype, rngs=rngs)
        self.initial_deter = nnx.Param(jnp.zeros((deter,)))  # learned initial state, tanh-squashed

    # ----- pieces -----
    def _gru(self, deter: jax.Array, x: jax.Array) -> jax.Array:
        parts = self.gru_norm(self.gru(x, deter))
        reset, cand, update = jnp.split(parts, 3, -1)
        reset = jax.nn.sigmoid(reset)
        cand = jnp.tanh(reset * cand)
        update = jax.nn.sigmoid(update - 1.0)  # bias -1: lean towards keeping the state early in training
        return update * cand + (1.0 - update) * deter

    def _img_in(self, stoch: jax.Array, action_proj: jax.Array) -> jax.Array:
        flat = stoch.reshape(*stoch.shape[:-2], -1)
        return jax.nn.silu(self.img_in_norm(self.img_in.part(0, flat) + action_proj))

    def project_action(self, action: jax.Array) -> jax.Array:
        """The action's part of img_in: [..., A] -> [..., hidden]."""
        return self.img_in.part(1, action)

    def project_embed(self, embed: jax.Array) -> jax.Array:
        """The embedding's part of the posterior layer: [..., E] -> [..., hidden]."""
        return self.post_in.part(1, embed)

    def _to_log_probs(self, logits: jax.Array) -> jax.Array:
        logits = logits.astype(jnp.float32).reshape(*logits.shape[:-1], self.stoch_dim, self.classes)
        return unimix_logits(logits, self.unimix)

    def prior_log_probs(self, deter: jax.Array) -> jax.Array:
        """[..., D] -> [..., S, C]"""
        return self._to_log_probs(self.prior_out(self.prior_hidden(deter)))

    def _post_log_probs(self, deter: jax.Array, embed_proj: jax.Array) -> jax.Array:
        hidden = jax.nn.silu(self.post_norm(self.post_in.part(0, deter) + embed_proj))
        return self._to_log_probs(self.post_out(hidden))

    def initial_state(self, batch_shape: tuple[int, ...]) -> LatentState:
        deter = jnp.tanh(self.initial_deter[...])
        stoch = categorical_mode(self.prior_log_probs(deter))
        return LatentState(jnp.broadcast_to(deter, (*batch_shape, self.deter_dim)),
                           jnp.broadcast_to(stoch, (*batch_shape, self.stoch_dim, self.classes)))

    # ----- steps -----
    def img_step(self, state: LatentState, action: jax.Array, key: jax.Array) -> LatentState:
        """Prior step used in imagination: [N, ...] -> [N, ...]."""
        deter = self._gru(state.deter, self._img_in(state.stoch, self.project_action(action)))
        log_probs = self.prior_log_probs(deter)
        stoch = straight_through_sample(key, log_probs)
        return LatentState(deter, stoch)

    def obs_step(self, state: LatentState, prev_action: jax.Array, embed: jax.Array, is_first: jax.Array,
                 key: jax.Array) -> LatentState:
        """Posterior step used when acting: resets to the initial state where is_first [N]."""
        state, prev_action = self._reset(state, prev_action, is_first)
        deter = self._gru(state.deter, self._img_in(state.stoch, self.project_action(prev_action)))
        log_probs = self._post_log_probs(deter, self.project_embed(embed))
        return LatentState(deter, straight_through_sample(key, log_probs))

    def _reset(self, state: LatentState, prev_action: jax.Array, is_first: jax.Array):
        init = self.initial_state(is_first.shape)
        keep = ~is_first
        state = LatentState(jnp.where(keep[..., None], state.deter, init.deter),
                            jnp.where(keep[..., None, None], state.stoch, init.stoch))
        return state, prev_action * keep[..., None]

    def observe(self, embed: jax.Array, prev_action: jax.Array, is_first: jax.Array, key: jax.Array,
                unroll: int = 1) -> tuple[LatentState, jax.Array]:
        """Posterior over a whole sequence, starting from the initial state.

        embed [B, T, E], prev_action [B, T, A], is_first [B, T] -> (states [B, T, ...], post log-probs [B, T, S, C]).
        The state is reset only where is_first is set, never elsewhere (sub-episode boundaries carry it on).
        """
        batch, length = is_first.shape
        prev_action = prev_action * (~is_first)[..., None]
        action_proj = self.project_action(prev_action)  # [B, T, H]
        embed_proj = self.project_embed(embed)  # [B, T, H]
        gumbel = jax.random.gumbel(key, (length, batch, self.stoch_dim, self.classes))  # [T, B, S, C]
        init = self.initial_state((batch,))

        def step(state: LatentState, inputs):
            action_proj_t, embed_proj_t, is_first_t, gumbel_t = inputs
            keep = ~is_first_t
            deter = jnp.where(keep[:, None], state.deter, init.deter)
            stoch = jnp.where(keep[:, None, None], state.stoch, init.stoch)
            deter = self._gru(deter, self._img_in(stoch, action_proj_t))
            log_probs = self._post_log_probs(deter, embed_proj_t)
            stoch = straight_through_gumbel(log_probs, gumbel_t)
            return LatentState(deter, stoch), (deter, stoch, log_probs)

        time_major = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731
        inputs = (time_major(action_proj), time_major(embed_proj), time_major(is_first), gumbel)
        _, (deter, stoch, log_probs) = jax.lax.scan(step, init, inputs, unroll=unroll)
        states = LatentState(time_major(deter), time_major(stoch))  # [B, T, ...]
        return states, time_major(log_probs)

