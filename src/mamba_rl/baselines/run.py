"""Baseline runs set up: ``--preset rl2 | varibad | varibad-local | hyperx`` built from a run's config, trained by
``learner.run_learner`` into the run directory a MAMBA run has, so that ``eval``, ``sweep``, ``evaluate-sweep``,
``report``, ``plot`` and ``--resume`` treat them alike.

The directory: ``config.json`` (the run's ``Config``: ``agent`` names the baseline, ``baseline`` its
hyperparameters), ``metrics.jsonl`` and ``tb/`` (one ``train/*`` row per iteration, ``eval/*`` rows as a MAMBA
run's), ``checkpoints/latest`` and ``checkpoints/best`` (the whole agent state: parameters, optimiser states,
the rollout's envs and hidden states, reward normaliser, VAE buffer, RNG key), ``eval_final.json``.

A baseline's hyperparameters: its class defaults (the original point-robot configuration, ``BASELINES.md``), then
``HOST_PATH_DEFAULTS`` for an env without a functional form, then ``BASELINE_ENV_DEFAULTS`` for the env family, then
``config.baseline``.

An env without a functional form (the physics envs, a user's Gymnasium env) takes the host path
(``host_path.py``): the same agents and updates, collection through the Gymnasium vector env ``run_setup.make_env``
builds, whole meta-episodes per iteration, one iteration per chunk, held-out evaluation on ``evaluate_policy``'s
tasks (``HostHeldOutEvaluator``). Its checkpoints hold the agent state and, in the metadata, the training envs'
``rng_state``: a resumed run draws new tasks where the saved stream stood (a Gymnasium env's generators are
reseeded from it, so the tasks after a resume are not the uninterrupted run's).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.baselines.held_out import HeldOutEvaluator, HostHeldOutEvaluator
from mamba_rl.baselines.host_path import EnvShape, HostIterations
from mamba_rl.baselines.hyperparameters import field_names
from mamba_rl.baselines.hyperx import HyperX, HyperXConfig
from mamba_rl.baselines.rl2 import RL2, RL2Config
from mamba_rl.baselines.rollout import PolicyObservation, action_features
from mamba_rl.baselines.varibad import VariBAD, VariBADConfig
from mamba_rl.checkpoint import Checkpointer
from mamba_rl.config import Config, ConfigError, env_family
from mamba_rl.envs.registry import UserEnvironmentError, make_functional, make_vector
from mamba_rl.evaluate import HELD_OUT_SEED, EvalResult
from mamba_rl.run_setup import make_env

# Per-family hyperparameters where the originals differ from the point-robot defaults. Rooms: the grid-world
# values of VariBAD's original config (RL2 takes its PPO part; VariBAD also its sizes and KL weight; its reward
# decoder stays a regression head, not the original's multi-head Bernoulli over grid cells; the VAE buffer keeps
# the point-robot 10k meta-episodes, not 100k, which would be ~1 GB in memory and in every checkpoint) and HyperX's
# Rooms config for HyperX. PRN, PRN-Wind and Escape Room keep the point-robot values. The physics families
# (Reacher-N, HumanoidDir) keep them too, with the host path's defaults below; HumanoidDir's meta-episodes of
# 400 steps of 349 + 17 numbers make a VAE buffer of 200 of them ~120 MB.
_GRID_PPO = dict(gamma=0.95, gae_lambda=0.95, clip_ratio=0.05, entropy_coef=0.01, num_minibatches=4)
BASELINE_ENV_DEFAULTS: dict[str, dict[str, dict[str, Any]]] = {
    "rl2": {"Rooms": dict(_GRID_PPO)},
    "varibad": {"Rooms": dict(_GRID_PPO, policy_units=(32,), hidden_dim=64, decoder_units=(32, 32), kl_weight=0.01,
                              batch_tasks=25),
                "HumanoidDir": dict(buffer_size=200)},
    "hyperx": {"Rooms": dict(gamma=0.98, gae_lambda=0.95, clip_ratio=0.05, entropy_coef=0.1, epochs=8,
                             num_minibatches=4, kl_weight=0.1, latent_dim=10, rnd_weight=10.0, vae_error_weight=1.0),
               "HumanoidDir": dict(buffer_size=200)},
}

# An env without a functional form steps on the host, one Python call per env and step: the originals' 16
# processes (one meta-episode each per iteration, 8 minibatches of 2 as their point-robot PPO), and a VAE buffer of
# 1,000 meta-episodes (the last ~60 iterations; the point robot's 10k of Reacher's 900-step meta-episodes would be
# ~330 MB in memory and in every checkpoint).
HOST_PATH_DEFAULTS: dict[str, dict[str, Any]] = {
    "rl2": dict(num_tasks=16),
    "varibad": dict(num_tasks=16, buffer_size=1000),
    "hyperx": dict(num_tasks=16, buffer_size=1000),
}


BASELINE_CLASSES: dict[str, tuple[type, type]] = {  # config.agent -> (agent class, its hyperparameters' class)
    "rl2": (RL2, RL2Config), "varibad": (VariBAD, VariBADConfig), "hyperx": (HyperX, HyperXConfig)}


def _agent_classes(agent: str) -> tuple[type, type]:
    """(agent class, its config class) of a baseline name."""
    if agent not in BASELINE_CLASSES:
        raise ConfigError(f"agent={agent!r} is not a model-free baseline; choose one of: {', '.join(BASELINE_CLASSES)}")
    return BASELINE_CLASSES[agent]


def baseline_config(config: Config) -> Any:
    """The baseline's hyperparameters for this run: class defaults, family defaults, then ``config.baseline``;
    ConfigError naming the known names for an unknown one. HyperX's bonus anneal spans ``config.steps``."""
    _, config_class = _agent_classes(config.agent)
    defaults = config_class()
    known = field_names(defaults)
    family = env_family(config.env_id)
    host = HOST_PATH_DEFAULTS[config.agent] if runs_on_host(config) else {}
    changes = {**host, **BASELINE_ENV_DEFAULTS.get(config.agent, {}).get(family, {}), **config.baseline}
    unknown = sorted(set(changes) - set(known))
    if unknown:
        raise ConfigError(f"baseline.{unknown[0]} is not a {config.agent} hyperparameter; known: "
                          f"{', '.join(sorted(known))}")
    for name, value in changes.items():  # JSON and --set give lists where the config holds tuples
        if isinstance(known[name], tuple) and isinstance(value, list):
            changes[name] = tuple(value)
    if "total_steps" in known and "total_steps" not in config.baseline:
        changes["total_steps"] = config.steps
    try:
        return defaults.replace(**changes)
    except (TypeError, ValueError) as error:
        raise ConfigError(f"{config.agent} hyperparameters: {error}") from None


def describe_baseline(config: Config) -> str:
    """Each hyperparameter of the run's baseline with its value, marked where the family or ``baseline`` set it."""
    _, config_class = _agent_classes(config.agent)
    defaults, values = field_names(config_class()), field_names(baseline_config(config))
    return "\n".join(f"  {name} = {value!r}" + ("" if value == defaults[name] else f"   (default {defaults[name]!r})")
                     for name, value in values.items())


def runs_on_host(config: Config) -> bool:
    """Whether the run's env has no functional form (the host path); False for an id or argument that
    ``build_baseline`` will refuse."""
    try:
        return make_functional(config.env_id, **config.env_kwargs) is None
    except (ValueError, TypeError, UserEnvironmentError):
        return False


def host_env_shape(config: Config) -> EnvShape:
    """The sizes of an env without a functional form, from one env of it; ConfigError for image observations."""
    probe = make_vector(config.env_id, 1, 0, reward_in_obs=False, time_in_obs=False, **config.env_kwargs)
    try:
        if probe.image_shape is not None:
            raise ConfigError(f"{config.env_id} has image observations; the model-free baselines' policies read "
                              f"vectors only: train it with a MAMBA or Dreamer preset")
        return EnvShape.of(probe)
    finally:
        probe.close()


def build_baseline(config: Config) -> Any:
    """The baseline agent of ``config``: over the env's functional form, or over its shape (the host path)."""
    functional = make_functional(config.env_id, **config.env_kwargs)
    env = functional if functional is not None else host_env_shape(config)
    agent_class, _ = _agent_classes(config.agent)
    try:
        agent = agent_class(env, baseline_config(config))
        if functional is None and agent.rollout_steps != agent.meta_fn.meta_episode_length:
            raise ValueError(f"rollout_steps={agent.rollout_steps}: an env without a functional form is collected in "
                             f"whole meta-episodes (rollout_steps=0)")
        return agent
    except ValueError as error:  # e.g. num_tasks not a multiple of num_minibatches
        raise ConfigError(f"{config.agent} hyperparameters: {error}") from None


def agent_env_config(config: Config, agent: Any) -> Config:
    """``config`` with the observation features the baseline sees (the last reward, the time as it was told), the
    config ``run_setup.make_env`` builds its env from."""
    meta_fn = agent.meta_fn
    return dataclasses.replace(config, reward_in_obs=meta_fn.reward_in_obs, time_in_obs=meta_fn.time_in_obs)


def baseline_evaluator(config: Config, agent: Any, episodes: int, seed: int = HELD_OUT_SEED):
    """``evaluator(params) -> EvalResult`` on the held-out tasks: one jitted rollout over a functional env, the host
    loop over the others (``evaluate_policy``'s tasks either way); ``close()`` when done."""
    if agent.functional:
        return HeldOutEvaluator(agent.meta_fn, agent.deterministic_step, agent.initial_carry, episodes, seed)
    env_config = agent_env_config(config, agent)
    return HostHeldOutEvaluator(lambda num_envs, env_seed: make_env(env_config, num_envs, env_seed),
                                agent.deterministic_step, agent.initial_carry, episodes, seed)


def baseline_iterations(config: Config, agent: Any) -> Any:
    """What runs the run's iterations, ``train_iterations(state, num_iterations)``: the agent's compiled loop over
    a functional env, else ``HostIterations`` over ``num_tasks`` envs of ``run_setup.make_env`` (seeded by the
    run's seed; ``close()`` it)."""
    if agent.functional:
        return agent
    return HostIterations(agent, make_env(agent_env_config(config, agent), agent.config.num_tasks, config.seed))


class BaselinePolicy:
    """A trained baseline as ``evaluate.evaluate_policy`` takes it (scored in one jitted rollout per call) and as
    the pictures take a policy: ``reset(n)``, ``act(obs [n, D], is_first [n]) -> env actions`` (deterministic)."""

    def __init__(self, config: Config, agent: Any, params: Any):
        self.config = agent_env_config(config, agent)
        self.agent, self.params = agent, params
        self._step = jax.jit(agent.deterministic_step)
        self.reset(1)

    def held_out_evaluation(self, episodes: int, seed: int = HELD_OUT_SEED) -> EvalResult:
        evaluator = baseline_evaluator(self.config, self.agent, episodes, seed)
        try:
            return evaluator(self.params)
        finally:
            evaluator.close()

    def reset(self, num_envs: int) -> None:
        self.carry = self.agent.initial_carry(num_envs)
        self.t = np.zeros(num_envs, np.int64)  # steps into the meta-episode
        self.prev_action = jnp.zeros((num_envs, self.agent.env.action_dim), jnp.float32)

    def act(self, obs: np.ndarray, is_first: np.ndarray) -> np.ndarray:
        """The sub-episode starts are taken to be every T steps, as on the functional envs (which never end a
        sub-episode early); the held-out evaluation reads them from the env."""
        is_first = np.asarray(is_first, bool)
        if self.t.shape[0] != len(is_first):
            self.reset(len(is_first))
        t = np.where(is_first, 0, self.t)
        sub_start = (t > 0) & (t % self.agent.env.sub_episode_length == 0)
        prev_action = jnp.where(jnp.asarray(is_first)[:, None], 0.0, self.prev_action)
        observation = PolicyObservation(jnp.asarray(obs, jnp.float32), prev_action, jnp.asarray(sub_start),
                                        jnp.asarray(is_first))
        self.carry, action = self._step(self.params, self.carry, observation)
        self.prev_action = action_features(action, self.agent.env.action_dim, self.agent.env.discrete)
        self.t = t + 1
        return np.asarray(action)


def load_baseline_checkpoint(config: Config, run_dir: str | Path, checkpoint: str,
                             seed: int = 0) -> tuple[BaselinePolicy, dict]:
    """A baseline run's checkpoint as a `BaselinePolicy` (deterministic: `seed` is not used), with its metadata."""
    agent = build_baseline(config)
    with Checkpointer(Path(run_dir) / "checkpoints") as checkpointer:
        state, metadata = checkpointer.restore(checkpoint, agent.init(jax.random.PRNGKey(config.seed)))
    return BaselinePolicy(config, agent, state.params), metadata


def measure_iteration(config: Config) -> dict[str, Any]:
    """What a run of ``config`` costs here, for the sweep's plan: the first iteration's call (compilation, in
    ``compile_s``) and a second one, one held-out evaluation; ``sweep.Timing``'s fields."""
    agent = build_baseline(config)
    loop, evaluator = baseline_iterations(config, agent), baseline_evaluator(config, agent, config.eval_tasks)
    state = agent.init(jax.random.PRNGKey(0))
    times = []
    try:
        for _ in range(2):
            start = time.perf_counter()
            state, metrics = loop.train_iterations(state, num_iterations=1)
            jax.block_until_ready(metrics)
            times.append(time.perf_counter() - start)
        start = time.perf_counter()
        evaluator(state.params)
        eval_s = time.perf_counter() - start
    finally:
        evaluator.close()
        if loop is not agent:
            loop.close()
    meta_fn = agent.meta_fn
    return dict(update_s=times[1], compile_s=max(times[0] - times[1], 0.0), eval_s=eval_s,
                iteration_steps=agent.steps_per_iteration, num_sub_episodes=meta_fn.num_sub_episodes,
                meta_episode_length=meta_fn.meta_episode_length)
