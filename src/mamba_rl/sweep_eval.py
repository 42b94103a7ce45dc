"""`mamba-rl evaluate-sweep DIR`: score every run of a sweep on the frozen held-out task set.

The runs are those of DIR/sweep_plan.json (the last sweep started in DIR, in its order, including runs not
started yet) followed by every other DIR/<env>/<preset>/seed_<n> holding a config.json (runs of earlier sweeps
into the same DIR); DIR may also be one run directory. Each run's `best` and
`latest` checkpoints (`--checkpoints`) are evaluated with `evaluate.evaluate_policy` on `--episodes` tasks drawn
from `HELD_OUT_SEED`, recording every meta-episode's total and per-sub-episode returns. A run with no checkpoint
yet, or one that cannot be evaluated, is skipped with its reason.

Steps to convergence, from the run's metrics.jsonl evaluations (`eval/return_mean` by env step), counted only for a
run that learned: its final level (the mean of its last w = 3 evaluations, or of all when fewer) must clear its
first evaluation by more than 3 standard deviations of that difference, 3 * sigma * sqrt(1 + 1/w) (one evaluation's
noise plus that of a mean of w), where sigma, the noise of one evaluation, is the larger of (a) the curve's own
fluctuation, the robust std (1.4826 * median absolute deviation) of its evaluation-to-evaluation changes divided by
sqrt(2), from 3 or more changes, and (b) the median standard error of its evaluations, eval/return_std /
sqrt(eval_tasks). A flat noisy curve, one that ends where it started, and one too short to measure its noise (2 or
3 evaluations without standard errors) have not converged (None). For a run that learned: smooth the curve with a
trailing mean over 3 evaluations (the first two average the ones there are); lo = the smoothed minimum, hi = the
smoothed final value; the first evaluation step (in step order) whose smoothed value is >= lo + 0.95 * (hi - lo).
Adding a constant to the returns, or scaling them by a positive factor, changes neither the verdict nor the step,
so negative returns work alike.

Files, written atomically (a temporary file, then os.replace):
    RUN/eval_sweep.json   one run: each checkpoint's evaluation with every episode, the eval curve, convergence
    DIR/sweep_eval.json   every run (without the per-episode arrays), the (env, preset) groups, what was skipped
A RUN/eval_sweep.json with the same episodes, held-out seed and checkpoint env steps is reused ("cached") unless
--force, its convergence recomputed from its stored curve (rewritten only when that changes it);
DIR/sweep_eval.json is left as it is when nothing but its time would change. Runs are grouped by (env, preset):
mean and std over seeds (numpy's default, ddof=0). A group whose runs were scored on different task sets
(task_set_hash) is not averaged; it is listed under "skipped".
"""

from __future__ import annotations

import argparse
import json
import math
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Sequence

from mamba_rl.console import output_console
from mamba_rl.sweep import PLAN_FILE, positive_int, env_dir_name, last_line, write_json

RUN_FILE = "eval_sweep.json"
SWEEP_FILE = "sweep_eval.json"
CHECKPOINTS = ("best", "latest")
SMOOTHING_WINDOW = 3
CONVERGENCE_FRACTION = 0.95
LEARNING_MARGIN = 3.0  # standard deviations by which the final level must clear the first evaluation
MIN_CHANGES = 3  # evaluation-to-evaluation changes needed to estimate a curve's fluctuation (4 evaluations)
MAD_TO_STD = 1.4826  # the median absolute deviation of a normal sample times this estimates its std
CONVERGENCE = ("only for a run that learned: the mean of its last w = 3 evaluations (all, when fewer) of "
               "eval/return_mean must exceed its first evaluation by more than 3 * sigma * sqrt(1 + 1/w), sigma "
               "(the noise of one evaluation) being the larger of the "
               "curve's fluctuation (1.4826 * the median absolute deviation of its evaluation-to-evaluation "
               "changes / sqrt(2), from 4 or more evaluations) and the median standard error of its evaluations "
               "(eval/return_std / sqrt(eval_tasks)); then the first eval env step at which eval/return_mean, "
               "smoothed by a trailing mean over 3 evaluations, reaches lo + 0.95 * (hi - lo), with lo the smoothed "
               "minimum and hi the smoothed final value; null for a run that did not learn (a flat curve, one that "
               "ended where it started) or whose noise cannot be measured")
PER_EPISODE_KEYS = ("returns", "sub_returns")  # left out of DIR/sweep_eval.json
RECORD_KEYS = ("run_dir", "env_id", "env", "preset", "seed", "episodes", "held_out_seed", "task_set_hash",
               "num_sub_episodes", "checkpoints", "curve", "steps_to_convergence", "convergence", "final_env_steps",
               "config_steps")  # of RUN/eval_sweep.json

EPILOG = """examples:
  mamba-rl evaluate-sweep sweeps/prn                           # best and latest of every run, 1000 tasks each
  mamba-rl evaluate-sweep sweeps/prn --episodes 200 --checkpoints best
  mamba-rl evaluate-sweep sweeps/prn/PRN/mamba/seed_0 --force  # one run, evaluated again
"""


class RunSkipped(Exception):
    """A run that cannot be scored (yet): its reason goes to "skipped"."""


# ----------------------------------------------------------------------------- steps to convergence

def trailing_mean(values: Sequence[float], window: int = SMOOTHING_WINDOW) -> list[float]:
    """values [n] -> [n]: the mean of each value and the up to window - 1 before it."""
    smoothed = []
    for i in range(len(values)):
        recent = values[max(0, i + 1 - window):i + 1]
        smoothed.append(sum(recent) / len(recent))
    return smoothed


def evaluation_noise(returns: Sequence[float], standard_errors: Sequence[float | None] | None = None
                     ) -> float | None:
    """The noise (std) of one evaluation of a curve: the larger of its fluctuation and its evaluations' median
    standard error (see the module docstring); None when the curve is too short and has no standard errors. The
    fluctuation is measured on the changes between evaluations, so a trend does not count as noise, and with a
    median, so a few jumps where the agent learned do not either."""
    import numpy as np  # the CLI starts without numpy

    estimates = []
    changes = np.diff(np.asarray(returns, np.float64))
    if changes.size >= MIN_CHANGES:
        spread = np.median(np.abs(changes - np.median(changes)))
        # a change is the difference of two evaluations: sqrt(2) times the noise of one
        estimates.append(float(MAD_TO_STD * spread / math.sqrt(2.0)))
    known = [float(error) for error in standard_errors or [] if _finite(error)]
    if known:
        estimates.append(float(np.median(known)))
    return max(estimates) if estimates else None


def has_learned(returns: Sequence[float], standard_errors: Sequence[float | None] | None = None,
                window: int = SMOOTHING_WINDOW, margin: float = LEARNING_MARGIN) -> bool:
    """Whether the curve's final level (the mean of its last `window` evaluations) clears its first evaluation by
    more than `margin` standard deviations of that difference: what tells learning from a flat curve's noise."""
    if len(returns) < 2:
        return False
    sigma = evaluation_noise(returns, standard_errors)
    if sigma is None:
        return False
    final = list(returns[-window:])
    rise = sum(final) / len(final) - returns[0]
    return rise > 0 and rise > margin * sigma * math.sqrt(1.0 + 1.0 / len(final))


def steps_to_convergence(env_steps: Sequence[int], returns: Sequence[float], window: int = SMOOTHING_WINDOW,
                         fraction: float = CONVERGENCE_FRACTION, *,
                         standard_errors: Sequence[float | None] | None = None) -> int | None:
    """env_steps [n] (ascending), returns [n], standard_errors [n] (of each evaluation's mean; None: unknown) ->
    for a curve that learned (`has_learned`), the first step whose smoothed return reaches
    lo + fraction * (hi - lo) (see the module docstring); else None."""
    if not has_learned(returns, standard_errors, window):
        return None
    smoothed = trailing_mean(returns, window)
    lo, hi = min(smoothed), smoothed[-1]
    threshold = lo + fraction * (hi - lo)
    return next(int(step) for step, value in zip(env_steps, smoothed) if value >= threshold)


def curve_convergence(curve: dict[str, list], eval_tasks: int | None) -> int | None:
    """steps_to_convergence of a read_curve curve whose evaluations each ran `eval_tasks` tasks (None: unknown,
    then only the curve's fluctuation measures its noise)."""
    stds, returns = curve.get("return_std") or [], curve.get("return_mean") or []
    usable = isinstance(eval_tasks, int) and not isinstance(eval_tasks, bool) and eval_tasks > 0
    errors = ([None if not _finite(std) else std / math.sqrt(eval_tasks) for std in stds]
              if usable and len(stds) == len(returns) else None)
    return steps_to_convergence(curve.get("env_steps") or [], returns, standard_errors=errors)


def read_curve(run_dir: Path) -> dict[str, list]:
    """The evaluations of RUN/metrics.jsonl by env step. A step logged again (a resumed run redoing steps after
    its checkpoint) replaces the rows at and after it, so the steps ascend."""
    from mamba_rl.logger import read_metrics  # logger imports numpy: the CLI starts without it

    try:
        rows = [row for row in read_metrics(run_dir) if _finite(row.get("eval/return_mean"))]
    except FileNotFoundError:
        rows = []
    kept: list[dict[str, Any]] = []
    for row in rows:
        while kept and kept[-1]["step"] >= row["step"]:
            kept.pop()
        kept.append(row)
    sub_means = []  # [evaluations][K]
    for row in kept:
        k, means = 1, []
        while f"eval/sub{k}_mean" in row:
            means.append(_number(row[f"eval/sub{k}_mean"]))
            k += 1
        sub_means.append(means)
    return {"env_steps": [int(row["step"]) for row in kept],
            "wall_time_s": [_number(row.get("wall_time")) for row in kept],
            "updates": [None if not _finite(row.get("train/updates")) else int(row["train/updates"]) for row in kept],
            "return_mean": [float(row["eval/return_mean"]) for row in kept],
            "return_std": [_number(row.get("eval/return_std")) for row in kept],
            "sub_means": sub_means}


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def _number(value: Any) -> float | None:
    return float(value) if _finite(value) else None


# ----------------------------------------------------------------------------- finding the runs

def find_runs(directory: Path) -> list[Path]:
    """The run directories of a sweep directory (or the one run a run directory is); raises FileNotFoundError."""
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: no such directory")
    if (directory / "config.json").is_file():
        return [directory]
    plan = _read_json(directory / PLAN_FILE) or {}
    # the last three parts (<env>/<preset>/seed_<n>), so that a moved sweep directory is still found
    planned = [directory.joinpath(*Path(row["run_dir"]).parts[-3:]) for row in plan.get("runs", [])]
    # and the runs of earlier sweeps into the same DIR (each sweep rewrites the plan with its own runs only)
    started = sorted(path.parent for path in directory.glob("*/*/seed_*/config.json"))
    runs = planned + [run for run in started if run not in planned]
    root = directory.resolve()
    for run in runs:  # a plan (or a link) from elsewhere must not point the evaluation outside DIR
        if not run.resolve().is_relative_to(root):
            raise ValueError(f"{directory}: the run directory {run} resolves to {run.resolve()}, outside the sweep "
                             f"directory; {PLAN_FILE} or a link in it is damaged or not from `mamba-rl sweep`, so "
                             f"nothing was evaluated (fix or delete that entry)")
    if not runs:
        raise FileNotFoundError(f"{directory} holds no runs: expected {PLAN_FILE}, <env>/<preset>/seed_<n>/"
                                f"config.json (a `mamba-rl sweep` directory) or config.json (a run directory)")
    return runs


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def relative_name(path: Path, root: Path) -> str:
    try:
        return str(path.relative_to(root))
    except ValueError:
        return str(path)


# ----------------------------------------------------------------------------- scoring one run

def checkpoint_steps(run_dir: Path) -> dict[str, int | None]:
    """The env step each checkpoint was saved at (None: not there)."""
    from mamba_rl.checkpoint import Checkpointer  # the CLI starts without JAX

    with Checkpointer(run_dir / "checkpoints") as checkpointer:
        return {name: checkpointer.latest_step(name) for name in CHECKPOINTS}


def is_reusable(cached: dict[str, Any] | None, episodes: int, checkpoints: Sequence[str],
                steps: dict[str, int | None]) -> bool:
    from mamba_rl.evaluate import HELD_OUT_SEED  # the CLI starts without JAX

    if cached is None or any(key not in cached for key in RECORD_KEYS):
        return False
    if cached["episodes"] != episodes or cached["held_out_seed"] != HELD_OUT_SEED:
        return False
    scored = cached.get("checkpoints") or {}
    return all(name in scored and scored[name].get("env_steps") == steps[name] for name in checkpoints)


def score_run(run_dir: Path, sweep_dir: Path, checkpoints: Sequence[str], episodes: int, force: bool,
              advance: Callable[[], None]) -> tuple[dict[str, Any], bool]:
    """RUN/eval_sweep.json's record, evaluated now or reused; (record, cached). Raises RunSkipped. `advance()` is
    called after each checkpoint evaluated."""
    from mamba_rl.evaluate import HELD_OUT_SEED, evaluate_policy  # the CLI starts without JAX
    from mamba_rl.load import load_checkpoint  # the CLI starts without JAX

    config = _read_json(run_dir / "config.json")
    if config is None:
        raise RunSkipped("not started (no readable config.json)")
    steps = checkpoint_steps(run_dir)
    missing = [name for name in checkpoints if steps[name] is None]
    if missing:
        raise RunSkipped(f"no checkpoint ({' and '.join(missing)} not saved yet)")
    cached = None if force else _read_json(run_dir / RUN_FILE)
    if is_reusable(cached, episodes, checkpoints, steps):
        # the convergence comes from the curve alone: brought up to date without evaluating again
        current = {**cached, "steps_to_convergence": curve_convergence(cached.get("curve") or {},
                                                                        config.get("eval_tasks")),
                   "convergence": CONVERGENCE}
        if current != cached:
            write_json(run_dir / RUN_FILE, current)
        return current, True
    scored, hashes = {}, set()
    for name in checkpoints:
        policy, metadata = load_checkpoint(run_dir, name)
        result = evaluate_policy(policy, episodes, HELD_OUT_SEED)
        scored[name] = {"env_steps": int(metadata.get("env_steps", steps[name])), **result.record()}
        hashes.add(result.task_set_hash)
        advance()
    if len(hashes) != 1:  # the checkpoints of one run share its config, so this would be a bug
        raise RunSkipped(f"its checkpoints were scored on different task sets ({', '.join(sorted(hashes))})")
    curve = read_curve(run_dir)
    record = {"run_dir": relative_name(run_dir, sweep_dir), "env_id": config["env_id"],
              "env": env_dir_name(config["env_id"]), "preset": config["preset"], "seed": int(config["seed"]),
              "episodes": episodes, "held_out_seed": HELD_OUT_SEED, "task_set_hash": hashes.pop(),
              "num_sub_episodes": len(scored[checkpoints[0]]["sub_means"]), "checkpoints": scored, "curve": curve,
              "steps_to_convergence": curve_convergence(curve, config.get("eval_tasks")),
              "convergence": CONVERGENCE,
              "final_env_steps": steps["latest"] if steps["latest"] is not None else max(
                  [entry["env_steps"] for entry in scored.values()] + curve["env_steps"]),
              "config_steps": int(config["steps"])}
    write_json(run_dir / RUN_FILE, record)
    return record, False


def sweep_row(record: dict[str, Any], run_dir: Path, sweep_dir: Path, checkpoints: Sequence[str]) -> dict[str, Any]:
    """A run's row of DIR/sweep_eval.json: its record without the per-episode arrays, the path of its file."""
    scored = {name: {k: v for k, v in record["checkpoints"][name].items() if k not in PER_EPISODE_KEYS}
              for name in checkpoints}
    name = relative_name(run_dir, sweep_dir)
    return {**record, "run_dir": name, "checkpoints": scored, "path": relative_name(run_dir / RUN_FILE, sweep_dir)}


# ----------------------------------------------------------------------------- groups

def group_runs(rows: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Rows grouped by (env, preset) -> (groups, skipped groups); seeds in ascending order."""
    import numpy as np  # the CLI starts without numpy

    by_key: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        by_key.setdefault((row["env"], row["preset"]), []).append(row)
    groups, skipped = [], []
    for (env, preset), members in by_key.items():
        members = sorted(members, key=lambda row: row["seed"])
        where = _common_dir([row["run_dir"] for row in members])
        problem = _incomparable(members)
        if problem:
            skipped.append({"run_dir": where, "reason": f"{env}/{preset}: {problem}; the results are not "
                                                        f"comparable, so the group is not averaged",
                            "kind": "group"})
            continue

        def over_seeds(checkpoint: str) -> tuple[float | None, float | None]:
            values = [row["checkpoints"][checkpoint]["return_mean"] for row in members
                      if checkpoint in row["checkpoints"]]
            return (float(np.mean(values)), float(np.std(values))) if len(values) == len(members) else (None, None)

        converged = [row["steps_to_convergence"] for row in members if row["steps_to_convergence"] is not None]
        best_subs = [row["checkpoints"]["best"]["sub_means"] for row in members if "best" in row["checkpoints"]]
        (best_mean, best_std), (latest_mean, latest_std) = over_seeds("best"), over_seeds("latest")
        groups.append({"env": env, "env_id": members[0]["env_id"], "preset": preset,
                       "seeds": [row["seed"] for row in members], "task_set_hash": members[0]["task_set_hash"],
                       "best_mean": best_mean, "best_std": best_std, "latest_mean": latest_mean,
                       "latest_std": latest_std,
                       "steps_to_convergence_mean": float(np.mean(converged)) if converged else None,
                       "steps_to_convergence_std": float(np.std(converged)) if converged else None,
                       "converged_seeds": len(converged),
                       "sub_means": np.mean(best_subs, axis=0).tolist() if len(best_subs) == len(members) else None,
                       "final_env_steps": [row["final_env_steps"] for row in members]})
    return groups, skipped


def _incomparable(members: list[dict[str, Any]]) -> str:
    """Why the runs of one group cannot be averaged ('' when they can)."""
    for key, what in (("task_set_hash", "the runs were scored on different held-out task sets (task_set_hash"),
                      ("num_sub_episodes", "the runs have different numbers of sub-episodes (")):
        values: dict[Any, list[str]] = {}
        for row in members:
            values.setdefault(row[key], []).append(row["run_dir"])
        if len(values) > 1:
            listing = "; ".join(f"{value}: {', '.join(dirs)}" for value, dirs in values.items())
            return f"{what} {listing})"
    return ""


def _common_dir(names: list[str]) -> str:
    return os.path.commonpath(names) if len(names) > 1 else names[0]


# ----------------------------------------------------------------------------- the command

def evaluate_sweep(directory: str | Path, episodes: int = 1000, checkpoints: Sequence[str] = CHECKPOINTS,
                   force: bool = False, console=None, progress: bool = True) -> dict[str, Any]:
    """Score every run of `directory`, write RUN/eval_sweep.json and DIR/sweep_eval.json; returns the latter's
    record. Raises FileNotFoundError for a missing directory or one holding no runs."""
    from rich.progress import (  # rich: the CLI starts without it
        BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn)

    from mamba_rl.evaluate import HELD_OUT_SEED  # the CLI starts without JAX

    console = console or output_console()
    sweep_dir = Path(directory)
    run_dirs = find_runs(sweep_dir)
    rows, skipped = [], []
    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   console=console, disable=not (progress and console.is_terminal))
    with bar:
        task = bar.add_task("evaluating", total=len(run_dirs) * len(checkpoints))
        for index, run_dir in enumerate(run_dirs):
            name = relative_name(run_dir, sweep_dir)
            bar.update(task, description=name)
            try:
                record, cached = score_run(run_dir, sweep_dir, checkpoints, episodes, force,
                                           lambda: bar.advance(task))
            except Exception as error:  # noqa: BLE001 - one run that cannot be scored is reported, the others go on
                reason = str(error) if isinstance(error, RunSkipped) else f"evaluation failed: {last_line(error)}"
                skipped.append({"run_dir": name, "reason": reason, "kind": "run"})
                console.print(f"{name}: skipped: {reason}")
                continue
            finally:
                bar.update(task, completed=(index + 1) * len(checkpoints))
            rows.append(sweep_row(record, run_dir, sweep_dir, checkpoints))
            scores = ", ".join(f"{checkpoint} {record['checkpoints'][checkpoint]['return_mean']:.2f} (env step "
                               f"{record['checkpoints'][checkpoint]['env_steps']:,})" for checkpoint in checkpoints)
            console.print(f"{name}: {'cached' if cached else 'evaluated'}: {scores}")
    groups, skipped_groups = group_runs(rows)
    summary = {"created": datetime.now(timezone.utc).isoformat(timespec="seconds"), "episodes": episodes,
               "held_out_seed": HELD_OUT_SEED, "convergence": CONVERGENCE, "checkpoints": list(checkpoints),
               "runs": rows, "groups": groups, "skipped": skipped + skipped_groups}
    earlier = _read_json(sweep_dir / SWEEP_FILE)
    if earlier is None or {**earlier, "created": None} != json.loads(json.dumps({**summary, "created": None})):
        write_json(sweep_dir / SWEEP_FILE, summary)  # a re-run that changes nothing leaves the file as it was
    else:
        summary = earlier
    return summary


def print_groups(summary: dict[str, Any], console) -> None:
    from rich.table import Table  # rich: the CLI starts without it

    table = Table(title=f"held-out evaluation, {summary['episodes']} tasks per checkpoint (mean ± std over seeds)")
    for column in ("env", "preset", "seeds", "best", "latest", "steps to convergence"):
        table.add_column(column, justify="left" if column in ("env", "preset") else "right")
    for group in summary["groups"]:
        seeds = len(group["seeds"])
        converged = (f"{_mean_std(group['steps_to_convergence_mean'], group['steps_to_convergence_std'], ',.0f')}"
                     f" ({group['converged_seeds']}/{seeds})")
        table.add_row(group["env"], group["preset"], str(seeds), _mean_std(group["best_mean"], group["best_std"]),
                      _mean_std(group["latest_mean"], group["latest_std"]), converged)
    console.print(table)
    for entry in summary["skipped"]:
        console.print(f"skipped: {entry['run_dir']}: {entry['reason']}")


def _mean_std(mean: float | None, std: float | None, spec: str = ".2f") -> str:
    return "-" if mean is None else f"{mean:{spec}} ± {std:{spec}}"


def parse_checkpoints(text: str) -> list[str]:
    """'best,latest' -> ['best', 'latest']."""
    names = [part.strip() for part in text.split(",") if part.strip()]
    if not names or len(set(names)) != len(names) or set(names) - set(CHECKPOINTS):
        raise argparse.ArgumentTypeError(f"expected distinct names among {', '.join(CHECKPOINTS)} separated by "
                                         f"commas (e.g. best,latest), got {text!r}")
    return names


MAX_EPISODES = 100_000  # as `mamba-rl eval`: the task set is drawn whole


def episode_count(text: str) -> int:
    count = positive_int(text)
    if count > MAX_EPISODES:
        raise argparse.ArgumentTypeError(f"at most {MAX_EPISODES:,} held-out tasks (the paper's protocol takes "
                                         f"1,000), got {count:,}")
    return count


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add `evaluate-sweep` to the command line's subparsers; returns its parser (the caller sets the handler)."""
    p = subparsers.add_parser(
        "evaluate-sweep", help="score every run of a sweep on the held-out task set", epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Evaluate the best and latest checkpoints of every run of a `mamba-rl sweep` directory (or of "
                    "one run directory) on the fixed held-out tasks, with each episode's total and sub-episode "
                    "returns and the steps to convergence of its eval curve. Writes RUN/eval_sweep.json per run "
                    "and DIR/sweep_eval.json (every run, mean and std over seeds per env and preset).")
    p.add_argument("dir", metavar="DIR", help="a sweep's --out directory, or one run directory")
    p.add_argument("--episodes", type=episode_count, default=1000, help="held-out tasks per checkpoint (1000)")
    p.add_argument("--checkpoints", type=parse_checkpoints, default=list(CHECKPOINTS), metavar="best,latest",
                   help="which checkpoints to evaluate (best,latest)")
    p.add_argument("--force", action="store_true", help=f"evaluate again even where RUN/{RUN_FILE} is up to date")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (off anyway when not a terminal)")
    return p


def run_command(args: argparse.Namespace) -> int:
    """`mamba-rl evaluate-sweep`: 0 when every run was scored and every group averaged, 1 when something was
    skipped; a missing or empty DIR raises FileNotFoundError (the command line prints it and exits 2)."""

    console = output_console()
    summary = evaluate_sweep(args.dir, args.episodes, args.checkpoints, args.force, console,
                             progress=not args.no_progress)
    print_groups(summary, console)
    console.print(f"written to {Path(args.dir) / SWEEP_FILE}")
    return 1 if summary["skipped"] else 0


__all__ = ["CONVERGENCE", "add_parser", "curve_convergence", "evaluate_sweep", "evaluation_noise", "find_runs",
           "has_learned", "read_curve", "run_command", "steps_to_convergence", "trailing_mean"]
