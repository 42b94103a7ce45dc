"""`mamba-rl plot RUN_DIR...`: learning curves of one or more runs, read from their metrics.jsonl, as one PNG.

Three panels, every run in its own colour: the held-out evaluation return (mean over the eval tasks, shaded +- one
std over them) against real env steps, with the training meta-episodes' return (`train/episode_return`, the
exploring policy) dashed where the run logged it; the same evaluation return against wall-clock time (hours, or
minutes when every run is under an hour); and the evaluation return of each sub-episode against env steps
(sub-episode 1 solid, 2 dashed, 3 dotted, ...), where a learner that explores and then exploits shows a later
sub-episode above the first.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter

from mamba_rl.logger import METRICS_FILE, read_metrics

SUB_EPISODE_STYLES = ("-", "--", ":", "-.")
CURVES_FILE = "learning_curves.png"


class RunCurves:
    """One run's evaluation and training-return series, each as arrays over the logged env steps."""

    def __init__(self, run_dir: str | Path, label: str):
        self.run_dir, self.label = Path(run_dir), label
        records = read_metrics(self.run_dir)
        evals = [r for r in records if _finite(r.get("eval/return_mean"))]
        self.eval_steps = np.array([r["step"] for r in evals], np.int64)  # [E]
        self.eval_mean = np.array([r["eval/return_mean"] for r in evals], np.float64)  # [E]
        self.eval_std = np.array([r.get("eval/return_std", math.nan) for r in evals], np.float64)  # [E]
        self.eval_hours = np.array([r.get("wall_time", math.nan) for r in evals], np.float64) / 3600.0  # [E]
        k, self.sub_means = 1, []  # K arrays [E]
        while evals and all(_finite(r.get(f"eval/sub{k}_mean")) for r in evals):
            self.sub_means.append(np.array([r[f"eval/sub{k}_mean"] for r in evals], np.float64))
            k += 1
        train = [r for r in records if _finite(r.get("train/episode_return"))]
        self.train_steps = np.array([r["step"] for r in train], np.int64)  # [L]
        self.train_return = np.array([r["train/episode_return"] for r in train], np.float64)  # [L]


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def run_labels(run_dirs: list[Path]) -> list[str]:
    """Short labels that tell the runs apart: the shortest path tails that differ (e.g. 'prn/seed_0')."""
    parts = [Path(os.path.abspath(d)).parts for d in run_dirs]
    for depth in range(1, max(len(p) for p in parts) + 1):
        labels = ["/".join(p[-depth:]) for p in parts]
        if len(set(labels)) == len(labels):
            return labels
    return [str(d) for d in run_dirs]


def default_output(run_dirs: list[Path]) -> Path:
    """RUN_DIR/learning_curves.png for one run, else the runs' common parent directory's."""
    if len(run_dirs) == 1:
        return Path(run_dirs[0]) / CURVES_FILE
    return Path(os.path.commonpath([os.path.abspath(d) for d in run_dirs])) / CURVES_FILE


def runs_in(directory: Path) -> list[Path]:
    """A run directory itself, or the runs under a sweep's (or a --seeds run's) directory; FileNotFoundError when
    there is neither."""
    if (directory / METRICS_FILE).is_file():
        return [directory]
    below = sorted(path.parent for path in directory.rglob(METRICS_FILE)) if directory.is_dir() else []
    if not below:
        raise FileNotFoundError(f"{directory} has no {METRICS_FILE}, nor runs below it: pass run directories "
                                f"written by `mamba-rl train --logdir` (or a sweep's directory)")
    return below


def plot_runs(run_dirs: list[str | Path], out: str | Path | None = None, dpi: int = 100) -> tuple[Path, list[str]]:
    """Draw the learning curves of `run_dirs` into one PNG (default: `default_output`); returns its path and the
    runs left out because they have no evaluation yet. A sweep's directory stands for its runs (labelled by their
    paths' differing tails: preset/seed_N). FileNotFoundError for a directory without metrics.jsonl or runs below;
    ValueError when no run has an evaluation."""
    run_dirs = [run for d in run_dirs for run in runs_in(Path(d))]
    runs = [RunCurves(d, label) for d, label in zip(run_dirs, run_labels(run_dirs))]
    skipped = [run.label for run in runs if len(run.eval_steps) == 0]
    runs = [run for run in runs if len(run.eval_steps)]
    if not runs:
        raise ValueError(f"no evaluation logged yet in {', '.join(map(str, run_dirs))}: a run evaluates every "
                         f"eval_every env steps and at its end")
    figure = Figure(figsize=(15, 4.4))
    by_steps, by_time, by_sub = figure.subplots(1, 3)
    colours = [f"C{i % 10}" for i in range(len(runs))]
    longest = max(float(np.nanmax(run.eval_hours, initial=0.0)) for run in runs)
    time_unit, per_hour = ("wall-clock hours", 1.0) if longest >= 1.0 else ("wall-clock minutes", 60.0)
    for run, colour in zip(runs, colours):
        by_steps.plot(run.eval_steps, run.eval_mean, color=colour, marker="o", markersize=3, label=run.label)
        if np.isfinite(run.eval_std).all():
            by_steps.fill_between(run.eval_steps, run.eval_mean - run.eval_std, run.eval_mean + run.eval_std,
                                  color=colour, alpha=0.12, linewidth=0)
        if len(run.train_steps):
            by_steps.plot(run.train_steps, run.train_return, color=colour, linestyle="--", linewidth=1, alpha=0.7,
                          label=f"{run.label} (training episodes)")
        hours = np.isfinite(run.eval_hours)
        by_time.plot(run.eval_hours[hours] * per_hour, run.eval_mean[hours], color=colour, marker="o", markersize=3,
                     label=run.label)
        for k, means in enumerate(run.sub_means):
            by_sub.plot(run.eval_steps, means, color=colour, linestyle=SUB_EPISODE_STYLES[k % len(SUB_EPISODE_STYLES)],
                        label=f"{run.label}: sub-episode {k + 1}")
    by_steps.set_title("held-out return (shaded: +- std over tasks)", fontsize=10)
    by_time.set_title("held-out return against wall-clock", fontsize=10)
    by_sub.set_title("held-out return per sub-episode", fontsize=10)
    for axes, xlabel in ((by_steps, "real env steps"), (by_time, time_unit), (by_sub, "real env steps")):
        axes.set_xlabel(xlabel)
        axes.set_ylabel("return")
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7)
    by_steps.xaxis.set_major_formatter(EngFormatter())
    by_sub.xaxis.set_major_formatter(EngFormatter())
    path = Path(out) if out is not None else default_output(run_dirs)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi, bbox_inches="tight", format="png")
    return path, skipped
