"""VariBAD (Zintgraf et al. 2019): a belief VAE (``belief.py``) and a PPO policy on its belief.

The policy is feed-forward over (state, belief mean, belief log-variance), the state being the inner observation
with the sub-episode-start flag; the belief comes from the VAE encoder, whose hidden state runs through the whole
meta-episode and resets only at a new task. The RL loss does not reach the encoder: the beliefs are computed once
per iteration, before the PPO update, and enter it as data. The VAE has its own Adam and trains on a buffer of
whole meta-episodes, ``updates_per_iteration`` batches after each PPO update.

``VariBAD.train_iterations(state, n)`` is one jitted ``jax.lax.scan`` over n iterations of (collect N tasks x H
steps, add them to the buffer, PPO update, VAE updates); the interface is RL2's (``trainer.train_agent``), the host
path for an env without a functional form too (``host_path``: the same updates, ``learn``, on windows collected there).
VariBAD-Local (the MAMBA paper's variant that decodes only a window of transitions around each belief) is
``VariBADConfig().replace(decode_window=10)`` (``belief.py``); HyperX (``hyperx.py``) builds on this class.

Hyperparameters: the original point-robot configuration (``BASELINES.md``): policy [128, 128, 128] tanh over state
and latent embeddings of 64 (tanh), GRU 128, latent 5, embeddings action 16 / state 32 / reward 16, reward decoder
[64, 32], KL weight 1, VAE lr 1e-3, buffer 10k meta-episodes, VAE batch 15, 3 VAE updates per iteration; PPO as
RL2's (lr 7e-4, clip 0.1, 2 epochs, 8 minibatches, entropy 1e-3, gamma 0.99, GAE lambda 0.9, grad clip 0.5).
Deviations: N tasks x H steps per iteration (256 x 300) instead of 16 x 200 (the gradient steps per env step are
fewer, as RL2's); minibatches over tasks (whole meta-episodes) rather than over single steps; 50 ELBO terms and
50 decode targets subsampled per meta-episode (the HyperX point-robot values; the original VariBAD decodes all);
no state or latent normalisation for the policy (rewards are normalised); one window per meta-episode is assumed
(``rollout_steps`` = H; the functional envs never end a sub-episode early). On the host path a meta-episode can end
before H steps (a physics env that terminates a sub-episode early); the window then goes on with a new task, which
PPO and the policy's belief handle as a task start, but the VAE stores the window as one sequence: its transitions
after the first meta-episode are encoded and not decoded (``first_meta_episode``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from mamba_rl.baselines.belief import (
    BeliefConfig,
    BeliefModel,
    TransitionBuffer,
    Transitions,
    add_meta_episodes,
    elbo_loss,
    init_buffer,
    sample_meta_episodes,
)
from mamba_rl.baselines.host_path import EnvShape, HostRollout
from mamba_rl.baselines.hyperparameters import replace_by_name
from mamba_rl.baselines.ppo import (
    PPOBatch,
    PPOConfig,
    RewardNormalizer,
    check_minibatches,
    init_reward_normalizer,
    make_optimizer,
    ppo_update,
    window_metrics,
    window_targets,
)
from mamba_rl.baselines.recurrent_policy import Categorical, Gaussian, MLPHead, env_action
from mamba_rl.baselines.rollout import EpisodeStats, PolicyObservation, RolloutState, Trajectory, collect, start_rollout
from mamba_rl.envs.core import FunctionalEnv
from mamba_rl.envs.meta import MetaEpisodeFn


@dataclass(frozen=True)
class VariBADConfig:
    num_tasks: int = 256
    policy_units: tuple[int, ...] = (128, 128, 128)
    state_embedding: int = 64
    latent_embedding: int = 64
    belief: BeliefConfig = field(default_factory=BeliefConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)

    def replace(self, **changes: Any) -> "VariBADConfig":
        """A copy with fields changed; PPO and belief fields may be given by name (``lr=...``, ``kl_weight=...``)."""
        return replace_by_name(self, **changes)


# bonus_fn(trajectory [T, N], its meta-episodes [N, H]) -> (intrinsic reward [T, N], aux): see _update_window
BonusFn = Callable[[Trajectory, Transitions], tuple[jax.Array, Any]]


class VariBADState(NamedTuple):
    params: dict  # {"policy": ..., "belief": ...} (pure dicts)
    policy_opt: optax.OptState
    belief_opt: optax.OptState
    rollout: RolloutState | HostRollout  # a RolloutState's carry: the encoder's hidden state [N, H]
    reward_normalizer: RewardNormalizer
    buffer: TransitionBuffer
    key: jax.Array
    iteration: jax.Array  # int32[]


def first_meta_episode(trajectory: Trajectory) -> jax.Array:
    """bool[N, T]: the window's steps before its second task start (all of them when it holds one meta-episode)."""
    return jnp.swapaxes(jnp.cumsum(trajectory.observations.task_start, axis=0) <= 1, 0, 1)


class BeliefPolicy(nnx.Module):
    """Actor and critic MLPs over shared tanh embeddings of the state and of the belief (mean, logvar)."""

    def __init__(self, state_dim: int, latent_dim: int, action_dim: int, discrete: bool, config: VariBADConfig,
                 rngs: nnx.Rngs):
        self.discrete = discrete
        self.state_embed = nnx.Linear(state_dim, config.state_embedding, rngs=rngs)
        self.belief_embed = nnx.Linear(2 * latent_dim, config.latent_embedding, rngs=rngs)
        width = config.state_embedding + config.latent_embedding
        units: Sequence[int] = config.policy_units
        self.actor = MLPHead(width, units, action_dim, 0.01, rngs)
        self.critic = MLPHead(width, units, 1, 1.0, rngs)
        self.log_std = nnx.Param(jnp.zeros(action_dim)) if not discrete else None

    def __call__(self, state, belief_mean, belief_logvar) -> tuple[Gaussian | Categorical, jax.Array]:
        belief = jnp.concatenate([belief_mean, belief_logvar], axis=-1)
        x = jnp.concatenate([jnp.tanh(self.state_embed(state)), jnp.tanh(self.belief_embed(belief))], axis=-1)
        actor_out = self.actor(x)
        dist = Categorical(actor_out) if self.discrete else Gaussian(actor_out, self.log_std[...])
        return dist, self.critic(x)[..., 0]


class VariBAD:
    """The VariBAD agent for one env (same interface as ``RL2``)."""

    def __init__(self, env: FunctionalEnv | EnvShape, config: VariBADConfig = VariBADConfig()):
        self.env, self.config = env, config
        self.functional = isinstance(env, FunctionalEnv)
        self.meta_fn = MetaEpisodeFn(env, reward_in_obs=True, time_in_obs=False)
        self.rollout_steps = self.meta_fn.meta_episode_length  # one whole meta-episode per task per window
        check_minibatches(config.num_tasks, config.ppo)
        if config.num_tasks > config.belief.buffer_size:
            raise ValueError(f"buffer_size={config.belief.buffer_size} must hold one iteration's "
                             f"{config.num_tasks} meta-episodes")
        self.state_dim = env.obs_dim + 1  # the inner observation and the sub-episode-start flag
        graphs = nnx.eval_shape(lambda: self._modules(nnx.Rngs(0)))
        self.policy_graph, self.belief_graph = (nnx.graphdef(m) for m in graphs)
        self.policy_optimizer = make_optimizer(config.ppo)
        self.belief_optimizer = optax.adam(config.belief.vae_lr)
        self.init = jax.jit(self._init)
        self.train_iterations = jax.jit(self._train_iterations, static_argnames=("num_iterations",),
                                        donate_argnums=(0,))
        self.learn = jax.jit(self._learn, donate_argnums=(0,))

    @property
    def steps_per_iteration(self) -> int:
        return self.config.num_tasks * self.rollout_steps

    def _modules(self, rngs: nnx.Rngs) -> tuple[BeliefPolicy, BeliefModel]:
        c, env = self.config, self.env
        policy = BeliefPolicy(self.state_dim, c.belief.latent_dim, env.action_dim, env.discrete, c, rngs)
        return policy, BeliefModel(self.state_dim, env.action_dim, c.belief, rngs)

    def initial_carry(self, num_tasks: int) -> jax.Array:
        return jnp.zeros((num_tasks, self.config.belief.hidden_dim), jnp.float32)  # [N, H]

    # -- views of an observation ----------------------------------------------------------------

    def state_of(self, observation: PolicyObservation) -> jax.Array:
        """[inner observation, sub-episode-start flag]: f32[..., S]."""
        flag = observation.sub_episode_start.astype(jnp.float32)[..., None]
        return jnp.concatenate([observation.obs[..., : self.env.obs_dim], flag], axis=-1)

    def reward_of(self, observation: PolicyObservation) -> jax.Array:
        return observation.obs[..., self.env.obs_dim]  # the meta observation's last-reward feature

    def transitions_of(self, rewards: jax.Array, next_observations: PolicyObservation) -> Transitions:
        """A window of whole meta-episodes (time-major [H, N]) as buffer entries [N, H, ...]."""
        task_major = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731
        return Transitions(task_major(next_observations.prev_action), task_major(self.state_of(next_observations)),
                           task_major(rewards), task_major(~next_observations.sub_episode_start))

    # -- acting ---------------------------------------------------------------------------------

    def belief_step(self, belief_params, hidden: jax.Array, observation: PolicyObservation):
        """Fold the transition that led to ``observation`` into the belief: (hidden [N, H], (mean, logvar))."""
        encoder = nnx.merge(self.belief_graph, belief_params).encoder
        hidden = encoder.step(hidden, observation.prev_action, self.state_of(observation), self.reward_of(observation),
                              observation.task_start)
        return hidden, encoder.belief(hidden)

    def _act(self, params, hidden, observation):
        hidden, (mean, logvar) = self.belief_step(params["belief"], hidden, observation)
        mean, logvar = jax.lax.stop_gradient(mean), jax.lax.stop_gradient(logvar)
        policy = nnx.merge(self.policy_graph, params["policy"])
        dist, value = policy(self.state_of(observation), mean, logvar)
        return hidden, dist, value

    def policy_step(self, params, hidden: jax.Array, observation: PolicyObservation, key: jax.Array):
        hidden, dist, value = self._act(params, hidden, observation)
        action = dist.sample(key)
        return hidden, action, env_action(action, self.env.discrete), dist.log_prob(action), value

    def deterministic_step(self, params, hidden: jax.Array, observation: PolicyObservation):
        hidden, dist, _ = self._act(params, hidden, observation)
        return hidden, env_action(dist.mode(), self.env.discrete)

    def _window_beliefs(self, belief_params, initial_hidden, observations: PolicyObservation):
        """The belief the policy saw at each step of a window [T, N]: (mean, logvar), each [T, N, L]."""
        def step(hidden, observation):
            hidden, belief = self.belief_step(belief_params, hidden, observation)
            return hidden, belief
        _, (mean, logvar) = jax.lax.scan(step, initial_hidden, observations)
        return mean, logvar

    def evaluate_actions(self, policy_params, _unused_carry, inputs, actions):
        """PPO's view: inputs = (observations, belief mean, belief logvar), all [T, B, ...]."""
        observations, mean, logvar = inputs
        dist, values = nnx.merge(self.policy_graph, policy_params)(self.state_of(observations), mean, logvar)
        return dist.log_prob(actions), dist.entropy(), values

    # -- training -------------------------------------------------------------------------------

    def _init(self, key: jax.Array) -> VariBADState:
        params_key, rollout_key, key = jax.random.split(key, 3)
        policy, belief = self._modules(nnx.Rngs(params=params_key))
        params = {"policy": nnx.to_pure_dict(nnx.state(policy)), "belief": nnx.to_pure_dict(nnx.state(belief))}
        n = self.config.num_tasks
        buffer = init_buffer(self.config.belief.buffer_size, self.rollout_steps, self.env.action_dim,
                             self.state_dim)
        rollout = start_rollout(self.meta_fn, n, rollout_key, self.initial_carry(n)) if self.functional else \
            HostRollout(rollout_key)
        return VariBADState(params, self.policy_optimizer.init(params["policy"]),
                            self.belief_optimizer.init(params["belief"]), rollout, init_reward_normalizer(n), buffer,
                            key, jnp.array(0, jnp.int32))

    def _belief_updates(self, belief_params, belief_opt, buffer: TransitionBuffer, key: jax.Array):
        config = self.config.belief

        def loss_fn(params, batch, key):
            return elbo_loss(nnx.merge(self.belief_graph, params), batch, key, config)

        def update(carry, key):
            params, opt_state = carry
            sample_key, loss_key = jax.random.split(key)
            batch = sample_meta_episodes(buffer, sample_key, config.batch_tasks)
            (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch, loss_key)
            updates, opt_state = self.belief_optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), metrics

        keys = jax.random.split(key, config.updates_per_iteration)
        (belief_params, belief_opt), metrics = jax.lax.scan(update, (belief_params, belief_opt), keys)
        return belief_params, belief_opt, jax.tree_util.tree_map(jnp.mean, metrics)

    def _iteration(self, state: VariBADState, _) -> tuple[VariBADState, dict[str, jax.Array]]:
        """Collect a window of the functional env, then ``_learn`` (HyperX's state reads as this one here)."""
        rollout, trajectory, last_value, episodes = collect(self.meta_fn, self.policy_step, state.params,
                                                            state.rollout, self.rollout_steps)
        return self._learn(state, rollout, state.rollout.carry, trajectory, last_value, episodes)

    def _learn(self, state: VariBADState, rollout: RolloutState | HostRollout, initial_hidden: jax.Array,
               trajectory: Trajectory, last_value: jax.Array, episodes: EpisodeStats):
        """The updates on a collected window [T, N] (either path's), ``initial_hidden`` [N, H] the encoder's state
        before its first step: (the state after them, with ``rollout``, the one after the window; metrics)."""
        state, metrics, _ = self._update_window(state, rollout, initial_hidden, trajectory, last_value, episodes)
        return state, metrics

    def _update_window(self, state: VariBADState, rollout: RolloutState | HostRollout, initial_hidden: jax.Array,
                       trajectory: Trajectory, last_value: jax.Array, episodes: EpisodeStats,
                       bonus_fn: BonusFn | None = None):
        """One iteration's updates after its window: store it, PPO update, VAE updates: ``(state, metrics, aux)``.

        ``bonus_fn(trajectory, transitions) -> (bonus [T, N], aux)``, given, adds an intrinsic reward to the
        normalised task reward before GAE (HyperX); it sees the window before any update (aux is None without it).
        """
        ppo = self.config.ppo
        key, ppo_key, vae_key = jax.random.split(state.key, 3)
        transitions = self.transitions_of(trajectory.rewards, trajectory.next_observations)  # [N, H, ...]
        transitions = transitions._replace(decodable=transitions.decodable & first_meta_episode(trajectory))
        buffer = add_meta_episodes(state.buffer, transitions)
        bonus, aux = bonus_fn(trajectory, transitions) if bonus_fn is not None else (None, None)
        normalizer, advantages, returns = window_targets(state.reward_normalizer, trajectory.rewards, trajectory.values,
                                                         trajectory.dones, last_value, ppo, bonus)
        mean, logvar = self._window_beliefs(state.params["belief"], initial_hidden, trajectory.observations)
        batch = PPOBatch((trajectory.observations, mean, logvar), jnp.zeros((self.config.num_tasks, 1)),
                         trajectory.actions, trajectory.log_probs, trajectory.values, advantages, returns)
        policy_params, policy_opt, metrics = ppo_update(state.params["policy"], state.policy_opt,
                                                        self.policy_optimizer, self.evaluate_actions, batch, ppo_key,
                                                        ppo)
        belief_params, belief_opt, vae_metrics = self._belief_updates(state.params["belief"], state.belief_opt,
                                                                      buffer, vae_key)
        metrics = {**metrics, **vae_metrics, **window_metrics(episodes, returns, trajectory.values, normalizer)}
        params = {"policy": policy_params, "belief": belief_params}
        return VariBADState(params, policy_opt, belief_opt, rollout, normalizer, buffer, key,
                            state.iteration + 1), metrics, aux

    def _train_iterations(self, state: VariBADState, num_iterations: int):
        return jax.lax.scan(self._iteration, state, None, length=num_iterations)
