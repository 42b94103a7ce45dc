"""The training loop: collect -> store -> update -> evaluate -> checkpoint -> log, resumable.

Run directory layout:
    config.json          the full config (a resumed run reads it back)
    replay/              one .npz per finished meta-episode, written as the replay fills
    checkpoints/         Orbax checkpoints `latest` and `best` (agent state + counters)
    metrics.jsonl, tb/   training and evaluation metrics (JSON lines, TensorBoard)
    eval_final.json      the evaluation at the end of training

Step counting: `env_steps` counts real environment transitions (the auto-reset steps that only return a first
observation are not counted). Updates follow the reference `train_ratio` r: after S real steps the agent has
done r * S / K updates (K sub-episodes), on top of `pretrain_updates` after the random prefill.

Resume restores the agent state (parameters, optimisers, return normalisation, slow critic), the replay, the
counters, the random streams (the policy's key, the replay-sampling generator, the envs' keys), the logging windows
and the periodic clocks, and cuts metrics.jsonl back to its rows at the checkpoint. With the functional (pure-JAX)
envs, whose state is saved whole with each `latest`, the meta-episodes under way and the policy's recurrent state
are restored too, so a resumed run gives the same metrics, bit for bit on CPU, as the run never stopped. Gymnasium
envs cannot be saved whole: there the meta-episodes under way at the checkpoint are dropped, the episodes finished
after it are kept, and the envs start new meta-episodes from reseeded streams.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import json
import math
import os
import shutil
import signal
import sys
import threading
import time
from collections import defaultdict, deque
from pathlib import Path
from typing import Any, Iterator

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.checkpoint import Checkpointer, CheckpointError
from mamba_rl.config import Config, ConfigError
from mamba_rl.dreamer.world_model import Batch
from mamba_rl.envs.observations import Observation, from_replay_fields, take, to_replay_fields
from mamba_rl.envs.vector import StepBatch
from mamba_rl.evaluate import (HELD_OUT_SEED, EvalResult, NonFiniteEnvironmentOutput, Policy, evaluate_policy,
                               non_finite_output)
from mamba_rl.logger import RunLogger, cut_metrics
from mamba_rl.replay import MetaEpisodeReplay
from mamba_rl.run_lock import RunLock
from mamba_rl.run_setup import build_agent, make_env, read_run_config


def replay_bytes_per_step(env) -> int:
    """Bytes one stored step takes in the in-memory replay: float32 vector observation, action and reward, three
    flags, and the uint8 image of an image env."""
    image = math.prod(env.image_shape) if env.image_shape is not None else 0
    return 4 * (env.obs_dim + env.action_dim + 1) + 3 + image


def replay_memory_note(env, capacity_steps: int) -> str | None:
    """A warning when a full replay would hold more than 1 GB (image envs), naming the field that bounds it."""
    per_step = replay_bytes_per_step(env)
    total_gb = capacity_steps * per_step / 1e9
    if total_gb <= 1.0:
        return None
    try:
        ram_gb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 1e9
    except (ValueError, OSError, AttributeError):
        ram_gb = float("nan")
    note = (f"note: a full replay holds {capacity_steps:,} steps x {per_step / 1e3:.1f} kB = {total_gb:.1f} GB in "
            f"memory (this machine has {ram_gb:.0f} GB); --set replay_capacity=N bounds it")
    return note + (": lower it, or the run will run out of memory" if total_gb > 0.7 * ram_gb else "")


class TrainingDiverged(RuntimeError):
    """A loss became NaN or infinite; the last good checkpoint is left untouched."""


def last_good_checkpoint(checkpointer: Checkpointer) -> str:
    """Where a stopped run's last good state is, for its error message."""
    latest = checkpointer.latest_step("latest")
    return (f"the last good checkpoint is {checkpointer.directory / 'latest'} (env step {latest}), left as it was"
            if latest is not None else "no checkpoint had been saved yet")


def check_finite_step(step: StepBatch, env_id: str, env_steps: int, checkpointer: Checkpointer) -> None:
    """TrainingDiverged when the environment returned a NaN or infinite reward or observation."""
    problem = non_finite_output(step)
    if problem is not None:
        raise TrainingDiverged(
            f"the environment {env_id} returned a non-finite {problem[0]} at env step {env_steps:,} ({problem[1]}); "
            f"stopping, nothing saved from it. {last_good_checkpoint(checkpointer)}; check the environment's step()")


class TrainingInterrupted(KeyboardInterrupt):
    """SIGINT (Ctrl-C) or SIGTERM stopped training at a safe point; `latest` was saved there first."""

    def __init__(self, env_steps: int, signal_name: str):
        super().__init__(f"{signal_name} at env step {env_steps}; 'latest' saved there")
        self.env_steps, self.signal_name = env_steps, signal_name


class _StopRequested(Exception):
    """Raised at a safe point of the loop once a stop signal came (the loop saves `latest`, then stops)."""


class StopSignals:
    """While training: SIGINT and SIGTERM are noted instead of raised, and the loop stops at its next safe point
    (after an env step, an update, or an evaluation step) with `latest` saved whole; a second signal quits at once
    (KeyboardInterrupt), except during a checkpoint save, which always finishes. Outside the `with` block, or off
    the main thread (which alone receives signals), nothing is installed and `check` never fires."""

    def __init__(self):
        self.signum: int | None = None
        self.saving = False  # a checkpoint save is under way: a second signal waits for it
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread() and not self._previous:
            self._previous = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc) -> None:
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        self._previous = {}

    def _handle(self, signum: int, frame) -> None:
        if self.signum is None:
            self.signum = signum
            os.write(2, f"\n{signal.Signals(signum).name}: stopping at the next safe point and saving 'latest' "
                        f"(send it again to quit without saving)\n".encode())
        elif not self.saving:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def while_saving(self) -> Iterator[None]:
        """Inside: a checkpoint save is under way, and a stop signal waits for it to finish."""
        self.saving = True
        try:
            yield
        finally:
            self.saving = False

    def check(self, *_: Any) -> None:
        """Raise _StopRequested if a signal came (also usable as an `on_progress` callback)."""
        if self.signum is not None:
            raise _StopRequested

    def interrupted(self, env_steps: int) -> TrainingInterrupted:
        return TrainingInterrupted(env_steps, signal.Signals(self.signum).name)


def check_run_dir(run_dir: str | Path) -> None:
    """A run directory must be a directory, or not exist yet under directories (a file in the way is named)."""
    for path in (Path(run_dir), *Path(run_dir).parents):
        if path.exists():
            if not path.is_dir():
                inside = "" if path == Path(run_dir) else f" (it would go inside {path})"
                raise FileExistsError(f"--logdir {run_dir}: {path} is a file, not a directory{inside}; choose "
                                      f"another --logdir")
            if not os.access(path, os.W_OK | os.X_OK):
                raise PermissionError(f"--logdir {run_dir}: {path} is not writable by this user; choose another "
                                      f"--logdir or fix its permissions")
            return


def wm_horizon(config: Config, env_steps: int, full_length: int) -> int:
    """World-model horizon H' (MAMBA change 3): linear from initial_wm_horizon to the full meta-episode over
    wm_horizon_steps env steps, rounded up to a multiple of horizon_bucket (so each length compiles once)."""
    if config.wm_horizon_steps == 0:
        return full_length
    fraction = min(1.0, env_steps / config.wm_horizon_steps)
    length = config.initial_wm_horizon + fraction * (full_length - config.initial_wm_horizon)
    length = int(math.ceil(length / config.horizon_bucket) * config.horizon_bucket)
    return int(min(max(length, 2), full_length))


def updates_due(config: Config, env_steps: int, num_sub_episodes: int) -> int:
    """Total updates owed after `env_steps` real steps (pretraining excluded)."""
    return int(config.train_ratio * env_steps / num_sub_episodes)


def prefill_steps(config: Config, num_envs: int, meta_episode_length: int) -> int:
    """Env steps the random prefill takes: the N envs finish their meta-episodes together, so the prefill of P
    meta-episodes ends after ceil(P / N) rounds of N x H steps (fewer if an env terminates early)."""
    return math.ceil(config.prefill_episodes / num_envs) * num_envs * meta_episode_length


def planned_updates(config: Config, num_envs: int, meta_episode_length: int, num_sub_episodes: int) -> int:
    """Updates a fresh run of `config` will have done when it stops (it steps N envs at a time, so it stops at the
    first multiple of N at or past config.steps); 0 when the budget ends inside the random prefill."""
    final_steps = math.ceil(config.steps / num_envs) * num_envs
    if final_steps < prefill_steps(config, num_envs, meta_episode_length):
        return 0
    return config.pretrain_updates + updates_due(config, final_steps, num_sub_episodes)


def check_budget(config: Config, num_envs: int, meta_episode_length: int, num_sub_episodes: int) -> None:
    """Refuse a budget under which no update would run, naming the prefill and a budget that trains."""
    if planned_updates(config, num_envs, meta_episode_length, num_sub_episodes) > 0:
        return
    prefill = prefill_steps(config, num_envs, meta_episode_length)
    if config.train_ratio == 0 and config.pretrain_updates == 0:
        raise ConfigError("train_ratio=0 and pretrain_updates=0: no update would ever run; raise train_ratio")
    if config.train_ratio > 0:
        per_update = num_sub_episodes / config.train_ratio
        after = f"then one update follows every {per_update:,.0f} steps"
    else:
        per_update, after = 0.0, f"then {config.pretrain_updates} pretraining updates follow"
    enough = max(prefill + meta_episode_length * num_envs, 10 * per_update)
    enough = int(math.ceil(enough / 1000) * 1000)
    raise ConfigError(
        f"--steps {config.steps:,} ends inside the random prefill, so no update would run: the prefill takes "
        f"{prefill:,} steps ({config.prefill_episodes} meta-episodes of {meta_episode_length} steps, "
        f"{num_envs} envs at a time), {after}. Use --steps {enough:,} or more, lower prefill_episodes "
        f"(--set prefill_episodes=N), or start with --preset mamba-tiny")


class _EpisodeBuilder:
    """Accumulates per-env rows until a meta-episode ends."""

    def __init__(self, num_envs: int):
        self.rows: list[list[dict[str, np.ndarray]]] = [[] for _ in range(num_envs)]

    @staticmethod
    def first_row(obs: Observation, action_dim: int) -> dict[str, Any]:
        return dict(**to_replay_fields(obs), action=np.zeros(action_dim, np.float32), reward=np.float32(0.0),
                    is_first=True, is_last=False, is_terminal=False)

    def start(self, i: int, obs: Observation, action_dim: int) -> None:
        self.rows[i] = [self.first_row(obs, action_dim)]

    def snapshot(self, example_row: dict[str, Any], max_length: int) -> dict[str, np.ndarray]:
        """The rows so far as arrays [N, max_length, ...] (zero-padded past each env's `length` int32[N])."""
        lengths = np.array([len(rows) for rows in self.rows], np.int32)
        arrays = {"length": lengths}
        for key, example in example_row.items():
            example = np.asarray(example)
            padded = np.zeros((len(self.rows), max_length, *example.shape), example.dtype)
            for i, rows in enumerate(self.rows):
                for t, row in enumerate(rows):
                    padded[i, t] = row[key]
            arrays[key] = padded
        return arrays

    def restore(self, arrays: dict[str, np.ndarray], example_row: dict[str, Any]) -> None:
        """The rows of a `snapshot`, as numpy scalars and arrays of the dtypes the rows had, their keys in the order
        of `example_row` (a checkpoint gives them back sorted; the replay files keep the order)."""
        keys = list(example_row)
        self.rows = [[{key: arrays[key][i, t] for key in keys} for t in range(int(length))]
                     for i, length in enumerate(arrays["length"])]

    def append(self, i: int, obs, action, reward, is_last, is_terminal) -> dict[str, np.ndarray] | None:
        self.rows[i].append(dict(**to_replay_fields(obs), action=action, reward=np.float32(reward), is_first=False,
                                 is_last=bool(is_last), is_terminal=bool(is_terminal)))
        if not is_last:
            return None
        rows, self.rows[i] = self.rows[i], []
        episode = {key: np.stack([r[key] for r in rows]) for key in rows[0]}
        episode["obs"] = episode["obs"].astype(np.float32)
        episode["action"] = episode["action"].astype(np.float32)
        episode["reward"] = episode["reward"].astype(np.float32)
        return episode


class Trainer:
    """The one stateful object: owns the env, the replay, the agent state and the run directory."""

    @classmethod
    def new(cls, config: Config, run_dir: str | Path, progress: bool | str = True) -> Trainer:
        """A fresh run of `config` in `run_dir`. Refused where `run_dir` already holds a run (FileExistsError) or
        where the budget ends inside the random prefill (ConfigError). progress: True (a progress bar on a
        terminal, one-line summaries otherwise), "lines" (one-line summaries) or False (quiet)."""
        run_dir = Path(run_dir)
        check_run_dir(run_dir)
        lock = RunLock(run_dir)
        try:
            start_over_if_unstarted(run_dir)
            if (run_dir / "config.json").exists():
                raise FileExistsError(f"{run_dir} already holds a run: add --resume to continue it (the same "
                                      f"command line is accepted) or choose another --logdir")
            return cls(config, run_dir, resuming=False, progress=progress, lock=lock)
        except BaseException:
            lock.release(discard_new_dir=True)
            raise

    @classmethod
    def resume(cls, run_dir: str | Path, steps: int | None = None, progress: bool | str = True) -> Trainer:
        """Continue the run in `run_dir` from its `latest` checkpoint, with its saved config; `steps` gives it a new
        step budget (not below the env steps already done)."""
        run_dir = Path(run_dir)
        check_run_dir(run_dir)
        lock = RunLock(run_dir)
        try:
            unstarted = start_over_if_unstarted(run_dir)
            if unstarted is not None:  # nothing to resume from: the saved config from the start
                config = unstarted if steps is None else dataclasses.replace(unstarted, steps=steps)
                return cls(config, run_dir, resuming=False, progress=progress, lock=lock)
            saved, config = resumed_config(run_dir, steps)
            if config != saved:
                (run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
            return cls(config, run_dir, resuming=True, progress=progress, lock=lock)
        except BaseException:
            lock.release()
            raise

    def __init__(self, config: Config, run_dir: Path, resuming: bool, progress: bool | str = True,
                 lock: RunLock | None = None):
        """Built by `Trainer.new` or `Trainer.resume`, which check the run directory and take its writer lock
        (held until `close`) first."""
        self.run_dir, self.config, self.progress = run_dir, config, progress
        self.lock = lock
        self._stop = StopSignals()  # installed while `train` runs
        self.env = make_env(config, config.num_envs, config.seed)
        self.full_length = self.env.meta_episode_length + 1  # H actions, H + 1 observations
        if not resuming:
            try:
                check_budget(config, self.env.num_envs, self.env.meta_episode_length, self.env.num_sub_episodes)
                if config.replay_capacity < self.full_length:  # the replay would hold nothing to sample from
                    raise ConfigError(f"replay_capacity={config.replay_capacity:,} steps is less than one meta-episode "
                                      f"of {config.env_id} ({self.full_length:,} steps): no update could sample a "
                                      f"batch; give at least {self.full_length:,} (the reference keeps 1,000,000)")
            except ConfigError:
                self.env.close()
                raise
        self.run_dir.mkdir(parents=True, exist_ok=True)
        note = replay_memory_note(self.env, config.replay_capacity)
        if note:
            print(note, file=sys.stderr)
        self.agent = build_agent(config, self.env)
        self.checkpointer = Checkpointer(self.run_dir / "checkpoints", writer=True)
        self.env_steps = 0
        self.updates = 0
        self.best_return = -math.inf
        self.last_eval: float | None = None
        self.recent_returns: deque[float] = deque(maxlen=20)  # returns of the last finished training meta-episodes
        self._last_summary: tuple[int, dict] | None = None
        self._session_start = time.time()
        self._wall_time_base = 0.0
        self._session_cpu_start, self._cpu_time_base = time.process_time(), 0.0
        self._compiled: set = set()  # (function, argument shapes) already compiled by `compile_ahead`
        self.builder: _EpisodeBuilder | None = None  # set by `start_collection`
        self._resumed: tuple[dict, dict | None] | None = None  # (metadata, extras) of the checkpoint resumed from
        if resuming:
            self._resume()
        else:
            (self.run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
            self.replay = MetaEpisodeReplay(self.run_dir / "replay", config.replay_capacity)
            self.state = self.agent.init_state()
        # a run that resumes exactly needs the files evicted after its checkpoint: they go after the next one
        self.replay.defer_deletes = self.env.can_snapshot
        # Keys and numpy generators derive from (seed, how far the run got); a resumed run continues the saved ones
        # (a checkpoint from before they were saved is seeded anew from its counters).
        self.key = jax.random.fold_in(jax.random.PRNGKey(config.seed), self.updates)
        self.rng = np.random.default_rng([config.seed, self.updates, self.env_steps])
        if self._resumed is not None:
            meta, extras = self._resumed
            if extras is not None:
                self.key = jnp.asarray(extras["key"], jnp.uint32)
            if meta.get("rng") is not None:
                self.rng.bit_generator.state = meta["rng"]
        self.logger = RunLogger(self.run_dir, use_tensorboard=config.tensorboard, wandb_project=config.wandb,
                                run_config=config.to_dict())

    # ----- resume -----
    def _resume(self) -> None:
        """Restore the checkpoint `latest`. Where the training envs were saved whole (the functional envs), the run
        continues exactly: the replay is cut back to the checkpoint's episodes (the envs collect the later ones
        again), metrics.jsonl to its rows then, and `start_collection` restores the meta-episodes under way,
        the policy state and the logging windows. Otherwise (Gymnasium envs) the episodes finished after the
        checkpoint are kept and counted, and the meta-episodes under way are dropped (the envs start new ones)."""
        state, meta = self.checkpointer.restore("latest", self.agent.init_state())
        # Uncommitted arrays, as a fresh run's: the update lowers to the same program (one a cache may hold)
        self.state = jax.tree_util.tree_map(
            lambda x: x if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else jnp.asarray(np.asarray(x)), state)
        extras = self.checkpointer.restore_extras("latest")
        self._resumed = (meta, extras)
        if meta.get("metrics_bytes") is not None:  # the rows logged after the checkpoint are logged again
            cut_metrics(self.run_dir, int(meta["metrics_bytes"]))
        replay_dir, capacity = self.run_dir / "replay", self.config.replay_capacity
        if extras is not None and "env" in extras and self.env.can_snapshot:
            self.replay = MetaEpisodeReplay.load(replay_dir, capacity, resume_at=int(meta["replay_next_index"]))
            self.env_steps = int(meta["env_steps"])
        else:
            self.replay = MetaEpisodeReplay.load(replay_dir, capacity)
            # Episodes finished after the checkpoint are in the replay too; count their steps.
            later = [self.replay[i] for i, index in enumerate(self.replay.episode_indices)
                     if index >= meta["replay_next_index"]]
            self.env_steps = int(meta["env_steps"]) + sum(len(ep["reward"]) - 1 for ep in later)
        self._report_inexact_resume(meta, extras)
        self.updates = int(meta["updates"])
        self.best_return = float(meta["best_return"]) if meta.get("best_return") is not None else -math.inf
        self.last_eval = meta.get("last_eval")
        self._wall_time_base = float(meta.get("wall_time", 0.0))
        self._cpu_time_base = float(meta.get("cpu_time", 0.0))
        # Continue the training envs' task stream where the checkpoint left it (a run saved before this was
        # recorded starts it from the seed again).
        if meta.get("env_rng") is not None:
            self.env.set_rng_state(meta["env_rng"])

    def _report_inexact_resume(self, meta: dict, extras: dict | None) -> None:
        """One line on stderr where the run's files no longer match its `latest` checkpoint (a replay file deleted,
        changed or added, `extras` or metrics.jsonl gone): the resume goes on from what is there, not exactly."""
        problems = []
        if "replay_files" in meta:  # checkpoints from before the manifest was saved are not checked
            # the files from replay_next_index on were finished after the checkpoint (collected again, or kept)
            differences = self.replay.manifest_differences(meta["replay_files"], int(meta["replay_next_index"]))
            problems += [f"replay files {difference}" for difference in differences]
        if extras is None:
            problems.append("the checkpoint's extras/ (the policy's key and the envs under way) is missing")
        metrics = self.run_dir / "metrics.jsonl"
        if int(meta.get("metrics_bytes") or 0) > (metrics.stat().st_size if metrics.exists() else 0):
            problems.append("metrics.jsonl is missing or shorter than at the checkpoint (its earlier rows are lost)")
        if problems:
            print(f"warning: {self.run_dir} no longer matches its 'latest' checkpoint: {'; '.join(problems)}. The run "
                  f"resumes from what is there, but not exactly as if it had never stopped", file=sys.stderr)

    # ----- pieces -----
    def _next_key(self) -> jax.Array:
        self.key, key = jax.random.split(self.key)
        return key

    def batch_length(self) -> int:
        """Time steps of the next training batch (the world-model horizon, or the chunk length)."""
        c = self.config
        return wm_horizon(c, self.env_steps, self.full_length) if c.sampling == "full" else c.chunk_length

    def _sample_batch(self) -> Batch:
        c = self.config
        sample = self.replay.sample_full if c.sampling == "full" else self.replay.sample_chunks
        data = sample(self.rng, c.batch_size, self.batch_length())
        obs = jax.tree_util.tree_map(jnp.asarray, from_replay_fields(data))
        return Batch(obs=obs, action=jnp.asarray(data["action"]),
                     reward=jnp.asarray(data["reward"]), is_first=jnp.asarray(data["is_first"]),
                     is_terminal=jnp.asarray(data["is_terminal"]), mask=jnp.asarray(data["mask"]))

    def wall_time(self) -> float:
        """Seconds of training so far, summed over resumed sessions."""
        return self._wall_time_base + time.time() - self._session_start

    def cpu_time(self) -> float:
        """CPU seconds of this process's threads (XLA's included) so far, summed over resumed sessions: beside the
        wall-clock, it tells a run that had the cores to itself (~2x wall on 2 cores) from a shared one."""
        return self._cpu_time_base + time.process_time() - self._session_cpu_start

    def _metadata(self) -> dict[str, Any]:
        meta = {"env_steps": self.env_steps, "updates": self.updates, "wall_time": self.wall_time(),
                "cpu_time": self.cpu_time(),
                "best_return": None if not math.isfinite(self.best_return) else self.best_return,
                "last_eval": self.last_eval, "replay_next_index": self.replay.next_index,
                "env_rng": self.env.rng_state(), "rng": self.rng.bit_generator.state,
                "metrics_bytes": self.logger.size, "config": self.config.to_dict(),
                "replay_files": self.replay.file_manifest()}
        if self.builder is not None:
            clocks = (self._log_clock, self._eval_clock, self._checkpoint_clock)
            meta["collection"] = {
                "prefilled": self.prefilled, "clocks": [clock.next for clock in clocks],
                "metric_sums": dict(self.metric_sums), "finished_returns": self.finished_returns,
                "recent_returns": list(self.recent_returns), "last_summary": self._last_summary}
        return meta

    def _collection_extras(self) -> dict[str, Any]:
        """The arrays a resumed run continues from: the policy's key and, where the envs can be saved whole, their
        state, the meta-episodes under way, the last observations and the policy's recurrent state."""
        extras: dict[str, Any] = {"key": np.asarray(self.key)}
        snapshot = self.env.snapshot() if self.builder is not None and self.env.can_snapshot else None
        if snapshot is not None:
            example_row = self.builder.first_row(take(self.obs, 0), self.env.action_dim)
            extras.update(env=snapshot, episodes=self.builder.snapshot(example_row, self.full_length),
                          obs=jax.tree_util.tree_map(np.asarray, self.obs), is_first=np.asarray(self.is_first),
                          carry={str(i): np.asarray(leaf) for i, leaf in enumerate(jax.tree_util.tree_leaves(
                              self.carry))})
        return extras

    def save(self, name: str) -> None:
        extras = self._collection_extras() if name == "latest" else None
        with self._stop.while_saving():
            self.checkpointer.save(name, self.env_steps, self.state, self._metadata(), extras)
        if name == "latest":
            self.replay.delete_evicted_files()
        release_freed_memory()  # what the evaluation and the checkpoint writer freed, before the next update

    def evaluate(self, episodes: int | None = None, seed: int = HELD_OUT_SEED) -> EvalResult:
        policy = Policy(self.agent, self.state, seed=self.config.seed)
        try:
            return evaluate_policy(policy, episodes or self.config.eval_tasks, seed, on_progress=self._stop.check)
        except NonFiniteEnvironmentOutput as error:  # the environment's fault, reported as training's NaN stop
            raise TrainingDiverged(f"{error} (the evaluation at env step {self.env_steps:,} of {self.config.env_id})"
                                   f"; stopping. {last_good_checkpoint(self.checkpointer)}") from None

    def _evaluate_and_checkpoint(self) -> dict[str, float]:
        if self._last_summary is not None and self._last_summary[0] == self.env_steps:
            return self._last_summary[1]  # already evaluated at this step
        summary = self.evaluate().summary()
        self._last_summary = (self.env_steps, summary)
        self.last_eval = summary["return_mean"]
        # metrics rows take numbers only: the task-set hash (the same at every evaluation) goes to eval_final.json
        self.logger.log(self.env_steps, {**{f"eval/{k}": v for k, v in summary.items() if k != "task_set_hash"},
                                         "wall_time": self.wall_time(), "cpu_time": self.cpu_time(),
                                         "train/updates": self.updates})
        if summary["return_mean"] > self.best_return:
            self.best_return = summary["return_mean"]
            self.save("best")
        self.save("latest")
        return summary

    # ----- the loop, in pieces that `MultiSeedTrainer` drives for several seeds at once -----
    def train(self) -> dict[str, Any]:
        """Train until config.steps real env steps; returns the final evaluation summary. SIGINT / SIGTERM stop
        it at the next safe point with `latest` saved (TrainingInterrupted)."""
        self.start_collection()
        display = _Display(self, self.progress)
        with self._stop, display:
            try:
                # updates and periodic jobs first: a run resumed from a stop between them finishes what was owed
                while True:
                    while self.updates_owed() > 0:
                        batch, key = self._sample_batch(), self._next_key()
                        compile_ahead(self.agent.train_step, (self.state, batch, key), self._compiled, display)
                        display.status(self.update_phase())
                        self.state, metrics = self.agent.train_step(self.state, batch, key)
                        self.record_update(jax.device_get(metrics))
                        display.refresh()
                        self._stop.check()
                    self.periodic_jobs(display)
                    if self.finished:
                        break
                    self.collect(self.policy_actions())
                    self._stop.check()
                display.status("final evaluation")
                return self.finish()
            except _StopRequested:
                display.status("saving")
                self.save("latest")
                raise self._stop.interrupted(self.env_steps) from None

    @property
    def finished(self) -> bool:
        return self.env_steps >= self.config.steps

    def start_collection(self) -> None:
        """Reset the training envs and the schedules; a resumed run restores what its checkpoint saved of them
        (all of it where the envs can be saved whole, see `_resume`)."""
        c, env = self.config, self.env
        self.builder = _EpisodeBuilder(env.num_envs)
        self.obs = env.reset()
        for i in range(env.num_envs):
            self.builder.start(i, take(self.obs, i), env.action_dim)
        self.is_first = np.ones(env.num_envs, bool)
        self.carry = self.agent.init_carry(env.num_envs)
        self.metric_sums: dict[str, list[float]] = defaultdict(list)
        self.finished_returns: list[float] = []  # training meta-episodes finished since the last metrics line
        self.prefilled = self.replay.num_episodes >= c.prefill_episodes
        self._log_clock = _Every(c.log_every, self.env_steps)
        self._eval_clock = _Every(c.eval_every, self.env_steps)
        self._checkpoint_clock = _Every(c.checkpoint_every, self.env_steps)
        self._start_time, self._start_steps = time.time(), self.env_steps
        if self._resumed is not None:
            self._restore_collection(*self._resumed)
            self._resumed = None

    def _restore_collection(self, meta: dict[str, Any], extras: dict[str, Any] | None) -> None:
        saved = meta.get("collection")
        if saved is not None:  # a checkpoint from before these were saved starts them anew
            self.metric_sums.update({key: list(values) for key, values in saved["metric_sums"].items()})
            self.finished_returns = list(saved["finished_returns"])
            self.recent_returns.extend(saved["recent_returns"])
            self.prefilled = self.prefilled or bool(saved["prefilled"])
            for clock, position in zip((self._log_clock, self._eval_clock, self._checkpoint_clock), saved["clocks"]):
                clock.next = int(position)
            last = saved["last_summary"]
            self._last_summary = None if last is None else (int(last[0]), last[1])
        if extras is None or "env" not in extras or not self.env.can_snapshot:
            return
        self.env.restore_snapshot(extras["env"])
        self.obs = extras["obs"]
        self.builder.restore(extras["episodes"], self.builder.first_row(take(self.obs, 0), self.env.action_dim))
        self.is_first = np.asarray(extras["is_first"], bool)
        leaves, treedef = jax.tree_util.tree_flatten(self.carry)
        self.carry = jax.tree_util.tree_unflatten(
            treedef, [jnp.asarray(extras["carry"][str(i)], leaf.dtype) for i, leaf in enumerate(leaves)])

    def policy_actions(self) -> np.ndarray:
        """Actions [N, A] for the current observations: uniform random during the prefill, then the actor's."""
        if not self.prefilled:
            return self._random_actions()
        actions, self.carry = self.agent.act(self.state.world_model, self.state.actor, self.carry,
                                             jax.tree_util.tree_map(jnp.asarray, self.obs),
                                             jnp.asarray(self.is_first), self._next_key())
        return np.asarray(actions)

    def collect(self, actions: np.ndarray) -> None:
        """One step of the N training envs; finished meta-episodes go to the replay."""
        env = self.env
        step = env.step(self.agent.env_actions(actions))
        check_finite_step(step, self.config.env_id, self.env_steps, self.checkpointer)
        stored_actions = actions.astype(np.float32)
        is_terminal = step.is_terminal | (step.is_last & self.config.meta_episode_end_terminal)  # bool[N]
        for i in range(env.num_envs):
            if step.is_first[i]:
                self.builder.start(i, take(step.obs, i), env.action_dim)
                continue
            episode = self.builder.append(i, take(step.obs, i), stored_actions[i], step.reward[i], step.is_last[i],
                                          is_terminal[i])
            if episode is not None:
                self.replay.add(episode)
                self.finished_returns.append(float(episode["reward"].sum()))  # the first entry's reward is 0
                self.recent_returns.append(self.finished_returns[-1])
        self.env_steps += int((~step.is_first).sum())
        self.obs, self.is_first = step.obs, step.is_first
        if not self.prefilled and self.replay.num_episodes >= self.config.prefill_episodes:
            self.prefilled = True
            self.carry = self.agent.init_carry(env.num_envs)
            self.is_first = np.ones(env.num_envs, bool)  # the policy starts its own latent mid-episode

    def updates_owed(self) -> int:
        """Updates still owed: pretrain_updates right after the prefill, then train_ratio * steps / K in total."""
        if not self.prefilled:
            return 0
        c = self.config
        return c.pretrain_updates + updates_due(c, self.env_steps, self.env.num_sub_episodes) - self.updates

    @property
    def recent_return(self) -> float | None:
        """Mean return of the last (up to 20) finished training meta-episodes (exploring policy or prefill)."""
        return float(np.mean(self.recent_returns)) if self.recent_returns else None

    def update_phase(self) -> str:
        return "pretraining" if self.updates < self.config.pretrain_updates else "training"

    def record_update(self, metrics: dict[str, np.ndarray]) -> None:
        """Count an update that has been applied to `state`; stop the run if one of its losses is not finite."""
        bad = [k for k, v in metrics.items() if not np.isfinite(v)]
        if bad:
            raise TrainingDiverged(f"non-finite loss at update {self.updates + 1} ({', '.join(bad)}); stopping. "
                                   f"{last_good_checkpoint(self.checkpointer)}; try a lower learning rate "
                                   f"(model_lr / actor_lr / critic_lr)")
        self.updates += 1
        for k, v in metrics.items():
            self.metric_sums[k].append(float(v))

    def state_needed(self) -> bool:
        """Whether `periodic_jobs` will read `state` now (an evaluation or a checkpoint is due)."""
        return (self._eval_clock.due(self.env_steps) and self.prefilled) or self._checkpoint_clock.due(self.env_steps)

    def periodic_jobs(self, display: _Display) -> None:
        """Log the training metrics, evaluate (and checkpoint) or only checkpoint, each when its period is up."""
        if self._log_clock.fire(self.env_steps):
            self._log_training_metrics()
        if self.prefilled and self._eval_clock.due(self.env_steps):
            display.status("evaluating")
            due_at = self._eval_clock.next
            self._eval_clock.fire(self.env_steps)  # before the save inside, so a resumed run does not repeat it
            self._checkpoint_clock.fire(self.env_steps)
            try:
                self._evaluate_and_checkpoint()
            except _StopRequested:  # the evaluation was abandoned: the run saved now evaluates when resumed
                self._eval_clock.next = due_at
                raise
        elif self._checkpoint_clock.fire(self.env_steps):
            self.save("latest")
        display.refresh()

    def finish(self) -> dict[str, Any]:
        """The final evaluation (and checkpoint), also written to eval_final.json."""
        summary = self._evaluate_and_checkpoint()
        (self.run_dir / "eval_final.json").write_text(json.dumps(
            {"env_steps": self.env_steps, "updates": self.updates, **summary}, indent=2))
        return summary

    def _log_training_metrics(self) -> None:
        elapsed = max(time.time() - self._start_time, 1e-9)
        logged = {k: float(np.mean(v)) for k, v in self.metric_sums.items()}
        if self.finished_returns:  # the training meta-episodes' returns, as SB3's ep_rew_mean
            logged["train/episode_return"] = float(np.mean(self.finished_returns))
            logged["train/episodes"] = len(self.finished_returns)
        logged.update({"wall_time": self.wall_time(), "cpu_time": self.cpu_time(), "train/updates": self.updates,
                       "train/replay_episodes": self.replay.num_episodes,
                       "train/steps_per_second": (self.env_steps - self._start_steps) / elapsed,
                       "train/wm_horizon": wm_horizon(self.config, self.env_steps, self.full_length)})
        self.logger.log(self.env_steps, logged)
        self.metric_sums.clear()
        self.finished_returns.clear()

    def _random_actions(self) -> np.ndarray:
        n, a = self.env.num_envs, self.env.action_dim
        if self.env.discrete:
            return np.eye(a, dtype=np.float32)[self.rng.integers(0, a, n)]
        return self.rng.uniform(-1.0, 1.0, (n, a)).astype(np.float32)

    def close(self) -> None:
        try:
            self.logger.close()
            self.checkpointer.close()
            self.env.close()
        finally:
            if self.lock is not None:
                self.lock.release()


def open_trainer(config: Config | int | None, run_dir: str | Path, resume: bool = False,
                 progress: bool | str = True) -> Trainer:
    """`Trainer.new(config, ...)`, or with resume=True `Trainer.resume` keeping the saved config, with a new step
    budget where `config` gives one (an int, or a Config whose `steps` is taken; None keeps the saved budget)."""
    if not resume:
        if not isinstance(config, Config):
            raise TypeError(f"a new run needs a Config, got {type(config).__name__}")
        return Trainer.new(config, run_dir, progress=progress)
    return Trainer.resume(run_dir, steps=requested_steps(config), progress=progress)


def resumed_config(run_dir: Path, steps: int | None) -> tuple[Config, Config]:
    """(saved, resumed): the config saved in `run_dir`, and the same with the new step budget `steps` (None keeps
    it), checked by `check_resumable`."""
    saved = read_run_config(run_dir)
    config = saved if steps is None else dataclasses.replace(saved, steps=steps)
    check_resumable(run_dir, saved, config)
    return saved, config


RUN_FILES = ("config.json", "metrics.jsonl", "eval_final.json", "replay", "checkpoints", "tb")  # what a run writes


def start_over_if_unstarted(run_dir: Path) -> Config | None:
    """A run that was stopped before its first `latest` checkpoint (killed during the first compile, evaluation or
    save) has nothing to resume from: its own files are removed (nothing else in the directory), one line says so,
    and its saved config is returned for a new start. None where the directory holds no such run. The caller holds
    the directory's writer lock, so no live run is cleared."""
    if not (run_dir / "config.json").exists():
        return None
    checkpointer = Checkpointer(run_dir / "checkpoints", writer=True)  # the caller holds the writer lock
    try:
        if checkpointer.latest_step("latest") is not None:
            return None
    finally:
        checkpointer.close()
    saved = read_run_config(run_dir)  # a damaged config.json is an error here, not a silent start over
    for name in RUN_FILES:
        path = run_dir / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
    print(f"{run_dir} holds a run that stopped before its first checkpoint (nothing to resume from): starting it "
          f"over", file=sys.stderr)
    return saved


def requested_steps(requested: Config | int | None) -> int | None:
    """The step budget a resume asks for: an int, a Config's `steps`, or None (keep the saved budget)."""
    return requested if isinstance(requested, int) or requested is None else requested.steps


def check_resumable(run_dir: Path, saved: Config, config: Config) -> None:
    """Before anything is built: the run has a `latest` checkpoint, and a new step budget is not below the env steps
    saved there (the saved budget itself is kept as it is: a finished run resumed writes its final evaluation
    again, from the one saved). The caller holds the run directory's writer lock."""
    checkpointer = Checkpointer(run_dir / "checkpoints", writer=True)
    try:
        done = checkpointer.latest_step("latest")
    finally:
        checkpointer.close()
    if done is None:
        raise CheckpointError(f"cannot resume {run_dir}: no 'latest' checkpoint in {run_dir / 'checkpoints'} (the "
                              f"run stopped before its first checkpoint; start it anew in another --logdir)")
    if config.steps != saved.steps and config.steps < done:
        raise ConfigError(f"--steps {config.steps:,} is below the {done:,} env steps {run_dir} has already done: "
                          f"give more than {done:,} to train on, or leave --steps out to keep its budget of "
                          f"{saved.steps:,}")


def compile_ahead(fn, args: tuple, compiled: set, display: _Display) -> None:
    """Compile the jitted update `fn` for these argument shapes before its first call, then hand the compiler's
    freed memory back to the OS. XLA's compiler leaves ~0.7 GB of freed heap that glibc keeps, and the update's
    ~1 GB of temporaries would come on top of it: on PRN this is a peak of 2.6 GB against 1.9 GB. The jitted call
    that follows finds the executable in JAX's compilation cache."""
    signature = (id(fn), tuple((np.shape(x), str(getattr(x, "dtype", ""))) for x in jax.tree_util.tree_leaves(args)))
    if signature in compiled or not hasattr(fn, "lower"):  # a plain function (tests) has nothing to compile
        return
    batch_length = np.shape(args[1].reward)[-1] if hasattr(args[1], "reward") else None
    display.compiling(first=not compiled, batch_length=batch_length)  # once per batch length
    start = time.monotonic()
    fn.lower(*args).compile()
    display.compiled(time.monotonic() - start)
    compiled.add(signature)
    release_freed_memory()


def release_freed_memory() -> None:
    """Return freed heap pages to the OS (glibc's malloc_trim); a no-op where there is no glibc."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


class _Every:
    """A period on a growing counter: `due` once the counter passes the next multiple, `fire` also moves on."""

    def __init__(self, period: int, start: int):
        self.period = period
        self.next = (start // period + 1) * period

    def due(self, value: int) -> bool:
        return value >= self.next

    def fire(self, value: int) -> bool:
        if value < self.next:
            return False
        self.next = (value // self.period + 1) * self.period
        return True


LINE_EVERY_S = 30.0  # seconds between one-line summaries when the output is not a terminal


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}:{rest // 60:02d}:{rest % 60:02d}" if hours else f"{rest // 60}:{rest % 60:02d}"


class _Display:
    """What a run shows while it trains: a rich progress bar on a terminal (phase, env steps, updates, last eval
    return, training meta-episode return, steps/s, elapsed, ETA), else one-line summaries every LINE_EVERY_S
    seconds and after each evaluation; and a message while the update compiles.

    The ETA is the remaining env steps over the speed measured since the first update finished, compile time left
    out: before that (the random prefill is fast, the first compile slow) the speed says nothing about the rest.
    progress: True (bar on a terminal, lines otherwise), "lines", or False (nothing)."""

    def __init__(self, trainer: Trainer, progress: bool | str = True):
        self.trainer = trainer
        if isinstance(progress, str) and progress != "lines":
            raise ValueError(f"progress must be True, False or 'lines', got {progress!r}")
        if not progress:
            self.mode = "off"
        else:
            self.mode = "bar" if progress != "lines" and sys.stdout.isatty() else "lines"
        self._progress = None
        self._task = None
        self._phase = "prefill"
        self._last_refresh = 0.0
        self._compile_seconds = 0.0  # total time spent compiling, left out of the speed
        self._anchor: tuple[float, int, float] | None = None  # (time, env steps, compile seconds) at the first update
        self._last_line = 0.0
        self._last_line_eval: float | None = None

    def __enter__(self):
        t = self.trainer
        self._t0, self._s0, self._u0 = time.monotonic(), t.env_steps, t.updates
        self._last_line = self._t0
        if self.mode == "bar":
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(
                TextColumn("[bold]{task.fields[phase]:<16}"), BarColumn(bar_width=20),
                TextColumn("{task.completed:>9,.0f}/{task.total:,.0f} steps"),
                TextColumn("upd {task.fields[updates]:>6}"), TextColumn("eval {task.fields[eval]:>7}"),
                TextColumn("ret {task.fields[ret]:>7}"), TextColumn("{task.fields[sps]:>6} st/s"),
                TimeElapsedColumn(), TextColumn("eta {task.fields[eta]}"))
            self._progress.__enter__()
            self._task = self._progress.add_task("train", total=t.config.steps, completed=t.env_steps,
                                                 phase=self._phase, updates=t.updates, eval="-", ret="-", sps="-",
                                                 eta="-")
        elif self.mode == "lines":
            print(f"training {t.config.env_id} ({t.config.preset}) to {t.config.steps:,} env steps", flush=True)
        return self

    def message(self, text: str) -> None:
        """A line above the bar (or on its own line without one)."""
        if self.mode == "bar":
            self._progress.console.print(text, markup=False, highlight=False)
        elif self.mode == "lines":
            print(text, flush=True)

    def compiling(self, first: bool, batch_length: int | None = None) -> None:
        length = f" for batch length {batch_length}" if batch_length else ""
        self.message(f"compiling the update{length}, ~1-2 min the first time" if first else
                     f"compiling the update{length} (a new world-model horizon)")
        self.status("compiling update")

    def compiled(self, seconds: float) -> None:
        self._compile_seconds += seconds
        self.message(f"update compiled in {seconds:.0f} s")

    def status(self, phase: str) -> None:
        if phase != self._phase:
            self._phase = phase
            self.refresh(force=True)

    def speed(self) -> float | None:
        """Env steps per second since the first update finished, compile time excluded (None before)."""
        if self._anchor is None:
            return None
        start, steps, compile_seconds = self._anchor
        seconds = time.monotonic() - start - (self._compile_seconds - compile_seconds)
        done = self.trainer.env_steps - steps
        return done / seconds if done > 0 and seconds > 0 else None

    def eta(self) -> float | None:
        speed = self.speed()
        remaining = max(self.trainer.config.steps - self.trainer.env_steps, 0)
        return remaining / speed if speed else None

    def refresh(self, force: bool = False) -> None:
        if self.mode == "off":
            return
        now = time.monotonic()
        t = self.trainer
        if self._anchor is None and t.updates > self._u0:
            self._anchor = (now, t.env_steps, self._compile_seconds)
        if self.mode == "lines":
            evaluated = t.last_eval is not None and t.last_eval != self._last_line_eval
            if evaluated or now - self._last_line >= LINE_EVERY_S:
                self.print_line()
            return
        if not force and now - self._last_refresh < 0.5:
            return
        self._last_refresh = now
        speed = self.speed() or (t.env_steps - self._s0) / max(now - self._t0, 1e-9)
        eta = self.eta()
        ret = t.recent_return
        self._progress.update(self._task, completed=min(t.env_steps, t.config.steps), phase=self._phase,
                              updates=t.updates, sps=f"{speed:,.0f}", eta="-" if eta is None else _clock(eta),
                              eval="-" if t.last_eval is None else f"{t.last_eval:.1f}",
                              ret="-" if ret is None else f"{ret:.1f}")

    def summary_line(self) -> str:
        t = self.trainer
        now = time.monotonic()
        speed = self.speed() or (t.env_steps - self._s0) / max(now - self._t0, 1e-9)
        eta, ret = self.eta(), t.recent_return
        return (f"steps {t.env_steps:,}/{t.config.steps:,} | updates {t.updates:,} | {speed:,.0f} steps/s | "
                f"train return {'-' if ret is None else f'{ret:.1f}'} | "
                f"eval {'-' if t.last_eval is None else f'{t.last_eval:.1f}'} | {self._phase} | "
                f"elapsed {_clock(now - self._t0)} | eta {'-' if eta is None else _clock(eta)}")

    def print_line(self) -> None:
        self._last_line = time.monotonic()
        self._last_line_eval = self.trainer.last_eval
        print(self.summary_line(), flush=True)

    def __exit__(self, *exc):
        if self._progress is not None:
            self.refresh(force=True)
            self._progress.__exit__(*exc)
        elif self.mode == "lines" and exc[0] is None:
            self.print_line()


def train(config: Config, run_dir: str | Path, resume: bool = False, progress: bool | str = True) -> dict[str, Any]:
    """Train `config` into `run_dir` (or continue it with resume=True); returns the final evaluation. progress:
    True (a progress bar on a terminal, one-line summaries otherwise), "lines", or False (quiet)."""
    agent = read_run_config(run_dir).agent if resume else config.agent
    if agent != "dreamer":  # a model-free baseline: its own loop, the same run directory
        from mamba_rl.baselines.run import train_baseline

        return train_baseline(config, run_dir, resume=resume, progress=progress)
    trainer = open_trainer(config, run_dir, resume=resume, progress=progress)
    try:
        return trainer.train()
    finally:
        trainer.close()
