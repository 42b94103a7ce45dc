"""The one training loop: it owns the run directories and drives any learner (`learner.py`) to its step budget.

Run directory layout:
    config.json          the full config (a resumed run reads it back)
    replay/              a MAMBA / Dreamer run's finished meta-episodes, one .npz each, written as the replay fills
    checkpoints/         Orbax checkpoints `latest` and `best` (learner state + counters + the loop's clocks)
    metrics.jsonl, tb/   training and evaluation metrics (JSON lines, TensorBoard)
    eval_final.json      the evaluation at the end of training

The loop: the learner advances until an evaluation or a checkpoint is due, then the loop evaluates on the fixed
held-out tasks (every eval_every env steps, once the learner can: a Dreamer run after its random prefill; the
baselines also at step 0) and saves `best` (a new best return) and `latest`, or saves only `latest` (every
checkpoint_every). A learner's metrics rows, its NaN stop (`Diverged`) and SIGINT / SIGTERM (`latest` saved at
the next safe point) are handled here, for every agent alike. At the budget: the final evaluation, also written to
eval_final.json.

Resume restores the learner's part of `latest` (learner.py), the loop's clocks, best return and time so far, and
cuts metrics.jsonl back to its rows at the checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable

from mamba_rl.checkpoint import Checkpointer
from mamba_rl.config import Config
from mamba_rl.logger import RunLogger, cut_metrics
from mamba_rl.run_lock import RunLock
from mamba_rl.run_setup import read_run_config
from mamba_rl.runs.agents import agent_of
from mamba_rl.runs.compile_cache import use_persistent_cache
from mamba_rl.runs.directory import (check_run_dir, requested_budget, resumed_config, seed_run_dirs,
                                     start_over_if_unstarted)
from mamba_rl.runs.display import Display
from mamba_rl.runs.learner import Diverged, Every, Rows, TrainingDiverged, finite_or_none, last_good_checkpoint
from mamba_rl.runs.signals import StopRequested, StopSignals


class RunRecord:
    """What the loop keeps of one run wherever its rows go: its member, clocks, best and last evaluation, and the
    wall-clock and CPU time summed over sessions."""

    resuming = config_changed = False
    run_dir: Path | None = None

    def __init__(self, eval_every: int, checkpoint_every: int):
        self.eval_every, self.checkpoint_every = eval_every, checkpoint_every
        self.member: Any = None  # the learner's member that trains this run
        self.best_return = -math.inf
        self.last_eval: float | None = None
        self.last_summary: tuple[int, dict] | None = None  # (env step, summary) of the last evaluation
        self.saved_clocks: list[int] | None = None  # the eval and checkpoint clocks of the checkpoint resumed from
        self.eval_clock = self.checkpoint_clock = None
        self.session_start, self.wall_base = time.time(), 0.0
        self.session_cpu_start, self.cpu_base = time.process_time(), 0.0

    def wall_time(self) -> float:
        """Seconds of training so far, summed over resumed sessions."""
        return self.wall_base + time.time() - self.session_start

    def cpu_time(self) -> float:
        """CPU seconds of this process's threads (XLA's included) so far, summed over resumed sessions: beside the
        wall-clock, it tells a run that had the cores to itself (~2x wall on 2 cores) from a shared one."""
        return self.cpu_base + time.process_time() - self.session_cpu_start

    def start_clocks(self) -> None:
        step = self.member.env_steps
        self.eval_clock, self.checkpoint_clock = Every(self.eval_every, step), Every(self.checkpoint_every, step)
        if self.saved_clocks is not None:
            self.eval_clock.next, self.checkpoint_clock.next = (int(c) for c in self.saved_clocks)


class Run(RunRecord):
    """One run directory's side of the loop: its writer lock, checkpointer and logger besides the record."""

    def __init__(self, run_dir: Path, config: Config, lock: RunLock, resuming: bool, config_changed: bool = False):
        super().__init__(config.eval_every, config.checkpoint_every)
        self.run_dir, self.config, self.lock = run_dir, config, lock
        self.resuming, self.config_changed = resuming, config_changed
        self.checkpointer: Checkpointer | None = None
        self.logger: RunLogger | None = None

    def open_files(self) -> None:
        """The directory and its checkpointer (the logger opens after a resume has cut metrics.jsonl back)."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.checkpointer = Checkpointer(self.run_dir / "checkpoints", writer=True)

    def open_logger(self) -> None:
        """config.json (new, or changed by the resume) and the metrics logger."""
        if not self.resuming or self.config_changed:
            (self.run_dir / "config.json").write_text(json.dumps(self.config.to_dict(), indent=2))
        self.logger = RunLogger(self.run_dir, use_tensorboard=self.config.tensorboard,
                                wandb_project=self.config.wandb, run_config=self.config.to_dict())

    def log(self, step: int, row: dict[str, Any]) -> None:
        self.logger.log(step, row)

    def log_evaluation(self, step: int, row: dict[str, Any], summary: dict[str, Any]) -> None:
        self.logger.log(step, row)  # metrics rows take numbers only: the task-set hash goes to eval_final.json

    def save_checkpoint(self, name: str, step: int, state: Any, metadata: dict[str, Any], extras: Any) -> None:
        self.checkpointer.save(name, step, state, {**metadata, "metrics_bytes": self.logger.size,
                                                   "config": self.config.to_dict()}, extras)

    def write_final(self, record: dict[str, Any]) -> None:
        (self.run_dir / "eval_final.json").write_text(json.dumps(record, indent=2))

    def last_good(self) -> str:
        return last_good_checkpoint(self.checkpointer)

    def release(self, discard_new_dir: bool) -> None:
        try:
            for part in (self.logger, self.checkpointer):
                if part is not None:
                    part.close()
        finally:
            self.lock.release(discard_new_dir=discard_new_dir and not self.resuming)


class MemoryRun(RunRecord):
    """A run without a directory (`baselines.train_agent`): its metrics rows go to `history` (training) and
    `evaluations` (held-out evaluations, with their task-set hash) and to `log_fn`; no checkpoints, no lock."""

    def __init__(self, eval_every: int, log_fn: Callable[[dict[str, Any]], None] | None = None):
        super().__init__(eval_every, checkpoint_every=2**62)
        self.log_fn = log_fn or (lambda row: None)
        self.history: list[dict[str, Any]] = []
        self.evaluations: list[dict[str, Any]] = []

    def log(self, step: int, row: dict[str, Any]) -> None:
        row = {"step": step, **row}
        self.history.append(row)
        self.log_fn(row)

    def log_evaluation(self, step: int, row: dict[str, Any], summary: dict[str, Any]) -> None:
        row = {"step": step, **row, "task_set_hash": summary["task_set_hash"]}
        self.evaluations.append(row)
        self.log_fn(row)

    def save_checkpoint(self, name: str, step: int, state: Any, metadata: dict[str, Any], extras: Any) -> None:
        pass

    def write_final(self, record: dict[str, Any]) -> None:
        pass

    def last_good(self) -> str:
        return "an in-memory run keeps no checkpoint"

    def release(self, discard_new_dir: bool) -> None:
        pass


def _open_run(requested: Config | int | dict | None, run_dir: Path, resume: bool) -> Run:
    """Check `run_dir` and take its writer lock; a new run's config, or the resumed run's saved one (with a new
    budget where `requested` gives one)."""
    check_run_dir(run_dir)
    lock = RunLock(run_dir)
    try:
        if not resume:
            if not isinstance(requested, Config):
                raise TypeError(f"a new run needs a Config, got {type(requested).__name__}")
            start_over_if_unstarted(run_dir)
            if (run_dir / "config.json").exists():
                raise FileExistsError(f"{run_dir} already holds a run: add --resume to continue it (the same "
                                      f"command line is accepted) or choose another --logdir")
            return Run(run_dir, requested, lock, resuming=False)
        budget = requested_budget(requested)
        unstarted = start_over_if_unstarted(run_dir)
        if unstarted is not None:  # nothing to resume from: the saved config from the start
            return Run(run_dir, dataclasses.replace(unstarted, **budget), lock, resuming=False)
        saved, config = resumed_config(run_dir, budget)
        return Run(run_dir, config, lock, resuming=True, config_changed=config != saved)
    except BaseException:
        lock.release(discard_new_dir=not resume)
        raise


def check_same_config(configs: list[Config]) -> None:
    """Seeds trained together share their config apart from `seed`, and each seed comes once."""
    base = {k: v for k, v in configs[0].to_dict().items() if k != "seed"}
    for config in configs[1:]:
        other = {k: v for k, v in config.to_dict().items() if k != "seed"}
        if other != base:
            differing = sorted(k for k in base.keys() | other.keys() if base.get(k) != other.get(k))
            raise ValueError(f"seeds trained together must share their config apart from `seed`; seed {config.seed}"
                             f" differs from seed {configs[0].seed} in: {', '.join(differing)}")
    seeds = [c.seed for c in configs]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"each seed once: got {seeds}")


class RunLoop:
    """Trains one run, or seeds of one config together, to the step budget; `train()` returns each run's final
    evaluation summary. Built by `new`, `resume` or `open`, which take each run directory's writer lock (held
    until `close`)."""

    @classmethod
    def new(cls, config: Config, run_dir: str | Path, progress: bool | str = True) -> RunLoop:
        """A fresh run of `config` in `run_dir`. Refused where `run_dir` already holds a run (FileExistsError) or
        where the config cannot train (ConfigError). progress: True (a progress bar on a terminal, one-line
        summaries otherwise), "lines" (one-line summaries) or False (quiet)."""
        return cls.open([config], [run_dir], resume=False, progress=progress)

    @classmethod
    def resume(cls, run_dir: str | Path, budget: int | dict | Config | None = None,
               progress: bool | str = True) -> RunLoop:
        """Continue the run in `run_dir` from its `latest` checkpoint, with its saved config; `budget` gives it a new
        one: a step budget (an int, not below the env steps already done), {"steps": ..., "max_hours": ...}, or a
        Config whose two are taken."""
        return cls.open([budget], [run_dir], resume=True, progress=progress)

    @classmethod
    def open(cls, configs: list[Config | int | dict | None], run_dirs: list[str | Path], resume: bool = False,
             progress: bool | str = True) -> RunLoop:
        """configs: one per run (with resume=True: None, or a new budget as `resume` takes it); several runs are
        seeds of one config, trained together (they must differ only in `seed`)."""
        if len(configs) != len(run_dirs) or not configs:
            raise ValueError(f"one config per run directory: got {len(configs)} configs for {len(run_dirs)} dirs")
        runs: list[Run] = []
        try:
            for config, run_dir in zip(configs, run_dirs):
                runs.append(_open_run(config, Path(run_dir), resume))
            check_same_config([run.config for run in runs])
        except BaseException:
            for run in runs:
                run.lock.release(discard_new_dir=not resume)
            raise
        return cls(runs, progress)

    @classmethod
    def in_memory(cls, learner: Any, eval_every: int, log_fn: Callable[[dict[str, Any]], None] | None = None,
                  max_seconds: float | None = None) -> RunLoop:
        """A run of a single-run `learner` without a run directory (`MemoryRun`: rows in memory and to `log_fn`, no
        checkpoints, no lock, no progress display); Ctrl-C raises KeyboardInterrupt as anywhere else."""
        run = MemoryRun(eval_every, log_fn)
        run.member = learner.members[0]
        return cls([run], progress=False, learner=learner, max_seconds=max_seconds)

    def __init__(self, runs: list[RunRecord], progress: bool | str = True, learner: Any = None,
                 max_seconds: float | None = None):
        """runs: `Run`s (their learner built here from their configs) or, with `learner` given, `MemoryRun`s.
        max_seconds: a wall-clock budget per run (summed over sessions; default: the runs' `max_hours`, 0 for
        none); the loop ends with the final evaluation after the first step that passes it."""
        if max_seconds is None and learner is None and runs[0].config.max_hours > 0:
            max_seconds = 3600.0 * runs[0].config.max_hours
        self.runs, self.progress, self.max_seconds = runs, progress, max_seconds
        self.out_of_time = False  # whether the wall-clock budget ended the training (eval_final.json says so)
        # installed while `train` runs; one for all runs: a signal stops them together
        self._stop = StopSignals(install=learner is None)
        self.learner: Any = learner
        if learner is not None:
            return
        use_persistent_cache()  # a resume on this machine finds its update compiled
        try:
            agent = agent_of(runs[0].config.agent)
            self.learner = agent.build_learner([r.config for r in runs], [r.run_dir for r in runs],
                                               [r.resuming for r in runs])
            for run, member in zip(runs, self.learner.members):
                run.member = member
                run.open_files()
                if run.resuming:
                    self._restore(run)
                run.open_logger()
        except BaseException:
            self._close(discard_new_dirs=True)
            raise

    # ----- resume -----
    def _restore(self, run: Run) -> None:
        """The run's `latest`: the learner's part (its `restore`), the loop's clocks, best return and times, and
        metrics.jsonl cut back to its rows at the checkpoint (the rows logged after it are logged again)."""
        state, meta = run.checkpointer.restore("latest", run.member.state_template())
        extras = run.checkpointer.restore_extras("latest")
        if meta.get("metrics_bytes") is not None:
            cut_metrics(run.run_dir, int(meta["metrics_bytes"]))
        problems = run.member.restore(state, meta, extras)
        metrics = run.run_dir / "metrics.jsonl"
        if int(meta.get("metrics_bytes") or 0) > (metrics.stat().st_size if metrics.exists() else 0):
            problems.append("metrics.jsonl is missing or shorter than at the checkpoint (its earlier rows are lost)")
        if problems:
            print(f"warning: {run.run_dir} no longer matches its 'latest' checkpoint: {'; '.join(problems)}. The run "
                  f"resumes from what is there, but not exactly as if it had never stopped", file=sys.stderr)
        run.best_return = float(meta["best_return"]) if meta.get("best_return") is not None else -math.inf
        run.last_eval = meta.get("last_eval")
        run.wall_base, run.cpu_base = float(meta.get("wall_time", 0.0)), float(meta.get("cpu_time", 0.0))
        if "loop" in meta:
            run.saved_clocks, last = meta["loop"]["clocks"], meta["loop"]["last_summary"]
        else:  # an older checkpoint: the clocks (log, eval, checkpoint) sat with the collection's state, or nowhere
            older = meta.get("collection") or {}
            run.saved_clocks = older["clocks"][1:] if "clocks" in older else None
            last = older.get("last_summary")
        run.last_summary = None if last is None else (int(last[0]), last[1])

    # ----- what the display reads -----
    @property
    def config(self) -> Config:
        return self.runs[0].config

    @property
    def env_steps(self) -> int:
        return self.learner.env_steps

    @property
    def planned_steps(self) -> int:
        return self.learner.planned_steps

    @property
    def updates(self) -> int:
        return self.learner.updates

    @property
    def recent_return(self) -> float | None:
        return self.learner.recent_return

    @property
    def last_eval(self) -> float | None:
        evals = [run.last_eval for run in self.runs if run.last_eval is not None]
        return sum(evals) / len(evals) if evals else None

    # ----- the loop -----
    def train(self) -> list[dict[str, Any]]:
        """Train until config.steps real env steps; returns each run's final evaluation summary. SIGINT / SIGTERM
        stop it at the next safe point with `latest` saved (TrainingInterrupted); a non-finite loss or environment
        output stops it with its checkpoints left as they were (TrainingDiverged)."""
        for run in self.runs:
            run.start_clocks()
        display = self.display = Display(self, self.progress)
        with self._stop, display:
            for run in self.runs:
                if run.resuming:
                    best = "-" if not math.isfinite(run.best_return) else f"{run.best_return:.2f}"
                    display.message(f"resuming {run.run_dir} from env step {run.member.env_steps:,} (updates "
                                    f"{run.member.updates:,}, best return {best})")
            try:
                self.learner.start(display, self._stop.check)
                # what a run stopped between an update and its periodic jobs owed first, then those jobs
                self._log(self.learner.catch_up())
                if self.learner.evaluates_at_start:
                    for run in self.runs:
                        if not run.resuming and run.member.env_steps == 0:
                            display.status("evaluating")
                            self.evaluate_and_checkpoint(run)
                live = [run for run in self.runs if not run.member.finished]
                while live:
                    for run in live:
                        self._periodic(run)
                    if not (live := [run for run in self.runs if not run.member.finished]):
                        break
                    self._log(self.learner.advance([min(run.eval_clock.next, run.checkpoint_clock.next)
                                                    for run in self.runs]))
                    if self._out_of_time():
                        self.out_of_time = True
                        display.message(f"wall-clock budget of {self.max_seconds / 3600:g} h reached at env step "
                                        f"{self.env_steps:,} of {self.planned_steps:,}: the final evaluation, "
                                        f"then the run stops (resume with a larger max_hours to go on)")
                        break
                display.status("final evaluation")
                return [self.finish(run) for run in self.runs]
            except StopRequested:
                display.status("saving")
                for run in self.runs:
                    self.save(run, "latest")
                raise self._stop.interrupted(self.env_steps) from None
            except Diverged as error:
                advice = f"; {error.advice}" if error.advice else ""
                raise TrainingDiverged(f"{error.what}; {error.stopping}. "
                                       f"{self.runs[error.member].last_good()}{advice}") from None

    def _out_of_time(self) -> bool:
        return self.max_seconds is not None and min(run.wall_time() for run in self.runs) >= self.max_seconds

    def _log(self, rows: Rows) -> None:
        for member, step, row in rows:
            run = self.runs[member]
            run.log(step, {**row, "wall_time": run.wall_time(), "cpu_time": run.cpu_time()})

    def _periodic(self, run: Run) -> None:
        """Evaluate (and checkpoint) or only checkpoint, each when its period is up."""
        step = run.member.env_steps
        if run.member.can_evaluate and run.eval_clock.due(step):
            self.display.status("evaluating")
            due_at = run.eval_clock.next
            run.eval_clock.fire(step)  # before the save inside, so a resumed run does not repeat it
            run.checkpoint_clock.fire(step)
            try:
                self.evaluate_and_checkpoint(run)
            except StopRequested:  # the evaluation was abandoned: the run saved now evaluates when resumed
                run.eval_clock.next = due_at
                raise
        elif run.checkpoint_clock.fire(step):
            self.save(run, "latest")
        self.display.refresh()

    def evaluate_and_checkpoint(self, run: Run) -> dict[str, Any]:
        """Evaluate on the held-out tasks, log it, save `best` (a new best return) and `latest`."""
        step, member = run.member.env_steps, run.member
        if run.last_summary is not None and run.last_summary[0] == step:
            return run.last_summary[1]  # already evaluated at this step
        summary = member.evaluate(self._stop.check).summary()
        run.last_summary = (step, summary)
        run.last_eval = summary["return_mean"]
        run.log_evaluation(step, {**{f"eval/{k}": v for k, v in summary.items() if k != "task_set_hash"},
                                  "wall_time": run.wall_time(), "cpu_time": run.cpu_time(),
                                  "train/updates": member.updates}, summary)
        if summary["return_mean"] > run.best_return:
            run.best_return = summary["return_mean"]
            self.save(run, "best")
        self.save(run, "latest")
        return summary

    def save(self, run: Run, name: str) -> None:
        """Checkpoint `name` of the run: the learner's state, metadata and extras, with the loop's own."""
        member = run.member
        state, learner_meta, extras = member.saved_state(name)
        metadata = {"env_steps": member.env_steps, "updates": member.updates, "wall_time": run.wall_time(),
                    "cpu_time": run.cpu_time(), "best_return": finite_or_none(run.best_return),
                    "last_eval": run.last_eval,
                    "loop": {"clocks": [run.eval_clock.next, run.checkpoint_clock.next],
                             "last_summary": run.last_summary}, **learner_meta}
        with self._stop.while_saving():
            run.save_checkpoint(name, member.env_steps, state, metadata, extras)
        member.saved(name)

    def finish(self, run: Run) -> dict[str, Any]:
        """The final evaluation (and checkpoint), also written to eval_final.json."""
        summary = self.evaluate_and_checkpoint(run)
        stopped = {"stopped_by": "max_hours", "wall_time": run.wall_time()} if self.out_of_time else {}
        run.write_final({"env_steps": run.member.env_steps, "updates": run.member.updates, **stopped, **summary})
        return summary

    def close(self) -> None:
        self._close(discard_new_dirs=False)

    def _close(self, discard_new_dirs: bool) -> None:
        try:
            if self.learner is not None:
                self.learner.close()
        finally:
            for run in self.runs:
                run.release(discard_new_dirs)


def train(config: Config | int | dict | None, run_dir: str | Path, resume: bool = False,
          progress: bool | str = True) -> dict[str, Any]:
    """Train `config` into `run_dir` (or continue it with resume=True, where `config` is None, a new step budget, a
    dict of `steps` / `max_hours`, or a Config whose two are taken); returns the final evaluation. progress: True
    (a progress bar on a terminal, one-line summaries otherwise), "lines", or False (quiet)."""
    loop = (RunLoop.resume(run_dir, config, progress) if resume
            else RunLoop.new(config, run_dir, progress))
    try:
        return loop.train()[0]
    finally:
        loop.close()


def train_seeds(config: Config | int | dict | None, seeds: list[int], logdir: str | Path, resume: bool = False,
                progress: bool | str = True) -> list[dict[str, Any]]:
    """Train `config` once per seed into LOGDIR/seed_N (or continue them with resume=True, where `config` is None
    or a new budget, as `train` takes it); returns the final evaluation of each seed. Seeds of an agent that can
    train them together (MAMBA / Dreamer) run in one process in lockstep; a baseline's, whose iterations are batched
    over tasks already, one after another."""
    run_dirs = seed_run_dirs(logdir, seeds)
    configs = [config] * len(seeds) if resume else [dataclasses.replace(config, seed=seed) for seed in seeds]
    agent = agent_of(read_run_config(run_dirs[0]).agent if resume else config.agent)
    if agent.seeds_learner is None:
        return [train(c, run_dir, resume=resume, progress=progress) for c, run_dir in zip(configs, run_dirs)]
    loop = RunLoop.open(configs, run_dirs, resume=resume, progress=progress)
    try:
        return loop.train()
    finally:
        loop.close()


__all__ = ["MemoryRun", "Run", "RunLoop", "RunRecord", "check_same_config", "train", "train_seeds"]
