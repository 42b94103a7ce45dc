"""Baseline runs: ``--preset rl2 | varibad | varibad-local | hyperx`` trained into the run directory a MAMBA run
has, so that ``eval``, ``sweep``, ``evaluate-sweep``, ``report``, ``plot`` and ``--resume`` treat them alike.

The directory: ``config.json`` (the run's ``Config``: ``agent`` names the baseline, ``baseline`` its
hyperparameters), ``metrics.jsonl`` and ``tb/`` (one ``train/*`` row per iteration, ``eval/*`` rows as a MAMBA
run's), ``checkpoints/latest`` and ``checkpoints/best`` (the whole agent state: parameters, optimiser states,
the rollout's envs and hidden states, reward normaliser, VAE buffer, RNG key), ``eval_final.json``.

A baseline's hyperparameters: its class defaults (the original point-robot configuration, ``BASELINES.md``), then
``HOST_PATH_DEFAULTS`` for an env without a functional form, then ``BASELINE_ENV_DEFAULTS`` for the env family, then
``config.baseline``. Iterations run in compiled chunks of a fixed length (one compile); evaluations, on the fixed
held-out tasks, follow each chunk that crosses a multiple of ``eval_every`` (and run at step 0 and at the end);
``latest`` is saved at every evaluation and after each chunk that crosses a multiple of ``checkpoint_every``. A
resumed run restores the whole state, so it continues exactly where its checkpoint was (the iterations after the
checkpoint are redone).

An env without a functional form (the physics envs, a user's Gymnasium env) takes the host path
(``host_path.py``): the same agents and updates, collection through the Gymnasium vector env ``run_setup.make_env``
builds, whole meta-episodes per iteration, one iteration per chunk, held-out evaluation on ``evaluate_policy``'s
tasks (``HostHeldOutEvaluator``). Its checkpoints hold the agent state and, in the metadata, the training envs'
``rng_state``: a resumed run draws new tasks where the saved stream stood (a Gymnasium env's generators are
reseeded from it, so the tasks after a resume are not the uninterrupted run's).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.baselines.held_out import HeldOutEvaluator, HostHeldOutEvaluator
from mamba_rl.baselines.host_path import EnvShape, HostIterations
from mamba_rl.baselines.hyperparameters import field_names
from mamba_rl.baselines.rollout import PolicyObservation, action_features
from mamba_rl.checkpoint import Checkpointer, CheckpointError
from mamba_rl.config import Config, ConfigError, env_family
from mamba_rl.envs.registry import UserEnvironmentError, make_functional, make_vector
from mamba_rl.evaluate import HELD_OUT_SEED, EvalResult
from mamba_rl.logger import RunLogger, cut_metrics
from mamba_rl.run_setup import make_env

CHUNK_ITERATIONS = 10  # iterations per compiled call at most (fewer when evaluations are due more often)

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


def _agent_classes(agent: str) -> tuple[type, type]:
    """(agent class, its config class) of a baseline name."""
    if agent == "rl2":
        from mamba_rl.baselines.rl2 import RL2, RL2Config

        return RL2, RL2Config
    if agent == "varibad":
        from mamba_rl.baselines.varibad import VariBAD, VariBADConfig

        return VariBAD, VariBADConfig
    if agent == "hyperx":
        from mamba_rl.baselines.hyperx import HyperX, HyperXConfig

        return HyperX, HyperXConfig
    raise ConfigError(f"agent={agent!r} is not a model-free baseline; choose rl2, varibad or hyperx")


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


def load_baseline_checkpoint(config: Config, run_dir: str | Path, checkpoint: str) -> tuple[BaselinePolicy, dict]:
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


def _crossed(before: int, after: int, period: int) -> bool:
    """Whether (before, after] holds a multiple of period."""
    return after // period > before // period


class BaselineTrainer:
    """The stateful loop of one baseline run: the agent's compiled iterations, logging, evaluation, checkpoints."""

    @classmethod
    def new(cls, config: Config, run_dir: str | Path, progress: bool | str = True) -> BaselineTrainer:
        """A new run of ``config`` in ``run_dir`` (which must not hold one yet), as ``train.Trainer.new``."""
        from mamba_rl.run_lock import RunLock

        from mamba_rl.train import start_over_if_unstarted

        lock = RunLock(run_dir)
        try:
            start_over_if_unstarted(Path(run_dir))
            if (Path(run_dir) / "config.json").exists():
                raise FileExistsError(f"{run_dir} already holds a run; pass --resume to continue it or choose "
                                      f"another --logdir")
            return cls(config, Path(run_dir), resuming=False, progress=progress, lock=lock)
        except BaseException:
            lock.release(discard_new_dir=True)
            raise

    @classmethod
    def resume(cls, run_dir: str | Path, steps: int | None = None, progress: bool | str = True) -> BaselineTrainer:
        """Continue the run in ``run_dir`` from its ``latest`` checkpoint with its saved config, as
        ``train.Trainer.resume``; ``steps`` gives it a new budget (not below the env steps done)."""
        import dataclasses

        from mamba_rl.run_lock import RunLock
        from mamba_rl.train import resumed_config, start_over_if_unstarted

        lock = RunLock(run_dir)
        try:
            unstarted = start_over_if_unstarted(Path(run_dir))
            if unstarted is not None:  # stopped before its first checkpoint: the saved config from the start
                config = unstarted if steps is None else dataclasses.replace(unstarted, steps=steps)
                return cls(config, Path(run_dir), resuming=False, progress=progress, lock=lock)
            return cls(resumed_config(Path(run_dir), steps)[1], Path(run_dir), resuming=True, progress=progress,
                       lock=lock)
        except BaseException:
            lock.release()
            raise

    def __init__(self, config: Config, run_dir: Path, resuming: bool, progress: bool | str = True, lock=None):
        """Built by ``BaselineTrainer.new`` or ``BaselineTrainer.resume``, which take the run directory's writer
        lock (held until ``close``)."""
        from mamba_rl.train import StopSignals

        self.run_dir, self.progress, self.lock = run_dir, progress, lock
        self._stop = StopSignals()  # installed while `train` runs
        self.config = config
        self.agent = build_baseline(config)  # a bad hyperparameter fails here, before anything is written
        self.loop = baseline_iterations(config, self.agent)  # the agent itself, or the host path's envs
        self.evaluator = baseline_evaluator(config, self.agent, config.eval_tasks)
        per_eval = max(1, config.eval_every // self.agent.steps_per_iteration)
        # the host path has nothing to compile ahead: one iteration per chunk answers Ctrl-C and logs sooner
        self.chunk = min(CHUNK_ITERATIONS, per_eval) if self.agent.functional else 1
        self.checkpointer = Checkpointer(self.run_dir / "checkpoints", writer=True)
        self.state = self.agent.init(jax.random.PRNGKey(config.seed))
        self.iterations, self.best_return, self.wall_base = 0, -math.inf, 0.0
        self.last_eval: float | None = None
        self._pending: list[dict[str, float]] = []  # iteration rows not yet logged (log_every)
        if resuming:
            self._restore()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
        self.logger = RunLogger(self.run_dir, use_tensorboard=config.tensorboard, wandb_project=config.wandb,
                                run_config=config.to_dict())
        self._session_start = time.time()

    def _restore(self) -> None:
        if not self.checkpointer.exists("latest"):
            raise CheckpointError(f"cannot resume {self.run_dir}: no 'latest' checkpoint in "
                                  f"{self.run_dir / 'checkpoints'} (start it anew in another --logdir)")
        self.state, meta = self.checkpointer.restore("latest", self.state)
        if not self.agent.functional and meta.get("env_rng") is not None:
            self.loop.env.set_rng_state(meta["env_rng"])  # new tasks where the saved stream stood
        self.iterations = int(meta["iterations"])
        self.best_return = -math.inf if meta.get("best_return") is None else float(meta["best_return"])
        self.last_eval, self.wall_base = meta.get("last_eval"), float(meta.get("wall_time", 0.0))
        # the rows logged after the checkpoint are logged again (a killed run would have them twice), and the rows
        # of the iterations since the last log line still enter its mean
        if meta.get("metrics_bytes") is not None:
            cut_metrics(self.run_dir, int(meta["metrics_bytes"]))
        self._pending = list(meta.get("pending_rows", []))

    @property
    def env_steps(self) -> int:
        return self.iterations * self.agent.steps_per_iteration

    @property
    def target_iterations(self) -> int:
        return max(1, math.ceil(self.config.steps / self.agent.steps_per_iteration))

    def wall_time(self) -> float:
        return self.wall_base + time.time() - self._session_start

    def save(self, name: str) -> None:
        metadata = {"env_steps": self.env_steps, "iterations": self.iterations, "updates": self.iterations,
                    "wall_time": self.wall_time(), "last_eval": self.last_eval, "config": self.config.to_dict(),
                    "best_return": None if not math.isfinite(self.best_return) else self.best_return,
                    "metrics_bytes": self.logger.size, "pending_rows": self._pending}
        if not self.agent.functional:  # between iterations: no meta-episode is under way
            metadata["env_rng"] = self.loop.env.rng_state()
        with self._stop.while_saving():
            self.checkpointer.save(name, self.env_steps, self.state, metadata)

    def evaluate_and_checkpoint(self) -> dict[str, Any]:
        summary = self.evaluator(self.state.params).summary()
        self.last_eval = summary["return_mean"]
        self.logger.log(self.env_steps, {**{f"eval/{k}": v for k, v in summary.items() if k != "task_set_hash"},
                                         "wall_time": self.wall_time(), "train/updates": self.iterations})
        if summary["return_mean"] > self.best_return:
            self.best_return = summary["return_mean"]
            self.save("best")
        self.save("latest")
        return summary

    def _record(self, metrics: dict[str, np.ndarray], count: int, seconds: float) -> None:
        """Log the chunk's iterations: a row whenever a multiple of log_every is crossed, the mean of the rows
        since the last one (every iteration when an iteration is longer than log_every)."""
        from mamba_rl.train import TrainingDiverged, last_good_checkpoint

        bad = sorted(k for k, v in metrics.items() if not np.isfinite(np.asarray(v)).all())
        if bad:  # raised before this chunk's state is evaluated or saved
            raise TrainingDiverged(f"non-finite {', '.join(bad)} in iterations {self.iterations - count + 1}.."
                                   f"{self.iterations}; stopping. {last_good_checkpoint(self.checkpointer)}; try a "
                                   f"lower learning rate (baseline.lr)")
        per = self.agent.steps_per_iteration
        for i in range(count):
            iteration = self.iterations - count + i + 1
            self._pending.append({f"train/{k}": float(np.asarray(v)[i]) for k, v in metrics.items()})
            if _crossed((iteration - 1) * per, iteration * per, self.config.log_every) or \
                    iteration == self.target_iterations:
                row = {k: float(np.mean([r[k] for r in self._pending])) for k in self._pending[0]}
                row.update({"wall_time": self.wall_time(), "train/updates": iteration,
                            "train/steps_per_second": count * per / max(seconds, 1e-9)})
                self.logger.log(iteration * per, row)
                self._pending.clear()

    def train(self) -> dict[str, Any]:
        """Train to config.steps (whole iterations); returns the final evaluation's summary. SIGINT / SIGTERM stop
        it after the chunk under way, with `latest` saved (train.TrainingInterrupted)."""
        from mamba_rl.train import _StopRequested

        c = self.config
        with self._stop, _Display(self) as display:
            try:
                if self.iterations == 0 and not self.checkpointer.exists("latest"):
                    self.evaluate_and_checkpoint()
                while self.iterations < self.target_iterations:
                    self._stop.check()
                    count = min(self.chunk, self.target_iterations - self.iterations)
                    compiling = display.first and self.agent.functional
                    display.status("compiling the training loop (a minute or two)" if compiling else "training")
                    start, before = time.perf_counter(), self.env_steps
                    self.state, metrics = self.loop.train_iterations(self.state, num_iterations=count)
                    metrics = jax.device_get(metrics)  # each [count]
                    self.iterations += count
                    self._record(metrics, count, time.perf_counter() - start)
                    if _crossed(before, self.env_steps, c.eval_every) and self.iterations < self.target_iterations:
                        display.status("evaluating")
                        self.evaluate_and_checkpoint()
                    elif _crossed(before, self.env_steps, c.checkpoint_every):
                        self.save("latest")
                    display.advance(metrics)
                display.status("final evaluation")
                summary = self.evaluate_and_checkpoint()
            except _StopRequested:
                display.status("saving")
                self.save("latest")
                raise self._stop.interrupted(self.env_steps) from None
        (self.run_dir / "eval_final.json").write_text(json.dumps(
            {"env_steps": self.env_steps, "updates": self.iterations, **summary}, indent=2))
        return summary

    def close(self) -> None:
        try:
            self.logger.close()
            self.checkpointer.close()
            self.evaluator.close()
            if self.loop is not self.agent:
                self.loop.close()
        finally:
            if self.lock is not None:
                self.lock.release()


class _Display:
    """A progress bar over env steps on a terminal (progress=True), one line per chunk otherwise ("lines", or True
    off a terminal), nothing with progress=False."""

    def __init__(self, trainer: BaselineTrainer):
        self.trainer, self.first = trainer, True
        mode = trainer.progress
        self.mode = ("bar" if sys.stdout.isatty() else "lines") if mode is True else (mode or "quiet")
        self._bar = None
        self._t0, self._s0 = time.monotonic(), trainer.env_steps

    def __enter__(self) -> "_Display":
        if self.mode == "bar":
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self._bar = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                                 TimeElapsedColumn(), TimeRemainingColumn())
            self._bar.__enter__()
            self._task = self._bar.add_task("", total=self.trainer.config.steps, completed=self.trainer.env_steps,
                                            info="")
        return self

    def status(self, phase: str) -> None:
        if self._bar is not None:
            self._bar.update(self._task, description=f"{self.trainer.config.agent} {phase}")
        elif self.mode == "lines" and self.first:
            print(f"{self.trainer.config.agent} on {self.trainer.config.env_id}: {phase}", flush=True)

    def advance(self, metrics: dict[str, np.ndarray]) -> None:
        self.first = False
        t = self.trainer
        speed = (t.env_steps - self._s0) / max(time.monotonic() - self._t0, 1e-9)
        ret = float(np.mean(metrics["episode_return"])) if "episode_return" in metrics else float("nan")
        last = "-" if t.last_eval is None else f"{t.last_eval:.1f}"
        info = f"{speed:,.0f} steps/s | train return {ret:.1f} | eval {last}"
        if self._bar is not None:
            self._bar.update(self._task, completed=min(t.env_steps, t.config.steps), info=info)
        elif self.mode == "lines":
            print(f"steps {t.env_steps:,}/{t.config.steps:,} | iterations {t.iterations:,} | {info}", flush=True)

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)


def train_baseline(config: Config | int | None, run_dir: str | Path, resume: bool = False,
                   progress: bool | str = True) -> dict[str, Any]:
    """``train.train`` for a baseline config (``config.agent`` != "dreamer")."""
    from mamba_rl.train import requested_steps

    trainer = (BaselineTrainer.resume(run_dir, requested_steps(config), progress) if resume
               else BaselineTrainer.new(config, run_dir, progress))
    try:
        return trainer.train()
    finally:
        trainer.close()
