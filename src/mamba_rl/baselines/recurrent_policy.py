"""The GRU actor-critic of the recurrent baselines, and its action distributions.

One GRU over the policy's per-step input, whose hidden state feeds two separate tanh MLP heads: the actor (action
mean, or logits for a discrete env) and the critic (a scalar value). The hidden state is reset to zero exactly
where ``task_start`` is set (the first step of a new meta-episode), never at a sub-episode boundary.

Continuous actions: a diagonal Gaussian with a learned state-independent log-std; the sample is what the loss
scores and the env receives it clipped to [-1, 1] (the project's action convention). Discrete: a categorical.

Initialisation (not fixed by the original baselines' specification): orthogonal kernels (gain sqrt(2) in the
heads' hidden layers, 0.01 on the actor's output, 1 on the critic's; the GRU's recurrent kernel orthogonal per
gate, its input kernel Glorot-uniform), zero biases, log-std 0.

The GRU is PyTorch's (reset gate applied to the recurrent projection including its bias). For speed the input
projection of a whole sequence is one matmul before the scan; only ``h @ W_h`` runs step by step.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
from flax import nnx

_LOG_2PI = math.log(2.0 * math.pi)


class Gaussian(NamedTuple):
    mean: jax.Array  # [..., A]
    log_std: jax.Array  # [A]

    def sample(self, key: jax.Array) -> jax.Array:
        return self.mean + jnp.exp(self.log_std) * jax.random.normal(key, self.mean.shape)

    def log_prob(self, action: jax.Array) -> jax.Array:
        z = (action - self.mean) * jnp.exp(-self.log_std)
        return jnp.sum(-0.5 * jnp.square(z) - self.log_std - 0.5 * _LOG_2PI, axis=-1)  # [...]

    def entropy(self) -> jax.Array:
        per_dim = jnp.broadcast_to(0.5 + 0.5 * _LOG_2PI + self.log_std, self.mean.shape)
        return jnp.sum(per_dim, axis=-1)  # [...]

    def mode(self) -> jax.Array:
        return self.mean


class Categorical(NamedTuple):
    logits: jax.Array  # [..., A]

    def sample(self, key: jax.Array) -> jax.Array:
        return jax.random.categorical(key, self.logits).astype(jnp.int32)

    def log_prob(self, action: jax.Array) -> jax.Array:
        log_p = jax.nn.log_softmax(self.logits)
        return jnp.take_along_axis(log_p, action[..., None].astype(jnp.int32), axis=-1)[..., 0]  # [...]

    def entropy(self) -> jax.Array:
        log_p = jax.nn.log_softmax(self.logits)
        return -jnp.sum(jnp.exp(log_p) * log_p, axis=-1)

    def mode(self) -> jax.Array:
        return jnp.argmax(self.logits, axis=-1).astype(jnp.int32)


def env_action(action: jax.Array, discrete: bool) -> jax.Array:
    """The action the env receives: a discrete index as is; a continuous sample clipped to [-1, 1]."""
    return action if discrete else jnp.clip(action, -1.0, 1.0)


def _gru_step_with_gates(hidden: jax.Array, input_gates: jax.Array, recurrent_kernel: jax.Array,
                         recurrent_bias: jax.Array):
    """One GRU step from the input's precomputed gate projections [B, 3H]: (next hidden [B, H], the gates it
    used: reset, update, candidate, h_new, each [B, H])."""
    recurrent_gates = hidden @ recurrent_kernel + recurrent_bias  # [B, 3H]
    x_reset, x_update, x_new = jnp.split(input_gates, 3, axis=-1)
    h_reset, h_update, h_new = jnp.split(recurrent_gates, 3, axis=-1)
    reset = jax.nn.sigmoid(x_reset + h_reset)
    update = jax.nn.sigmoid(x_update + h_update)
    candidate = jnp.tanh(x_new + reset * h_new)
    return (1.0 - update) * candidate + update * hidden, (reset, update, candidate, h_new)


def gru_cell(hidden: jax.Array, input_gates: jax.Array, recurrent_kernel: jax.Array, recurrent_bias: jax.Array):
    """One GRU step from the input's precomputed gate projections [B, 3H]: the next hidden state [B, H]."""
    return _gru_step_with_gates(hidden, input_gates, recurrent_kernel, recurrent_bias)[0]


def _gru_scan(initial_hidden, input_gates, task_start, recurrent_kernel, recurrent_bias):
    """The forward unroll: (hiddens [T, B, H], the gates each step used: reset, update, candidate, h_new)."""

    def step(hidden, step_inputs):
        gates, starts = step_inputs
        hidden = jnp.where(starts[:, None], 0.0, hidden)  # [B, H]
        hidden, used = _gru_step_with_gates(hidden, gates, recurrent_kernel, recurrent_bias)
        return hidden, (hidden, *used)

    _, (hiddens, *gates) = jax.lax.scan(step, initial_hidden, (input_gates, task_start))
    return hiddens, tuple(gates)


@jax.custom_vjp
def gru_unroll(initial_hidden, input_gates, task_start, recurrent_kernel, recurrent_bias):
    """Hidden states [T, B, H] from ``initial_hidden`` [B, H] and the inputs' gate projections [T, B, 3H], the
    state zeroed where ``task_start`` [T, B] is set (before that step's update).

    Same values as stepping ``gru_cell``; its gradient is hand-written: the reverse scan carries only the hidden
    state's cotangent (one [B, 3H] x [3H, H] matmul per step), and the recurrent kernel's gradient is one
    [H, T * B] x [T * B, 3H] matmul after it, instead of an accumulation at every step."""
    return _gru_scan(initial_hidden, input_gates, task_start, recurrent_kernel, recurrent_bias)[0]


def _gru_unroll_forward(initial_hidden, input_gates, task_start, recurrent_kernel, recurrent_bias):
    hiddens, gates = _gru_scan(initial_hidden, input_gates, task_start, recurrent_kernel, recurrent_bias)
    return hiddens, (initial_hidden, hiddens, gates, task_start, recurrent_kernel)


def _gru_unroll_backward(residuals, d_hiddens):
    initial_hidden, hiddens, (reset, update, candidate, h_new), task_start, recurrent_kernel = residuals
    previous = jnp.concatenate([initial_hidden[None], hiddens[:-1]], axis=0)  # [T, B, H]
    previous = jnp.where(task_start[..., None], 0.0, previous)  # the state each step started from
    kernel_t = recurrent_kernel.T  # [3H, H]

    def step(d_next, step_inputs):
        d_out, reset, update, candidate, h_new, previous, starts = step_inputs
        d_hidden = d_out + d_next  # [B, H]
        d_candidate_pre = d_hidden * (1.0 - update) * (1.0 - jnp.square(candidate))
        d_update_pre = d_hidden * (previous - candidate) * update * (1.0 - update)
        d_reset_pre = d_candidate_pre * h_new * reset * (1.0 - reset)
        d_recurrent_gates = jnp.concatenate([d_reset_pre, d_update_pre, d_candidate_pre * reset], axis=-1)
        d_input_gates = jnp.concatenate([d_reset_pre, d_update_pre, d_candidate_pre], axis=-1)  # [B, 3H]
        d_previous = d_hidden * update + d_recurrent_gates @ kernel_t
        return jnp.where(starts[:, None], 0.0, d_previous), (d_recurrent_gates, d_input_gates)

    sequences = (d_hiddens, reset, update, candidate, h_new, previous, task_start)
    d_initial, (d_recurrent_gates, d_input_gates) = jax.lax.scan(
        step, jnp.zeros_like(initial_hidden), sequences, reverse=True)
    d_kernel = jnp.einsum("tbh,tbg->hg", previous, d_recurrent_gates)  # [H, 3H]
    return d_initial, d_input_gates, None, d_kernel, d_recurrent_gates.sum(axis=(0, 1))


gru_unroll.defvjp(_gru_unroll_forward, _gru_unroll_backward)


class GRU(nnx.Module):
    def __init__(self, input_dim: int, hidden_dim: int, rngs: nnx.Rngs):
        self.hidden_dim = hidden_dim
        self.input_kernel = nnx.Param(nnx.initializers.glorot_uniform()(rngs.params(), (input_dim, 3 * hidden_dim)))
        orthogonal = nnx.initializers.orthogonal()
        gates = [orthogonal(rngs.params(), (hidden_dim, hidden_dim)) for _ in range(3)]
        self.recurrent_kernel = nnx.Param(jnp.concatenate(gates, axis=1))  # [H, 3H]
        self.input_bias = nnx.Param(jnp.zeros(3 * hidden_dim))
        self.recurrent_bias = nnx.Param(jnp.zeros(3 * hidden_dim))

    def input_gates(self, inputs: jax.Array) -> jax.Array:
        return inputs @ self.input_kernel[...] + self.input_bias[...]  # [..., 3H]

    def step(self, hidden: jax.Array, inputs: jax.Array) -> jax.Array:
        return gru_cell(hidden, self.input_gates(inputs), self.recurrent_kernel[...], self.recurrent_bias[...])

    def unroll(self, initial_hidden: jax.Array, inputs: jax.Array, task_start: jax.Array) -> jax.Array:
        """Hidden states [T, B, H] over inputs [T, B, X] from ``initial_hidden`` [B, H], zeroed where
        ``task_start`` [T, B] is set (before that step's update)."""
        return gru_unroll(initial_hidden, self.input_gates(inputs), task_start, self.recurrent_kernel[...],
                          self.recurrent_bias[...])


class MLPHead(nnx.Module):
    """tanh hidden layers, then a linear output."""

    def __init__(self, input_dim: int, units: Sequence[int], output_dim: int, output_gain: float, rngs: nnx.Rngs):
        sizes = [input_dim, *units]
        self.hidden = nnx.List([
            nnx.Linear(a, b, kernel_init=nnx.initializers.orthogonal(math.sqrt(2.0)), rngs=rngs)
            for a, b in zip(sizes[:-1], sizes[1:])
        ])
        self.output = nnx.Linear(sizes[-1], output_dim, kernel_init=nnx.initializers.orthogonal(output_gain),
                                 rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        for layer in self.hidden:
            x = jnp.tanh(layer(x))
        return self.output(x)


class RecurrentActorCritic(nnx.Module):
    def __init__(self, input_dim: int, action_dim: int, discrete: bool, hidden_dim: int,
                 head_units: Sequence[int], rngs: nnx.Rngs):
        self.discrete = discrete
        self.hidden_dim = hidden_dim
        self.gru = GRU(input_dim, hidden_dim, rngs)
        self.actor = MLPHead(hidden_dim, head_units, action_dim, 0.01, rngs)
        self.critic = MLPHead(hidden_dim, head_units, 1, 1.0, rngs)
        self.log_std = nnx.Param(jnp.zeros(action_dim)) if not discrete else None

    def heads(self, hidden: jax.Array) -> tuple[Gaussian | Categorical, jax.Array]:
        """(action distribution over [...], value [...]) from hidden states [..., H]."""
        actor_out = self.actor(hidden)
        dist = Categorical(actor_out) if self.discrete else Gaussian(actor_out, self.log_std[...])
        return dist, self.critic(hidden)[..., 0]
