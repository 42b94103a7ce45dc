"""The agent: builds the networks once and exposes `init`, `act` and `train_step` as pure jitted functions.

All learnable state lives in `TrainState` (pure dicts of arrays plus Optax states), so it can be checkpointed,
donated to `train_step`, and restored onto the same structure. The Flax NNX graph definitions are static and
held by `DreamerAgent`; inside jit the modules are rebuilt from them with `nnx.merge`, which costs nothing at
run time (a `jax.jit` over split state is ~10x cheaper per call than `nnx.jit`).
"""

from __future__ import annotations

import functools
import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from mamba_rl.config import Config
from mamba_rl.dreamer.actor_critic import Actor, Critic, ReturnNorm, actor_loss, critic_loss
from mamba_rl.dreamer.rssm import LatentState, features
from mamba_rl.dreamer.world_model import Batch, WorldModel, gather_time, sample_indices, world_model_loss


class TrainState(NamedTuple):
    world_model: dict
    actor: dict
    critic: dict
    slow_critic: dict
    world_model_opt: optax.OptState
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    return_norm: ReturnNorm
    updates: jax.Array  # int32 scalar


class PolicyCarry(NamedTuple):
    """Recurrent state of the acting policy for N environments."""
    deter: jax.Array  # [N, D]
    stoch: jax.Array  # [N, S, C]
    prev_action: jax.Array  # [N, A]


def _pure(module: nnx.Module) -> dict:
    return nnx.to_pure_dict(nnx.state(module))


def _adam(lr: float, eps: float, clip: float) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(clip), optax.adam(lr, eps=eps))


def _gradient_step(loss_fn, params: dict, opt_state: optax.OptState, tx: optax.GradientTransformation):
    """One optimiser step on loss_fn(params) -> (loss, aux); returns (aux, grads, new params, new optimiser state)."""
    (_, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
    updates, opt_state = tx.update(grads, opt_state, params)
    return aux, grads, optax.apply_updates(params, updates), opt_state


# ----- the run Config mapped to the modules' and losses' arguments (the only place that reads it for them) -----
def _layer_kwargs(c: Config) -> dict:
    return dict(init=c.init_scheme, dtype=jnp.dtype(c.compute_dtype))


def world_model_kwargs(c: Config) -> dict:
    """`WorldModel`'s hyperparameters (all but the shapes and rngs)."""
    return dict(deter=c.deter, hidden=c.hidden, stoch=c.stoch, classes=c.classes, unimix=c.unimix,
                encoder_layers=c.encoder_layers, encoder_units=c.encoder_units, head_layers=c.head_layers,
                head_units=c.units, bins=c.bins, reward_head_input=c.reward_head_input,
                reconstruction_window=c.reconstruction_window, cnn_depth=c.cnn_depth, conv_chunk=c.conv_chunk,
                **_layer_kwargs(c))


def actor_kwargs(c: Config) -> dict:
    return dict(layers=c.head_layers, units=c.units, min_std=c.actor_min_std, max_std=c.actor_max_std,
                unimix=c.unimix, **_layer_kwargs(c))


def critic_kwargs(c: Config) -> dict:
    return dict(layers=c.head_layers, units=c.units, bins=c.bins, **_layer_kwargs(c))


def world_model_loss_kwargs(c: Config) -> dict:
    return dict(loss_indices=c.wm_indices, reward_index_fraction=c.wm_reward_indices, kl_steps=c.kl_steps,
                free_bits=c.free_bits, dyn_scale=c.dyn_scale, rep_scale=c.rep_scale, bins=c.bins,
                reconstruction_pairing=c.reconstruction_pairing, scan_unroll=c.scan_unroll)


def uses_reinforce(c: Config, discrete: bool) -> bool:
    return c.actor_grad == "reinforce" or (c.actor_grad == "auto" and discrete)


def actor_loss_kwargs(c: Config, discrete: bool) -> dict:
    # imag_horizon counts states, the start included, as the reference's: imag_horizon - 1 transitions
    return dict(horizon=c.imag_horizon - 1, discount=c.discount, lambda_=c.lambda_,
                return_norm_decay=c.retnorm_decay, entropy_scale=c.actor_entropy, bins=c.bins,
                reinforce=uses_reinforce(c, discrete))


def critic_loss_kwargs(c: Config) -> dict:
    return dict(bins=c.bins, slow_critic_reg=c.slow_critic_reg)


# Config fields the agent's networks, losses and optimisers never read (the seed only as the argument of the initial
# values): agents that differ only in these share one set of jitted functions in a process, so the next seed of a
# sweep in a pool worker, or the next run of a notebook, neither traces nor compiles again. The last few configs are
# kept.
LOOP_ONLY_FIELDS = frozenset({
    "seed", "steps", "num_envs", "train_ratio", "prefill_episodes", "pretrain_updates", "replay_capacity",
    "eval_every", "eval_tasks", "checkpoint_every", "log_every", "tensorboard", "wandb", "preset"})
_PROGRAMS: dict = {}
_PROGRAMS_KEPT = 8


def program_key(config: Config, obs_dim: int, action_dim: int, discrete: bool, image_shape) -> str:
    """What selects an agent's compiled programs: its config less `LOOP_ONLY_FIELDS`, its shapes, and whether XLA
    optimises (`jax_disable_most_optimizations` is read at compile time only, not part of jit's own cache key)."""
    fields = {name: value for name, value in config.to_dict().items() if name not in LOOP_ONLY_FIELDS}
    unoptimised = bool(jax.config.read("jax_disable_most_optimizations"))
    return json.dumps([fields, obs_dim, action_dim, discrete, image_shape, unoptimised], sort_keys=True, default=str)


class DreamerAgent:
    """MAMBA / Dreamer agent for a vector observation of `obs_dim` and `action_dim` actions.

    With `image_shape` (H, W, C) the observation is an image env's {"vector": [D], "image": uint8 [H, W, C]}
    (`obs_dim` = D, the meta-episode features), encoded by a conv net beside the vector MLP.
    """

    def __init__(self, config: Config, obs_dim: int, action_dim: int, discrete: bool,
                 image_shape: tuple[int, int, int] | None = None):
        self.config, self.obs_dim, self.action_dim, self.discrete = config, obs_dim, action_dim, discrete
        self.image_shape = None if image_shape is None else tuple(int(n) for n in image_shape)
        self.reinforce = uses_reinforce(config, discrete)
        key = program_key(config, obs_dim, action_dim, discrete, self.image_shape)
        programs = _PROGRAMS.pop(key, None) or self._build_programs()
        _PROGRAMS[key] = programs  # most recently used last
        while len(_PROGRAMS) > _PROGRAMS_KEPT:
            _PROGRAMS.pop(next(iter(_PROGRAMS)))
        for name, value in programs.items():
            setattr(self, name, value)
        self._initial = self._initial_values(jnp.asarray(config.seed, jnp.uint32))

    def _build_programs(self) -> dict:
        """The graphs, optimisers and jitted functions of this agent's config (they read no field of
        `LOOP_ONLY_FIELDS`, so another agent differing only in those may run them)."""
        config = self.config
        # The graphs from abstract modules; the initial values in ONE compiled call (built eagerly, each parameter's
        # initialiser compiles on its own: ~100 small compiles; the values are bit-identical either way). The seed
        # is an argument, not a constant, so that seeds of one config share the compiled program.
        graphs = nnx.eval_shape(lambda: self._modules(config.seed))
        wm_graph, actor_graph, critic_graph = (nnx.graphdef(module) for module in graphs)
        return dict(
            _wm_graph=wm_graph, _actor_graph=actor_graph, _critic_graph=critic_graph,
            _initial_values=jax.jit(lambda seed: tuple(_pure(module) for module in self._modules(seed))),
            wm_tx=_adam(config.model_lr, config.model_eps, config.model_clip),
            actor_tx=_adam(config.actor_lr, config.ac_eps, config.ac_clip),
            critic_tx=_adam(config.critic_lr, config.ac_eps, config.ac_clip),
            act=jax.jit(self._act, static_argnames=("explore",)),
            train_step=jax.jit(self._train_step, donate_argnums=(0,)),
            # S seeds of this config at once: every argument gains a leading seed axis (`runs/seeds.py`).
            act_seeds=jax.jit(jax.vmap(functools.partial(self._act, explore=True))),
            train_step_seeds=jax.jit(self._train_step_seeds, donate_argnums=(0,)))

    def _modules(self, seed: int | jax.Array) -> tuple[WorldModel, Actor, Critic]:
        c, rngs = self.config, nnx.Rngs(jax.random.key(seed))
        feat_dim = c.stoch * c.classes + c.deter
        world_model = WorldModel(self.obs_dim, self.action_dim, self.image_shape, **world_model_kwargs(c), rngs=rngs)
        actor = Actor(feat_dim, self.action_dim, self.discrete, **actor_kwargs(c), rngs=rngs)
        critic = Critic(feat_dim, **critic_kwargs(c), rngs=rngs)
        return world_model, actor, critic

    # ----- state -----
    def init_state(self) -> TrainState:
        wm, actor, critic = jax.tree_util.tree_map(jnp.array, self._initial)
        return TrainState(
            world_model=wm, actor=actor, critic=critic, slow_critic=jax.tree_util.tree_map(jnp.array, critic),
            world_model_opt=self.wm_tx.init(wm), actor_opt=self.actor_tx.init(actor),
            critic_opt=self.critic_tx.init(critic), return_norm=ReturnNorm(jnp.zeros(()), jnp.zeros(())),
            updates=jnp.zeros((), jnp.int32))

    def init_carry(self, num_envs: int) -> PolicyCarry:
        c = self.config
        return PolicyCarry(jnp.zeros((num_envs, c.deter)), jnp.zeros((num_envs, c.stoch, c.classes)),
                           jnp.zeros((num_envs, self.action_dim)))

    def world_model(self, params: dict) -> WorldModel:
        return nnx.merge(self._wm_graph, params)

    def actor(self, params: dict) -> Actor:
        return nnx.merge(self._actor_graph, params)

    def critic(self, params: dict) -> Critic:
        return nnx.merge(self._critic_graph, params)

    # ----- acting -----
    def _act(self, world_model_params: dict, actor_params: dict, carry: PolicyCarry, obs: jax.Array,
             is_first: jax.Array, key: jax.Array, explore: bool = True):
        """One posterior step and one action for N environments.

        obs [N, D] (image envs: the dict), is_first [N] bool -> (action [N, A] (continuous in [-1, 1], or one-hot),
        new carry).
        The latent is reset only where is_first is set.
        """
        world_model, actor = self.world_model(world_model_params), self.actor(actor_params)
        post_key, action_key = jax.random.split(key)
        embed = world_model.encoder(obs)
        state = world_model.rssm.obs_step(LatentState(carry.deter, carry.stoch), carry.prev_action, embed,
                                          is_first, post_key)
        feat = features(state)
        action = actor.sample(feat, action_key)[0] if explore else actor.mode(feat)
        action = jax.lax.stop_gradient(action)
        if self.discrete:
            action = jax.nn.one_hot(jnp.argmax(action, -1), self.action_dim)
        else:
            action = jnp.clip(action, -1.0, 1.0)  # what the environment executes is what the model sees
        return action, PolicyCarry(state.deter, state.stoch, action)

    def env_actions(self, actions: jax.Array | np.ndarray) -> np.ndarray:
        """What the env takes for `act`'s actions [N, A]: the index [N] of each one-hot for a discrete env, the
        (clipped) vectors as they are otherwise."""
        actions = np.asarray(actions)
        return actions.argmax(-1) if self.discrete else actions

    # ----- learning -----
    def _train_step(self, state: TrainState, batch: Batch, key: jax.Array):
        c = self.config
        wm_key, start_key, actor_key = jax.random.split(key, 3)
        sg = jax.lax.stop_gradient

        def wm_loss_fn(params):
            return world_model_loss(self.world_model(params), batch, wm_key, **world_model_loss_kwargs(c))

        (posterior, wm_metrics), wm_grads, wm_params, wm_opt = _gradient_step(
            wm_loss_fn, state.world_model, state.world_model_opt, self.wm_tx)

        # Imagination starts: M posterior states per sequence (L random indices for MAMBA, all for Dreamer).
        index = sample_indices(start_key, batch.mask, c.imag_starts)  # [B, M]
        flat = lambda x: sg(gather_time(x, index)).reshape(-1, *x.shape[2:])  # noqa: E731  [B*M, ...]
        start = LatentState(flat(posterior.deter), flat(posterior.stoch))
        start_cont = 1.0 - flat(batch.is_terminal).astype(jnp.float32)

        frozen_wm = self.world_model(sg(wm_params))
        critic = self.critic(state.critic)

        def actor_loss_fn(params):
            return actor_loss(self.actor(params), frozen_wm, critic, state.return_norm, start, start_cont,
                              actor_key, **actor_loss_kwargs(c, self.discrete))

        (traj, returns, return_norm, actor_metrics), actor_grads, actor_params, actor_opt = _gradient_step(
            actor_loss_fn, state.actor, state.actor_opt, self.actor_tx)

        slow_critic = self.critic(state.slow_critic)

        def critic_loss_fn(params):
            return critic_loss(self.critic(params), slow_critic, sg(traj.feat), returns, traj.weight,
                               **critic_loss_kwargs(c))

        critic_metrics, critic_grads, critic_params, critic_opt = _gradient_step(
            critic_loss_fn, state.critic, state.critic_opt, self.critic_tx)
        fraction = c.slow_critic_fraction
        slow_params = jax.tree_util.tree_map(lambda s, f: (1 - fraction) * s + fraction * f,
                                             state.slow_critic, critic_params)

        metrics = {**wm_metrics, **actor_metrics, **critic_metrics,
                   "wm/grad_norm": optax.global_norm(wm_grads), "actor/grad_norm": optax.global_norm(actor_grads),
                   "critic/grad_norm": optax.global_norm(critic_grads)}
        new_state = TrainState(wm_params, actor_params, critic_params, slow_params, wm_opt, actor_opt,
                               critic_opt, return_norm, state.updates + 1)
        return new_state, metrics

    def _train_step_seeds(self, state: TrainState, batch: Batch, key: jax.Array, active: jax.Array):
        """S seeds' updates as one: state, batch and key [S, ...]; a seed with active[s] False keeps its state
        (its batch and key are placeholders) -> (state, metrics [S])."""
        new_state, metrics = jax.vmap(self._train_step)(state, batch, key)

        def keep_inactive(new, old):
            return jnp.where(active.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)

        return jax.tree_util.tree_map(keep_inactive, new_state, state), metrics
