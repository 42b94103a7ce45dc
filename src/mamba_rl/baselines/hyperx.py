"""HyperX (Zintgraf et al. 2021): VariBAD plus two exploration bonuses in the PPO reward.

The agent is ``VariBAD`` (``varibad.py``: the policy on the belief, the VAE, its buffer, PPO) with a bonus added to
the normalised task reward before GAE. Each iteration, before any update, every transition t of the collected
window (one meta-episode per task) is scored at the hyper-state it leads to, s+_{t+1} = (s_{t+1}, b_{t+1}), the
belief b_{t+1} being the one that includes the transition (what the policy sees next):

1. hyper-state novelty, Random Network Distillation on [s_{t+1}, belief mean, belief log-variance]: a fixed random
   target network (separate linear embeddings of the state and of the belief, ReLU, a ReLU MLP ``rnd_units``,
   ``rnd_output_dim`` outputs, every parameter multiplied by ``rnd_target_scale``) and a trained predictor (a ReLU
   MLP over the concatenated inputs); the bonus is the squared prediction error averaged over the outputs;
2. VAE error: the reward decoder's squared error on r_t from a sample of b_{t+1} and s_{t+1}.

Each bonus is divided by the running standard deviation of its own discounted return (``ppo.normalize_rewards``:
per task, reset at meta-episode ends, updated with the window before scaling it, not clipped) and weighted
(``rnd_weight``, ``vae_error_weight``); their sum is multiplied by ``bonus_weight`` = 1 - (env steps before the
iteration) / ``total_steps``, a linear anneal to 0 over training. After the PPO and VAE updates the predictor takes
``rnd_updates_per_iteration`` Adam steps, each on ``rnd_batch_size`` hyper-states: isqrt(``rnd_batch_size``)
meta-episodes drawn from the VAE's buffer (the original's RND shares it) and re-encoded with the updated encoder,
and ``rnd_batch_size`` of their (meta-episode, step) pairs drawn uniformly (the original takes isqrt steps of
each, 11 x 11 = 121 for a batch of 128).

Hyperparameters: the original point-robot (sparse) configuration (``BASELINES.md``) where it differs from
VariBAD's: bonus weights 0.01 (hyper-state) and 0.1 (VAE error), annealed; RND lr 1e-4, batch 128, output 128, nets
[256, 256] with embeddings of 64 in the target, target weights x10, one RND update per iteration, no RND input
normalisation and no bonus clipping; VAE batch 10 meta-episodes; ELBO / decode subsampling 50 / 50 (VariBAD's
default here already). Both RND networks are initialised as PyTorch's linear layers, the original's (kernel and
bias uniform in +- 1 / sqrt(fan in)). Everything else as ``VariBAD``. The original's Rooms values (bonus weights
10 / 1, KL 0.1, latent 10, ...) are a ``replace`` away. Deviations:

* VariBAD's (``varibad.py``): N tasks x one meta-episode per iteration (256 x 300 on PRN) instead of 16 processes
  x 600 steps, so ~8x fewer PPO, VAE and RND gradient steps per env step; PPO minibatches over whole
  meta-episodes; no state or latent normalisation for the policy; no pre-collection of 5000 frames before the
  first update.
* The reward decoder takes (latent, next state) as VariBAD's here; the original HyperX point-robot config also
  gives it the previous state and action.
* No pre-training iteration: the original's first update only fills the bonus normalisers and takes one RND step;
  here each window is scaled by statistics that already include it, so the first window's bonus is on scale.
* A transition that ends a sub-episode other than the last has no VAE-error bonus (its reward is not decodable
  here, ``belief.py``); its RND bonus scores the hyper-state the agent is in after it.
* The anneal spans ``total_steps`` env steps (the original's ``num_frames``): ``train_hyperx`` sets it to the
  run's budget; ``HyperX`` itself requires it.
* On the host path, a window whose first meta-episode ended early goes on in a new task (``varibad.py``): its
  steps there get no VAE-error bonus, and their RND bonus scores beliefs encoded across the task change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from mamba_rl.baselines.belief import BeliefConfig, BeliefEncoder, RewardDecoder, Transitions, sample_meta_episodes
from mamba_rl.baselines.host_path import EnvShape
from mamba_rl.baselines.ppo import RewardNormalizer, init_reward_normalizer, normalize_rewards
from mamba_rl.baselines.rollout import EpisodeStats, Trajectory
from mamba_rl.baselines.varibad import VariBAD, VariBADConfig, VariBADState
from mamba_rl.envs.core import FunctionalEnv


@dataclass(frozen=True)
class HyperXConfig(VariBADConfig):
    belief: BeliefConfig = field(default_factory=lambda: BeliefConfig(batch_tasks=10))
    total_steps: int | None = None  # env steps the bonus weights anneal over (None: train_hyperx's budget)
    rnd_weight: float = 0.01  # of the normalised hyper-state novelty bonus
    vae_error_weight: float = 0.1  # of the normalised VAE-error bonus
    rnd_lr: float = 1e-4  # Adam, the predictor's
    rnd_batch_size: int = 128  # hyper-states per RND update
    rnd_updates_per_iteration: int = 1
    rnd_units: tuple[int, ...] = (256, 256)  # hidden layers of both RND networks
    rnd_output_dim: int = 128
    rnd_embedding: int = 64  # the target's separate state and belief embeddings
    rnd_target_scale: float = 10.0  # the target's parameters are multiplied by this


# ----------------------------------------------------------------------------------------------
# Random network distillation on hyper-states
# ----------------------------------------------------------------------------------------------


def _torch_linear(in_dim: int, out_dim: int, rngs: nnx.Rngs) -> nnx.Linear:
    """A linear layer initialised as PyTorch's: kernel and bias uniform in +- 1 / sqrt(in_dim)."""
    bound = 1.0 / math.sqrt(in_dim)

    def uniform(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return nnx.Linear(in_dim, out_dim, kernel_init=uniform, bias_init=uniform, rngs=rngs)


class ReLUMLP(nnx.Module):
    def __init__(self, input_dim: int, units: Sequence[int], output_dim: int, rngs: nnx.Rngs):
        sizes = [input_dim, *units]
        self.hidden = nnx.List([_torch_linear(a, b, rngs) for a, b in zip(sizes[:-1], sizes[1:])])
        self.output = _torch_linear(sizes[-1], output_dim, rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        for layer in self.hidden:
            x = jax.nn.relu(layer(x))
        return self.output(x)


class RandomTarget(nnx.Module):
    """The fixed random network: linear embeddings of the state and of the belief, ReLU, then a ReLU MLP."""

    def __init__(self, state_dim: int, belief_dim: int, config: HyperXConfig, rngs: nnx.Rngs):
        self.state_embed = _torch_linear(state_dim, config.rnd_embedding, rngs)
        self.belief_embed = _torch_linear(belief_dim, config.rnd_embedding, rngs)
        self.body = ReLUMLP(2 * config.rnd_embedding, config.rnd_units, config.rnd_output_dim, rngs)

    def __call__(self, state: jax.Array, belief: jax.Array) -> jax.Array:
        return self.body(jax.nn.relu(jnp.concatenate([self.state_embed(state), self.belief_embed(belief)], -1)))


class RND(nnx.Module):
    """Random network distillation over hyper-states (state [..., S], belief = (mean, logvar) [..., 2L])."""

    def __init__(self, state_dim: int, belief_dim: int, config: HyperXConfig, rngs: nnx.Rngs):
        self.target = RandomTarget(state_dim, belief_dim, config, rngs)
        self.predictor = ReLUMLP(state_dim + belief_dim, config.rnd_units, config.rnd_output_dim, rngs)

    def __call__(self, state: jax.Array, belief: jax.Array) -> jax.Array:
        """The prediction error, the novelty bonus: f32[...]."""
        target = jax.lax.stop_gradient(self.target(state, belief))
        prediction = self.predictor(jnp.concatenate([state, belief], -1))
        return jnp.mean(jnp.square(prediction - target), -1)


def init_rnd(state_dim: int, belief_dim: int, config: HyperXConfig, key: jax.Array) -> tuple[nnx.GraphDef, dict]:
    """(graph, params {"target", "predictor"}) of a new RND, the target's parameters scaled by
    ``rnd_target_scale``."""
    graph, state = nnx.split(RND(state_dim, belief_dim, config, nnx.Rngs(params=key)))
    params = nnx.to_pure_dict(state)
    params["target"] = jax.tree_util.tree_map(lambda p: p * config.rnd_target_scale, params["target"])
    return graph, params


def rnd_update(graph: nnx.GraphDef, params: dict, opt_state: optax.OptState, optimizer: optax.GradientTransformation,
               state: jax.Array, belief: jax.Array) -> tuple[dict, optax.OptState, jax.Array]:
    """One optimiser step of the predictor (the target stays fixed) on hyper-states [M, S], [M, 2L]:
    ``(params, opt_state, loss)``, the loss being the mean prediction error before the step."""

    def loss_fn(predictor):
        return jnp.mean(nnx.merge(graph, {"target": params["target"], "predictor": predictor})(state, belief))

    loss, grads = jax.value_and_grad(loss_fn)(params["predictor"])
    updates, opt_state = optimizer.update(grads, opt_state, params["predictor"])
    return {**params, "predictor": optax.apply_updates(params["predictor"], updates)}, opt_state, loss


# ----------------------------------------------------------------------------------------------
# The VAE-error bonus and the anneal
# ----------------------------------------------------------------------------------------------


def beliefs_after(encoder: BeliefEncoder, transitions: Transitions) -> tuple[jax.Array, jax.Array]:
    """The belief after each transition of whole meta-episodes [B, H]: (mean, logvar), each [B, H, L]."""
    mean, logvar = encoder.meta_episode_beliefs(transitions)  # [B, H + 1, L]: the prior first
    return mean[:, 1:], logvar[:, 1:]


def decoder_error(decoder: RewardDecoder, mean: jax.Array, logvar: jax.Array, transitions: Transitions,
                  key: jax.Array) -> jax.Array:
    """The VAE-error bonus [B, H]: the squared error of each transition's reward decoded from a sample of the belief
    after it (mean, logvar [B, H, L]) and its next state; 0 where the reward is not decodable."""
    latent = mean + jnp.exp(0.5 * logvar) * jax.random.normal(key, mean.shape)  # [B, H, L]
    error = jnp.square(decoder(latent, transitions.next_states) - transitions.rewards)  # [B, H]
    return jnp.where(transitions.decodable, error, 0.0)


def bonus_weight(env_steps: jax.Array | float, total_steps: int) -> jax.Array:
    """The bonuses' anneal: 1 at the start, falling linearly to 0 at ``total_steps`` env steps (and 0 after)."""
    return jnp.clip(1.0 - jnp.asarray(env_steps, jnp.float32) / total_steps, 0.0, 1.0)


# ----------------------------------------------------------------------------------------------
# The agent
# ----------------------------------------------------------------------------------------------


class HyperXState(NamedTuple):
    varibad: VariBADState  # the policy, the VAE, their optimisers, the rollout, the buffer, the key
    rnd_params: dict  # {"target": fixed, "predictor": trained} (pure dicts)
    rnd_opt: optax.OptState  # the predictor's
    rnd_normalizer: RewardNormalizer  # of the novelty bonus's discounted return
    vae_error_normalizer: RewardNormalizer  # of the VAE-error bonus's

    @property
    def params(self) -> dict:
        """What acting needs, {"policy", "belief"} (``deterministic_step``'s params)."""
        return self.varibad.params

    @property
    def rollout(self):
        return self.varibad.rollout


class HyperX(VariBAD):
    """The HyperX agent for one env (same interface as ``RL2`` and ``VariBAD``)."""

    config: HyperXConfig

    def __init__(self, env: FunctionalEnv | EnvShape, config: HyperXConfig):
        if not config.total_steps or config.total_steps <= 0:
            raise ValueError(f"total_steps={config.total_steps}: the env steps the bonus weights anneal over must be "
                             f"given (train_hyperx sets it to the training budget)")
        super().__init__(env, config)
        self.belief_dim = 2 * config.belief.latent_dim  # (mean, logvar)
        self.rnd_graph = nnx.graphdef(nnx.eval_shape(lambda: RND(self.state_dim, self.belief_dim, config,
                                                                 nnx.Rngs(0))))
        self.rnd_optimizer = optax.adam(config.rnd_lr)

    def _init(self, key: jax.Array) -> HyperXState:
        varibad_key, rnd_key = jax.random.split(key)
        _, rnd_params = init_rnd(self.state_dim, self.belief_dim, self.config, rnd_key)
        n = self.config.num_tasks
        return HyperXState(super()._init(varibad_key), rnd_params, self.rnd_optimizer.init(rnd_params["predictor"]),
                           init_reward_normalizer(n), init_reward_normalizer(n))

    def _bonus(self, state: HyperXState, trajectory: Trajectory, transitions: Transitions, key: jax.Array):
        """The window's intrinsic reward [T, N] under the parameters before this iteration's updates, and
        (the bonus normalisers, metrics)."""
        c = self.config
        model = nnx.merge(self.belief_graph, state.params["belief"])
        mean, logvar = beliefs_after(model.encoder, transitions)  # [N, H, L]
        novelty = nnx.merge(self.rnd_graph, state.rnd_params)(transitions.next_states,
                                                               jnp.concatenate([mean, logvar], -1))  # [N, H]
        surprise = decoder_error(model.decoder, mean, logvar, transitions, key)  # [N, H]
        rnd_normalizer, novelty_scaled = normalize_rewards(state.rnd_normalizer, novelty.T, trajectory.dones,
                                                           c.ppo.gamma, jnp.inf)  # [T, N]
        vae_normalizer, surprise_scaled = normalize_rewards(state.vae_error_normalizer, surprise.T, trajectory.dones,
                                                            c.ppo.gamma, jnp.inf)  # [T, N]
        weight = bonus_weight(state.varibad.iteration.astype(jnp.float32) * self.steps_per_iteration, c.total_steps)
        bonus = weight * (c.rnd_weight * novelty_scaled + c.vae_error_weight * surprise_scaled)  # [T, N]
        decodable = transitions.decodable.astype(jnp.float32)
        metrics = {"rnd_bonus": jnp.mean(novelty), "vae_bonus": jnp.sum(surprise) / jnp.maximum(decodable.sum(), 1.0),
                   "bonus_weight": weight, "intrinsic_reward": jnp.mean(bonus)}
        return bonus, (rnd_normalizer, vae_normalizer, metrics)

    def _rnd_updates(self, rnd_params: dict, rnd_opt: optax.OptState, belief_params: dict, buffer, key: jax.Array):
        """``rnd_updates_per_iteration`` predictor steps on hyper-states re-encoded from the buffer (see the module
        docstring): (params, opt_state, mean loss)."""
        c = self.config
        encoder = nnx.merge(self.belief_graph, belief_params).encoder
        episodes = max(1, math.isqrt(c.rnd_batch_size))

        def update(carry, key):
            params, opt_state = carry
            sample_key, episode_key, step_key = jax.random.split(key, 3)
            batch = sample_meta_episodes(buffer, sample_key, episodes)  # [k, H, ...]
            mean, logvar = beliefs_after(encoder, batch)  # [k, H, L]
            episode = jax.random.randint(episode_key, (c.rnd_batch_size,), 0, episodes)  # [M]
            step = jax.random.randint(step_key, (c.rnd_batch_size,), 0, self.rollout_steps)  # [M]
            belief = jnp.concatenate([mean, logvar], -1)[episode, step]  # [M, 2L]
            params, opt_state, loss = rnd_update(self.rnd_graph, params, opt_state, self.rnd_optimizer,
                                                 batch.next_states[episode, step], belief)
            return (params, opt_state), loss

        keys = jax.random.split(key, c.rnd_updates_per_iteration)
        (rnd_params, rnd_opt), losses = jax.lax.scan(update, (rnd_params, rnd_opt), keys)
        return rnd_params, rnd_opt, jnp.mean(losses)

    def _learn(self, state: HyperXState, rollout, initial_hidden: jax.Array, trajectory: Trajectory,
               last_value: jax.Array, episodes: EpisodeStats) -> tuple[HyperXState, dict[str, jax.Array]]:
        bonus_key, rnd_key, key = jax.random.split(state.varibad.key, 3)
        varibad, metrics, (rnd_normalizer, vae_normalizer, bonus_metrics) = self._update_window(
            state.varibad._replace(key=key), rollout, initial_hidden, trajectory, last_value, episodes,
            lambda trajectory, transitions: self._bonus(state, trajectory, transitions, bonus_key))
        rnd_params, rnd_opt, rnd_loss = self._rnd_updates(state.rnd_params, state.rnd_opt, varibad.params["belief"],
                                                          varibad.buffer, rnd_key)
        next_state = HyperXState(varibad, rnd_params, rnd_opt, rnd_normalizer, vae_normalizer)
        return next_state, {**metrics, **bonus_metrics, "rnd_loss": rnd_loss}
