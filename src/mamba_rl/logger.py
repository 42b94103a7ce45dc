"""Run metrics: one JSON line per `log` call in `metrics.jsonl`, mirrored as TensorBoard scalars.

Each line is `{"step": ..., "time": ..., <metric>: <value>, ...}` where `time` is wall-clock seconds since
this logger was opened (it restarts from 0 when a run is resumed; `step` is what continues). Non-finite
values are written as `null` (JSON has no NaN) and are not sent to TensorBoard. The file is opened for
appending, so a resumed run adds to it; a trainer resuming from a checkpoint first cuts it back to the size it had
when that checkpoint was saved (`cut_metrics`), so the rows logged after it are not there twice.

Weights & Biases is opt-in (`wandb_project`, the `[wandb]` extra): the same scalars go to a W&B run whose id is
kept in `wandb_id.txt`, so that a resumed run continues the same W&B run.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import time
import uuid
import warnings
from collections.abc import Mapping
from numbers import Integral, Real
from pathlib import Path
from typing import Any

import numpy as np

from mamba_rl.atomic_file import write_atomically

METRICS_FILE = "metrics.jsonl"
TENSORBOARD_DIR = "tb"
WANDB_ID_FILE = "wandb_id.txt"
WANDB_INSTALL_HINT = "pip install 'mamba-rl[wandb]' (or pip install wandb)"
_RESERVED_KEYS = ("step", "time")


def _to_json_number(key: str, value: Any) -> int | float | None:
    """A metric value as an int, a finite float, or None for NaN / infinity."""
    if hasattr(value, "shape") and getattr(value, "shape") == ():  # numpy / jax 0-d arrays
        value = value.item()
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, Integral):
        return int(value)
    if isinstance(value, Real):
        value = float(value)
        return value if math.isfinite(value) else None
    raise TypeError(f"metric {key!r} must be a number, got {type(value).__name__} ({value!r})")


class RunLogger:
    """Appends metrics to `directory/metrics.jsonl` and (optionally) TensorBoard under `directory/tb`."""

    def __init__(self, directory: str | Path, use_tensorboard: bool = True, wandb_project: str = "",
                 run_config: Mapping[str, Any] | None = None):
        """wandb_project: also log to this Weights & Biases project ('' = off), with `run_config` as the W&B run's
        config; ImportError naming the pip command when wandb is not installed."""
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.metrics_path = self.directory / METRICS_FILE
        self._start_time = time.monotonic()
        needs_newline = self._ends_mid_line(self.metrics_path)
        self._file = open(self.metrics_path, "a", encoding="utf-8")
        if needs_newline:  # a crash cut the last line short; keep our first line separate from it
            self._file.write("\n")
            self._file.flush()
        self._writer = None
        if use_tensorboard:
            from tensorboardX import SummaryWriter  # ~0.4 s to import: only when TensorBoard files are written

            self._writer = SummaryWriter(str(self.directory / TENSORBOARD_DIR), flush_secs=10)
        self._wandb_run = _start_wandb(wandb_project, self.directory, run_config) if wandb_project else None

    @staticmethod
    def _ends_mid_line(path: Path) -> bool:
        if not path.exists() or path.stat().st_size == 0:
            return False
        with open(path, "rb") as file:
            file.seek(-1, 2)
            return file.read(1) != b"\n"

    def log(self, step: int, metrics: Mapping[str, Any]) -> None:
        """Writes one record for `step`; values must be numbers (Python, numpy or 0-d jax arrays)."""
        if self._file.closed:
            raise RuntimeError(f"RunLogger for {self.directory} is closed")
        for key in _RESERVED_KEYS:
            if key in metrics:
                raise ValueError(f"metric name {key!r} is reserved by the logger")
        values = {str(key): _to_json_number(str(key), value) for key, value in metrics.items()}
        record = {"step": int(step), "time": round(time.monotonic() - self._start_time, 3), **values}
        self._file.write(json.dumps(record, allow_nan=False) + "\n")
        self._file.flush()
        if self._writer is not None:
            for key, value in values.items():
                if value is not None:
                    self._writer.add_scalar(key, value, global_step=int(step))
        if self._wandb_run is not None:
            self._wandb_run.log({key: value for key, value in values.items() if value is not None}, step=int(step))

    @property
    def size(self) -> int:
        """Bytes in metrics.jsonl now (each row is flushed as it is written)."""
        return os.fstat(self._file.fileno()).st_size

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._wandb_run is not None:
            self._wandb_run.finish()
            self._wandb_run = None

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def wandb_available() -> bool:
    return importlib.util.find_spec("wandb") is not None


def _start_wandb(project: str, directory: Path, run_config: Mapping[str, Any] | None):
    """A W&B run in `project` named after the run directory; the id in WANDB_ID_FILE resumes it."""
    try:
        import wandb  # the [wandb] extra
    except ImportError:
        raise ImportError(f"logging to Weights & Biases (--wandb {project}) needs wandb: {WANDB_INSTALL_HINT}") \
            from None
    id_file = directory / WANDB_ID_FILE
    run_id = id_file.read_text().strip() if id_file.exists() else uuid.uuid4().hex[:12]
    run = wandb.init(project=project, id=run_id, resume="allow", name=directory.name, dir=str(directory),
                     config=dict(run_config or {}))
    id_file.write_text(run_id + "\n")
    return run


def cut_metrics(directory: str | Path, size: int) -> None:
    """Cut `directory/metrics.jsonl` back to its first `size` bytes, atomically (a copy renamed over it); a
    shorter or missing file is left as it is."""
    path = Path(directory) / METRICS_FILE
    if not path.exists() or path.stat().st_size <= size:
        return
    with open(path, "rb") as file:
        kept = file.read(size)
    write_atomically(path, lambda file: file.write(kept))


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """Records from a `metrics.jsonl` file (or a run directory holding one), in file order.

    A cut-short line (a crash mid-write) is skipped with a warning; `null` values come back as NaN.
    """
    path = Path(path)
    if path.is_dir():
        path = path / METRICS_FILE
    if not path.exists():
        raise FileNotFoundError(f"no metrics file at {path}")
    records = []
    with open(path, encoding="utf-8") as file:
        for line_number, line in enumerate(file, start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                warnings.warn(f"{path}:{line_number}: skipping an unreadable (cut-short?) line", stacklevel=2)
                continue
            records.append({key: (math.nan if value is None else value) for key, value in record.items()})
    return records
