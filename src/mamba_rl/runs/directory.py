"""A run directory before anything trains in it: where it may go, what a stopped or unstarted run holds, whether
it can be resumed with the budget asked for."""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
from pathlib import Path
from typing import Any

from mamba_rl.checkpoint import Checkpointer, CheckpointError
from mamba_rl.config import BUDGET_FIELDS, Config, ConfigError, validate
from mamba_rl.run_setup import read_run_config

RUN_FILES = ("config.json", "metrics.jsonl", "eval_final.json", "replay", "checkpoints", "tb")  # what a run writes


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


def seed_run_dirs(logdir: str | Path, seeds: list[int]) -> list[Path]:
    """The run directory of each seed of a `--seeds` run: LOGDIR/seed_N."""
    return [Path(logdir) / f"seed_{seed}" for seed in seeds]


def requested_budget(requested: Config | int | dict | None) -> dict[str, Any]:
    """The budget a resume asks for, as config changes: an int (a step budget), a Config's `steps` and `max_hours`,
    a dict of those fields, or None (keep the saved budget: {})."""
    if requested is None:
        return {}
    if isinstance(requested, Config):
        return {name: getattr(requested, name) for name in BUDGET_FIELDS}
    if isinstance(requested, dict):
        unknown = sorted(set(requested) - set(BUDGET_FIELDS))
        if unknown:
            raise ConfigError(f"a resume may change only the budget ({', '.join(BUDGET_FIELDS)}), not "
                              f"{', '.join(unknown)}")
        return dict(requested)
    if isinstance(requested, int) and not isinstance(requested, bool):
        return {"steps": requested}
    raise TypeError(f"a resumed run's budget is an int (steps), a dict or a Config, got {type(requested).__name__}")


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


def resumed_config(run_dir: Path, budget: dict[str, Any]) -> tuple[Config, Config]:
    """(saved, resumed): the config saved in `run_dir`, and the same with the new budget (`requested_budget`'s
    changes; {} keeps it), checked by `validate` and `check_resumable`."""
    saved = read_run_config(run_dir)
    config = dataclasses.replace(saved, **budget)
    validate(config)
    check_resumable(run_dir, saved, config)
    return saved, config


__all__ = ["RUN_FILES", "check_resumable", "check_run_dir", "requested_budget", "resumed_config", "seed_run_dirs",
           "start_over_if_unstarted"]
