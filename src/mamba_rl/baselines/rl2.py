"""RL2 (Duan et al. 2016): a GRU policy trained by recurrent PPO, one compiled loop over a functional env.

The policy's input at step t is (the observation, the previous action the env received, the previous reward, the
sub-episode-start flag): the meta-episode observation already carries the last reward (``MetaEpisodeFn`` with
``reward_in_obs``), and ``rollout.PolicyObservation`` adds the previous action and the flag. The GRU's hidden
state runs through the whole meta-episode (K sub-episodes) and resets only at a new task; RL gradients flow
through it (full backpropagation through the T-step window), and the hidden states are recomputed in every
PPO epoch. Advantages run over the whole meta-episode: a sub-episode end is not a ``done``.

``RL2.train_iterations(state, n)`` is ONE jitted ``jax.lax.scan`` over n iterations, each collecting T steps of
N parallel tasks (T = H by default: one whole meta-episode per task, new tasks every iteration) and updating
the policy with PPO. An env without a functional form (``host_path.EnvShape``) is collected on the host instead,
whole meta-episodes per iteration (``host_path.HostIterations``), and the same update runs on it (``learn``).

Hyperparameters: those of the original RL2 / VariBAD point-robot configuration (``BASELINES.md``): GRU 128,
policy and value heads [128] (tanh), lr 7e-4, grad-norm clip 0.5, gamma 0.99, clip 0.1 (ratio and value),
entropy 1e-3, 2 PPO epochs, 8 minibatches, value coefficient 0.5, rewards normalised. Choices and deviations:

* GAE lambda 0.9: not given for RL2; the VariBAD point-robot value, from the same PPO code.
* Batch: N tasks x T steps per iteration (default 256 x H = 76,800 steps on PRN) instead of 16 processes x 600
  steps (9,600): thousands of parallel tasks are what make the jitted loop fast; the 8 minibatches over tasks
  (32 whole meta-episodes each) keep the original's number of gradient steps per iteration, so there are
  8x fewer gradient steps per env step than in the original.
* Continuous actions: Gaussian samples clipped to [-1, 1] by the env (the log-probability is the unclipped
  sample's); the held-out evaluation acts with the clipped mean.
* No time feature in the observation by default (the original has none; ``time_in_obs`` adds t / H), no
  observation normalisation (the functional envs' observations are already O(1)), the squared (not Huber)
  value loss (the original uses Huber only when the clipped value loss is off), Adam eps 1e-5 (not given).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import nnx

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
from mamba_rl.baselines.recurrent_policy import RecurrentActorCritic, env_action
from mamba_rl.baselines.rollout import EpisodeStats, PolicyObservation, RolloutState, Trajectory, collect, start_rollout
from mamba_rl.envs.core import FunctionalEnv
from mamba_rl.envs.meta import MetaEpisodeFn


@dataclass(frozen=True)
class RL2Config:
    num_tasks: int = 256  # N: parallel tasks (one meta-episode each per iteration when rollout_steps = H)
    rollout_steps: int = 0  # T: steps collected per task per iteration; 0 = the meta-episode length H
    hidden_dim: int = 128  # GRU units
    head_units: tuple[int, ...] = (128,)  # hidden layers of the policy and value heads
    time_in_obs: bool = False  # append t / H to the observation
    ppo: PPOConfig = field(default_factory=PPOConfig)

    def replace(self, **changes: Any) -> "RL2Config":
        """A copy with fields changed; PPO fields may be given by name too (``lr=3e-4``)."""
        return replace_by_name(self, **changes)


class RL2State(NamedTuple):
    params: Any  # the actor-critic's parameters (pure dict)
    opt_state: optax.OptState
    rollout: RolloutState | HostRollout  # the functional path's envs and hidden states, or the host path's key
    reward_normalizer: RewardNormalizer
    key: jax.Array
    iteration: jax.Array  # int32[]


def policy_input(observation: PolicyObservation) -> jax.Array:
    """concat(meta observation, previous action, sub-episode-start flag): f32[..., D + A + 1]."""
    flag = observation.sub_episode_start.astype(jnp.float32)[..., None]
    return jnp.concatenate([observation.obs, observation.prev_action, flag], axis=-1)


class RL2:
    """The RL2 agent for one env: pure, jitted ``init``, ``train_iterations`` (a functional env), ``learn`` and
    acting functions."""

    def __init__(self, env: FunctionalEnv | EnvShape, config: RL2Config = RL2Config()):
        self.env, self.config = env, config
        self.functional = isinstance(env, FunctionalEnv)
        self.meta_fn = MetaEpisodeFn(env, reward_in_obs=True, time_in_obs=config.time_in_obs)
        self.rollout_steps = config.rollout_steps or self.meta_fn.meta_episode_length
        check_minibatches(config.num_tasks, config.ppo)
        self.input_dim = self.meta_fn.obs_dim_aug + env.action_dim + 1
        self.graphdef = nnx.graphdef(nnx.eval_shape(lambda: self._module(nnx.Rngs(0))))
        self.optimizer = make_optimizer(config.ppo)
        self.init = jax.jit(self._init)
        self.train_iterations = jax.jit(self._train_iterations, static_argnames=("num_iterations",),
                                        donate_argnums=(0,))
        self.learn = jax.jit(self._learn, donate_argnums=(0,))

    @property
    def steps_per_iteration(self) -> int:
        return self.config.num_tasks * self.rollout_steps

    def _module(self, rngs: nnx.Rngs) -> RecurrentActorCritic:
        c = self.config
        return RecurrentActorCritic(self.input_dim, self.env.action_dim, self.env.discrete, c.hidden_dim,
                                    c.head_units, rngs)

    def model(self, params: Any) -> RecurrentActorCritic:
        return nnx.merge(self.graphdef, params)

    def initial_carry(self, num_tasks: int) -> jax.Array:
        return jnp.zeros((num_tasks, self.config.hidden_dim), jnp.float32)  # [N, H]

    # -- acting ---------------------------------------------------------------------------------

    def _advance_hidden(self, model: RecurrentActorCritic, hidden: jax.Array, observation: PolicyObservation):
        hidden = jnp.where(observation.task_start[:, None], 0.0, hidden)  # [N, H]: reset at a new task only
        return model.gru.step(hidden, policy_input(observation))

    def policy_step(self, params, hidden: jax.Array, observation: PolicyObservation, key: jax.Array):
        """Sample: (hidden [N, H], action, env action, log_prob [N], value [N])."""
        model = self.model(params)
        hidden = self._advance_hidden(model, hidden, observation)
        dist, value = model.heads(hidden)
        action = dist.sample(key)
        return hidden, action, env_action(action, self.env.discrete), dist.log_prob(action), value

    def deterministic_step(self, params, hidden: jax.Array, observation: PolicyObservation):
        """The policy's mode: (hidden [N, H], env action)."""
        model = self.model(params)
        hidden = self._advance_hidden(model, hidden, observation)
        dist, _ = model.heads(hidden)
        return hidden, env_action(dist.mode(), self.env.discrete)

    def evaluate_actions(self, params, initial_hidden: jax.Array, observations: PolicyObservation, actions):
        """Re-run the GRU over stored sequences [T, B]: (log_probs, entropy, values), each [T, B]."""
        model = self.model(params)
        hiddens = model.gru.unroll(initial_hidden, policy_input(observations), observations.task_start)  # [T, B, H]
        dist, values = model.heads(hiddens)
        return dist.log_prob(actions), dist.entropy(), values

    # -- training -------------------------------------------------------------------------------

    def _init(self, key: jax.Array) -> RL2State:
        params_key, rollout_key, key = jax.random.split(key, 3)
        params = nnx.to_pure_dict(nnx.state(self._module(nnx.Rngs(params=params_key))))
        n = self.config.num_tasks
        rollout = start_rollout(self.meta_fn, n, rollout_key, self.initial_carry(n)) if self.functional else \
            HostRollout(rollout_key)
        return RL2State(params, self.optimizer.init(params), rollout, init_reward_normalizer(n), key,
                        jnp.array(0, jnp.int32))

    def _iteration(self, state: RL2State, _) -> tuple[RL2State, dict[str, jax.Array]]:
        rollout, trajectory, last_value, episodes = collect(self.meta_fn, self.policy_step, state.params,
                                                            state.rollout, self.rollout_steps)
        return self._learn(state, rollout, state.rollout.carry, trajectory, last_value, episodes)

    def _learn(self, state: RL2State, rollout: RolloutState | HostRollout, initial_hidden: jax.Array,
               trajectory: Trajectory, last_value: jax.Array, episodes: EpisodeStats):
        """The PPO update on a collected window [T, N] (either path's), ``initial_hidden`` [N, H] the hidden state
        before its first step: (the state after it, with ``rollout``, the one after the window; metrics)."""
        ppo = self.config.ppo
        key, update_key = jax.random.split(state.key)
        normalizer, advantages, returns = window_targets(state.reward_normalizer, trajectory.rewards, trajectory.values,
                                                         trajectory.dones, last_value, ppo)  # [T, N]
        batch = PPOBatch(trajectory.observations, initial_hidden, trajectory.actions, trajectory.log_probs,
                         trajectory.values, advantages, returns)
        params, opt_state, metrics = ppo_update(state.params, state.opt_state, self.optimizer,
                                                self.evaluate_actions, batch, update_key, ppo)
        metrics = {**metrics, **window_metrics(episodes, returns, trajectory.values, normalizer)}
        next_state = RL2State(params, opt_state, rollout, normalizer, key, state.iteration + 1)
        return next_state, metrics

    def _train_iterations(self, state: RL2State, num_iterations: int) -> tuple[RL2State, dict[str, jax.Array]]:
        """``num_iterations`` of (collect, PPO update): the state and every iteration's metrics (each [n])."""
        return jax.lax.scan(self._iteration, state, None, length=num_iterations)
