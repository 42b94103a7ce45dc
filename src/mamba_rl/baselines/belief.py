"""VariBAD's belief model: a recurrent VAE encoder over transitions, a reward decoder, the ELBO, a trajectory buffer.

The encoder embeds each transition's action, next state and reward (one linear layer + ReLU each), runs a GRU
over them and gives a diagonal Gaussian belief (mean, log-variance) over a task latent; the prior is the belief at
the zero hidden state. The hidden state is carried across sub-episodes and reset only at a new task. The state
includes the sub-episode-start flag (the original appends a done flag when a task has several sub-episodes).

ELBO of one whole meta-episode of H transitions: H + 1 beliefs (the prior first); from a sample of every belief the
rewards of all H transitions, past and future, are decoded from (latent, embedded next state) with a squared error
("global reconstruction"); KL(q_t || q_{t-1}) with q_{-1} = N(0, I), the previous posterior not detached. Loss per
task: the reconstruction errors summed over decode and ELBO terms plus ``kl_weight`` times the summed KL terms;
averaged over tasks. ``subsample_elbos`` / ``subsample_decodes`` draw that many ELBO terms (beliefs) and decode
targets per task uniformly with replacement (None: all), as the original allows for long horizons.

VariBAD-Local (the MAMBA paper, section 3.2: "reconstructing only a small window of 10 transitions around the
current time step"): ``decode_window`` = N > 0 decodes from belief b (the one after b transitions, which the policy
acts on at step b) only the N transitions b - N // 2 .. b + N - N // 2 - 1: centred on the step the belief acts
in, N // 2 transitions it has seen and N - N // 2 from its own step on (5 and 5 for N = 10). Centred because the
paper says "around" and contrasts it with VariBAD's decoding of past and future alike; with N = 1 it is the
one-step-ahead reconstruction of Dreamer that the paper compares with. The window is cut at the meta-episode's
edges (the targets outside it are masked, not shifted: the first and last beliefs decode fewer terms), never at
sub-episode boundaries (the belief carries across them). Each chosen belief then draws its own decode targets
from its window: ``subsample_decodes`` of them uniformly with replacement if that is fewer than N, else (and for
None) all N once, so no pair outside a window is ever drawn and the window is never oversampled.

Deviation: a transition that ends a sub-episode other than the last is not decoded (its reward is still encoded):
the functional meta-episode returns the next sub-episode's first state in its place, so the state the reward was
earned in is not stored.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import nnx

from mamba_rl.baselines.recurrent_policy import GRU


@dataclass(frozen=True)
class BeliefConfig:
    latent_dim: int = 5
    hidden_dim: int = 128  # encoder GRU
    action_embedding: int = 16
    encoder_state_embedding: int = 32  # the encoder's (the policy has its own, VariBADConfig.state_embedding)
    reward_embedding: int = 16
    decoder_units: tuple[int, ...] = (64, 32)
    decoder_state_embedding: int = 32
    kl_weight: float = 1.0
    vae_lr: float = 1e-3  # Adam, separate from the policy's
    buffer_size: int = 10_000  # whole meta-episodes kept for VAE training
    batch_tasks: int = 15  # meta-episodes per VAE update
    updates_per_iteration: int = 3
    subsample_elbos: int | None = 50
    subsample_decodes: int | None = 50
    decode_window: int = 0  # 0: decode all H transitions from every belief; N > 0: the N around it (VariBAD-Local)


class Transitions(NamedTuple):
    """Transitions of whole meta-episodes, task-major: leaves [B, H, ...]."""

    actions: jax.Array  # f32[B, H, A]: the action taken (one-hot if discrete)
    next_states: jax.Array  # f32[B, H, S]: the state it led to (with the sub-episode-start flag)
    rewards: jax.Array  # f32[B, H]
    decodable: jax.Array  # bool[B, H]: the reward can be decoded from next_states (see the module docstring)


class BeliefEncoder(nnx.Module):
    def __init__(self, state_dim: int, action_dim: int, config: BeliefConfig, rngs: nnx.Rngs):
        self.action_embed = nnx.Linear(action_dim, config.action_embedding, rngs=rngs)
        self.state_embed = nnx.Linear(state_dim, config.encoder_state_embedding, rngs=rngs)
        self.reward_embed = nnx.Linear(1, config.reward_embedding, rngs=rngs)
        inputs = config.action_embedding + config.encoder_state_embedding + config.reward_embedding
        self.gru = GRU(inputs, config.hidden_dim, rngs)
        self.mean = nnx.Linear(config.hidden_dim, config.latent_dim, rngs=rngs)
        self.logvar = nnx.Linear(config.hidden_dim, config.latent_dim, rngs=rngs)

    def transition_features(self, actions: jax.Array, next_states: jax.Array, rewards: jax.Array) -> jax.Array:
        """[..., A], [..., S], [...] -> the GRU input [..., E]."""
        parts = [self.action_embed(actions), self.state_embed(next_states), self.reward_embed(rewards[..., None])]
        return jnp.concatenate([jax.nn.relu(p) for p in parts], axis=-1)

    def belief(self, hidden: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(mean, logvar) [..., L] of the belief at hidden states [..., H]."""
        return self.mean(hidden), self.logvar(hidden)

    def step(self, hidden: jax.Array, actions, next_states, rewards, task_start: jax.Array) -> jax.Array:
        """The hidden state [N, H] after one transition, or zero (the prior's) where a new task starts."""
        updated = self.gru.step(hidden, self.transition_features(actions, next_states, rewards))
        return jnp.where(task_start[:, None], 0.0, updated)

    def meta_episode_beliefs(self, transitions: Transitions) -> tuple[jax.Array, jax.Array]:
        """The H + 1 beliefs of whole meta-episodes, prior first: (mean, logvar), each [B, H + 1, L]."""
        features = self.transition_features(transitions.actions, transitions.next_states, transitions.rewards)
        features = jnp.swapaxes(features, 0, 1)  # [H, B, E]
        batch = features.shape[1]
        zero = jnp.zeros((batch, self.gru.hidden_dim), jnp.float32)
        hiddens = self.gru.unroll(zero, features, jnp.zeros(features.shape[:2], bool))  # [H, B, Hd]
        hiddens = jnp.concatenate([zero[None], hiddens], axis=0)  # [H + 1, B, Hd]
        mean, logvar = self.belief(jnp.swapaxes(hiddens, 0, 1))
        return mean, logvar


class RewardDecoder(nnx.Module):
    """Reward from (latent, embedded next state): ReLU MLP."""

    def __init__(self, state_dim: int, config: BeliefConfig, rngs: nnx.Rngs):
        self.state_embed = nnx.Linear(state_dim, config.decoder_state_embedding, rngs=rngs)
        sizes = [config.latent_dim + config.decoder_state_embedding, *config.decoder_units]
        self.hidden = nnx.List([nnx.Linear(a, b, rngs=rngs) for a, b in zip(sizes[:-1], sizes[1:])])
        self.output = nnx.Linear(sizes[-1], 1, rngs=rngs)

    def __call__(self, latent: jax.Array, next_state: jax.Array) -> jax.Array:
        x = jnp.concatenate([latent, jax.nn.relu(self.state_embed(next_state))], axis=-1)
        for layer in self.hidden:
            x = jax.nn.relu(layer(x))
        return self.output(x)[..., 0]


class BeliefModel(nnx.Module):
    def __init__(self, state_dim: int, action_dim: int, config: BeliefConfig, rngs: nnx.Rngs):
        self.encoder = BeliefEncoder(state_dim, action_dim, config, rngs)
        self.decoder = RewardDecoder(state_dim, config, rngs)


def gaussian_kl(mean_q, logvar_q, mean_p, logvar_p) -> jax.Array:
    """KL(N(mean_q, exp(logvar_q)) || N(mean_p, exp(logvar_p))), summed over the last axis."""
    ratio = jnp.exp(logvar_q - logvar_p)
    return 0.5 * jnp.sum(logvar_p - logvar_q + ratio + jnp.square(mean_q - mean_p) * jnp.exp(-logvar_p) - 1.0, -1)


def _term_indices(key: jax.Array, batch: int, count: int, subsample: int | None) -> jax.Array:
    """Indices [B, M] into ``count`` terms: all of them, or ``subsample`` drawn with replacement per task."""
    if subsample is None:
        return jnp.broadcast_to(jnp.arange(count), (batch, count))
    return jax.random.randint(key, (batch, subsample), 0, count)


def decode_pairs(key: jax.Array, batch: int, horizon: int, config: BeliefConfig):
    """The (belief, transition) pairs the reconstruction sums over, per meta-episode of H transitions: belief
    indices [B, E] into the H + 1 beliefs, transition indices [B, E, D] (clipped into 0 .. H - 1) and whether each
    pair counts, bool[B, E, D] (False where a window reaches past the meta-episode); see the module docstring."""
    elbo_key, decode_key = jax.random.split(key)
    beliefs = _term_indices(elbo_key, batch, horizon + 1, config.subsample_elbos)  # [B, E]
    window = config.decode_window
    if window <= 0:  # global: the same targets for every belief
        targets = _term_indices(decode_key, batch, horizon, config.subsample_decodes)  # [B, D]
        targets = jnp.broadcast_to(targets[:, None], (batch, beliefs.shape[1], targets.shape[1]))  # [B, E, D]
        return beliefs, targets, jnp.ones(targets.shape, bool)
    if config.subsample_decodes is None or config.subsample_decodes >= window:
        offsets = jnp.broadcast_to(jnp.arange(window), (*beliefs.shape, window))  # [B, E, N]
    else:
        offsets = jax.random.randint(decode_key, (*beliefs.shape, config.subsample_decodes), 0, window)  # [B, E, D]
    targets = beliefs[..., None] - window // 2 + offsets  # [B, E, D]
    inside = (targets >= 0) & (targets < horizon)
    return beliefs, jnp.clip(targets, 0, horizon - 1), inside


def elbo_loss(model: BeliefModel, transitions: Transitions, key: jax.Array, config: BeliefConfig):
    """The negative ELBO averaged over the B meta-episodes, and its parts (see the module docstring)."""
    batch, horizon = transitions.rewards.shape
    sample_key, pairs_key = jax.random.split(key)
    mean, logvar = model.encoder.meta_episode_beliefs(transitions)  # [B, H + 1, L]
    prior_mean = jnp.concatenate([jnp.zeros_like(mean[:, :1]), mean[:, :-1]], axis=1)  # q_{t-1}, N(0, I) first
    prior_logvar = jnp.concatenate([jnp.zeros_like(logvar[:, :1]), logvar[:, :-1]], axis=1)
    kl = gaussian_kl(mean, logvar, prior_mean, prior_logvar)  # [B, H + 1]
    latents = mean + jnp.exp(0.5 * logvar) * jax.random.normal(sample_key, mean.shape)  # [B, H + 1, L]

    beliefs, targets, inside = decode_pairs(pairs_key, batch, horizon, config)  # [B, E], [B, E, D], [B, E, D]
    take = jax.vmap(lambda x, i: x[i])
    chosen_latents = take(latents, beliefs)  # [B, E, L]
    states, rewards = take(transitions.next_states, targets), take(transitions.rewards, targets)  # [B, E, D, (S)]
    weights = (take(transitions.decodable, targets) & inside).astype(jnp.float32)  # [B, E, D]
    latent_per_pair = jnp.broadcast_to(chosen_latents[:, :, None], (*targets.shape, chosen_latents.shape[-1]))
    squared = jnp.square(model.decoder(latent_per_pair, states) - rewards) * weights  # [B, E, D]
    reconstruction = jnp.sum(squared, axis=(1, 2))  # [B]
    kl_chosen = jnp.sum(take(kl, beliefs), axis=1)  # [B]
    loss = jnp.mean(reconstruction + config.kl_weight * kl_chosen)
    return loss, {"vae_loss": loss, "reconstruction": jnp.mean(reconstruction), "kl": jnp.mean(kl_chosen)}


# ----------------------------------------------------------------------------------------------
# Buffer of whole meta-episodes
# ----------------------------------------------------------------------------------------------


class TransitionBuffer(NamedTuple):
    transitions: Transitions  # leaves [C, H, ...]
    size: jax.Array  # int32[]: entries filled
    position: jax.Array  # int32[]: next entry to write


def init_buffer(capacity: int, horizon: int, action_dim: int, state_dim: int) -> TransitionBuffer:
    empty = Transitions(jnp.zeros((capacity, horizon, action_dim), jnp.float32),
                        jnp.zeros((capacity, horizon, state_dim), jnp.float32),
                        jnp.zeros((capacity, horizon), jnp.float32), jnp.zeros((capacity, horizon), bool))
    return TransitionBuffer(empty, jnp.array(0, jnp.int32), jnp.array(0, jnp.int32))


def add_meta_episodes(buffer: TransitionBuffer, transitions: Transitions) -> TransitionBuffer:
    """Write N meta-episodes (leaves [N, H, ...]; N <= capacity) over the oldest entries."""
    capacity = buffer.transitions.rewards.shape[0]
    count = transitions.rewards.shape[0]
    slots = (buffer.position + jnp.arange(count)) % capacity  # [N]
    stored = jax.tree_util.tree_map(lambda old, new: old.at[slots].set(new), buffer.transitions, transitions)
    return TransitionBuffer(stored, jnp.minimum(buffer.size + count, capacity).astype(jnp.int32),
                            ((buffer.position + count) % capacity).astype(jnp.int32))


def sample_meta_episodes(buffer: TransitionBuffer, key: jax.Array, count: int) -> Transitions:
    """``count`` stored meta-episodes drawn uniformly (with replacement) from the filled entries."""
    slots = jax.random.randint(key, (count,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree_util.tree_map(lambda leaf: leaf[slots], buffer.transitions)
