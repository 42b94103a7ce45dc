"""`mamba-rl sweep`: plan and run a grid of training runs, environments x presets x seeds.

Every combination is an ordinary run directory OUT/<env>/<preset>/seed_<n> (`mamba-rl eval` reads it as any run;
<env> is the environment's alias, e.g. `PRN` for `mamba_rl/PRN-v0`, or its id with unsafe characters replaced).
All runs share `--steps` and the `--set` overrides.

What a run's directory says before the sweep starts it:
    done         eval_final.json holds a final evaluation at >= --steps env steps: skipped
    interrupted  a `latest` checkpoint, no final evaluation (a stopped run): resumed (`resume=True`) with the
                 sweep's max_hours, its step budget raised to --steps if that is larger
    extended     a final evaluation below --steps, or one stopped by a max_hours the sweep raises (a run that
                 finished on a smaller budget): resumed, as an interrupted one is, to the larger budget
    new          no run there yet, or one stopped before its first checkpoint: trained from the start
    blocked      a run that cannot be continued here: its config differs from the sweep's (apart from `steps`);
                 left untouched
So a sweep run twice redoes nothing, and an interrupted sweep continues where its runs stopped. A run directory
takes one writer at a time (`run_lock`): a run that another process is training is reported as failed, untouched.

The estimate (seconds per run, printed in the plan) is measured on the machine running the command, once per
(env, preset) that has a run to do: the update of `bench.update_timer(config)` (a full-length batch), timed over
`bench.SWEEP_TIMED_UPDATES` updates after its compilation, and one vectorised collection step (the policy's act
and an env step of `num_envs` envs) timed by `bench.measure_collection` (`bench.sweep_timing`). A run's estimate is
    update compilation + updates x update time + steps / collection rate + evaluations x their act-and-step calls,
with the updates those `runs.dreamer.updates_due` owes between the run's current and target steps (plus
`pretrain_updates` for a new run) and one evaluation per `eval_every` steps plus the final one. For
`sampling=chunks` the update time is scaled by chunk_length / meta-episode length (those presets use every step
of a sequence, so the cost grows with its length); with a world-model horizon schedule the full-length update is
an upper bound. Not included: checkpoint saves, loading the replay on resume, other compilations (act,
evaluation), the conv encoder of image envs (the bench timers build the vector model). The total is for one run
at a time; the `seeds` backend trains a group as one batched update (on a CPU about as long as one after the
other), the `pool` backend divides the total by up to --workers where the machine has the cores.

Files: OUT/sweep_plan.json (the plan, with the estimate and its measurements) and OUT/sweep_status.json (per
run: status before, status after, wall-clock seconds, estimate, error), rewritten as each run ends. `--dry-run`
prints the plan and writes nothing.

Backends: `sequential` (one run after the other in this process), `seeds` (the seeds of each (env, preset)
trained together by `runs.loop.train_seeds` into the same directories), `pool` (a local process pool, one run
per task) and `ray` (one run per Ray task; Ray is imported only for this backend). A run that raises is
recorded as `failed` with the error's last line and the others go on; the command exits 1 when a run failed or
was blocked.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import re
import sys
import time
import traceback
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from mamba_rl.atomic_file import write_atomically
from mamba_rl.config import BUDGET_FIELDS, PRESETS, Config, ConfigError, make_config, parse_overrides
from mamba_rl.console import output_console
from mamba_rl.runs.agents import agent_of

PLAN_FILE = "sweep_plan.json"
STATUS_FILE = "sweep_status.json"
FINAL_EVAL_FILE = "eval_final.json"  # what `RunLoop.finish` writes at the end of a run
BACKENDS = ("sequential", "seeds", "pool", "ray")
RESUMED = ("interrupted", "extended")  # the statuses a sweep resumes
RAY_MISSING = "the ray backend needs Ray: install the cluster extra: pip install 'mamba-rl[cluster]'"
ESTIMATE_INCLUDES = ("update compilation + updates x measured update time (x chunk_length / meta-episode length "
                     "for sampling=chunks) + steps / measured collection rate + evaluations x their act-and-step "
                     "calls; not checkpoints, replay loading, other compilations; one run at a time")

EPILOG = """examples:
  mamba-rl sweep --env PRN --preset mamba dreamer-tune --seeds 4 --steps 100000 --out sweeps/prn
  mamba-rl sweep --env PRN Rooms-3 --seeds 0,1 --steps 1e5 --out sweeps/a --dry-run    # the plan only
  mamba-rl sweep --env PRN --seeds 4 --steps 1e5 --out sweeps/b --backend seeds         # seeds batched
  mamba-rl sweep --env PRN --seeds 8 --steps 1e5 --out sweeps/c --backend pool --workers 4
  mamba-rl sweep --env PRN --seeds 8 --steps 1e5 --out /shared/d --backend ray --ray auto --ray-gpus 0.5
  mamba-rl sweep --env PRN --preset mamba rl2 varibad --seeds 4 --steps 1e6 --steps rl2=2e7 --steps varibad=2e7 \
      --out sweeps/table                                                                  # budgets per preset
run the same command again to continue an interrupted sweep: finished runs are skipped, stopped ones resumed
"""


# ----------------------------------------------------------------------------- the plan

@dataclass
class PlannedRun:
    env_id: str
    preset: str
    seed: int
    run_dir: Path
    config: Config  # what a new run trains (steps = --steps)
    status: str = "new"  # new | interrupted | extended | done | blocked
    reason: str = ""  # why a run is blocked (or, for a new one, restarted)
    env_steps: int = 0  # how far the run in the directory got
    target_steps: int = 0  # the env steps it will have when done
    estimate_s: float | None = None

    @property
    def name(self) -> str:
        return f"{self.run_dir.parent.parent.name}/{self.preset}/seed_{self.seed}"

    @property
    def to_do(self) -> bool:
        return self.status == "new" or self.resumes

    @property
    def resumes(self) -> bool:
        return self.status in RESUMED

    @property
    def budget(self) -> dict[str, Any]:
        """What a resumed run is given: the sweep's step and wall-clock budgets (the rest of its saved config is
        kept), so that a sweep that raises max_hours trains a run its old max_hours had stopped."""
        return {"steps": self.target_steps, "max_hours": self.config.max_hours}

    def job(self) -> tuple[Config | dict, str, bool]:
        """`train_one`'s arguments: a new run's config, or a resumed run's budget."""
        if self.resumes:
            return self.budget, str(self.run_dir), True
        return self.config, str(self.run_dir), False

    def row(self) -> dict[str, Any]:
        return {"env": self.env_id, "preset": self.preset, "seed": self.seed, "run_dir": str(self.run_dir),
                "status": self.status, "reason": self.reason, "env_steps": self.env_steps,
                "steps": self.target_steps, "estimate_s": self.estimate_s}


def env_dir_name(env_id: str) -> str:
    """A file-system-safe directory name for an env id: its alias where it has one ('mamba_rl/PRN-v0' -> 'PRN'),
    else the id with every character outside [A-Za-z0-9._-] replaced by '_'."""
    from mamba_rl.envs.registry import alias_of, canonical_id  # the CLI starts without JAX

    alias = alias_of(canonical_id(env_id))
    name = re.sub(r"[^A-Za-z0-9._-]", "_", alias)
    return "_" + name if name in ("", ".", "..") else name


def parse_seeds(text: str) -> list[int]:
    """'4' -> seeds 0, 1, 2, 3; '0,2' -> seeds 0 and 2 (a trailing comma makes '3,' the one seed 3)."""
    try:
        if "," not in text:
            count = int(text)
            if count < 1:
                raise argparse.ArgumentTypeError(f"expected a seed count >= 1 or a list A,B,..., got {text!r}")
            return list(range(count))
        seeds = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a seed count (4: seeds 0..3) or comma-separated seeds (0,2), "
                                         f"got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"expected distinct non-negative seeds (e.g. 0,2), got {text!r}")
    return seeds


def plan_sweep(env_ids: list[str], presets: list[str], seeds: list[int], steps: int | list, out: str | Path,
               overrides: dict[str, Any] | None = None) -> list[PlannedRun]:
    """Every (env, preset, seed) run with its status read from its directory; raises ConfigError / ValueError
    (an unknown env id) for bad input before anything is written. steps: every run's budget, or the --steps
    values ((preset or None, N) pairs, `preset_budgets`)."""
    from mamba_rl.run_setup import make_env  # the CLI starts without JAX

    overrides = dict(overrides or {})
    for key, option in (("seed", "--seeds"), ("steps", "--steps")):
        if key in overrides:
            raise ConfigError(f"--set {key}=...: a sweep sets {key} itself; use {option}")
    for name, values in (("--env", env_ids), ("--preset", presets)):
        repeated = sorted({v for v in values if values.count(v) > 1})
        if repeated:
            raise ConfigError(f"{name} {', '.join(repeated)} is given more than once")
    budgets = preset_budgets(steps, presets)
    out = Path(out).absolute()  # workers of the pool and Ray backends may start elsewhere
    runs, env_dirs = [], {}
    for env_id in env_ids:
        env_dir = env_dir_name(env_id)
        if env_dir in env_dirs:
            raise ConfigError(f"--env {env_dirs[env_dir]} and --env {env_id} are the same environment (directory "
                              f"{env_dir!r}); give it once")
        env_dirs[env_dir] = env_id
        for preset in presets:
            base = make_config(preset, env_id, {**overrides, "steps": budgets[preset], "seed": 0})
            agent_of(base.agent).check_fields(base)
            make_env(base, 1, 0).close()  # an unknown env id or a bad env_kwargs fails here, naming it
            for seed in seeds:
                run = PlannedRun(env_id, preset, seed, out / env_dir / preset / f"seed_{seed}",
                                 dataclasses.replace(base, seed=seed), target_steps=budgets[preset])
                read_status(run)
                runs.append(run)
    return runs


def read_status(run: PlannedRun) -> None:
    """Set `run.status`, `env_steps`, `target_steps` (and `reason`) from what its directory holds."""
    from mamba_rl.checkpoint import Checkpointer, CheckpointError  # the CLI starts without JAX

    requested = run.config.steps
    config_path = run.run_dir / "config.json"
    if not config_path.exists():
        run.status, run.env_steps, run.target_steps = "new", 0, requested
        return
    saved = _read_json(config_path)
    if saved is None:
        run.status, run.reason = "blocked", f"{config_path} cannot be read; move the directory away"
        return
    differing = config_differences(saved, run.config)
    if differing:
        run.status = "blocked"
        run.reason = (f"holds a run with another config (differs in {', '.join(differing)}); move it away or "
                      f"sweep into another --out")
        return
    final_path = run.run_dir / FINAL_EVAL_FILE
    final = _read_json(final_path)  # None when absent (or cut short by a crash: the run is then resumed)
    # done: the step budget reached, or the wall-clock budget (max_hours) that the sweep does not raise
    out_of_time = final is not None and final.get("stopped_by") == "max_hours" and \
        0 < run.config.max_hours <= float(saved.get("max_hours") or 0)
    if final is not None and (final.get("env_steps", 0) >= requested or out_of_time):
        run.status, run.env_steps, run.target_steps = "done", int(final["env_steps"]), int(final["env_steps"])
        return
    checkpointer = Checkpointer(run.run_dir / "checkpoints")
    try:
        latest = checkpointer.latest_step("latest")
    except CheckpointError as error:
        run.status, run.reason = "blocked", str(error)
        return
    finally:
        checkpointer.close()
    if latest is None:  # stopped before its first checkpoint: the trainer starts it over (a live one is locked)
        run.status, run.env_steps, run.target_steps = "new", 0, requested
        run.reason = "stopped before its first checkpoint: trained from the start"
        return
    run.status, run.env_steps = ("interrupted" if final is None else "extended"), int(latest)
    run.target_steps = max(int(saved.get("steps", requested)), requested)
    if final is not None:
        run.reason = f"finished at {int(final.get('env_steps', 0)):,} steps on a smaller budget: continued"


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def config_differences(saved: dict[str, Any], planned: Config) -> list[str]:
    """Fields in which a run directory's saved config differs from the sweep's, the budget (`steps`, `max_hours`)
    aside (a resume may change it), a field the saved config predates taken at its default, and the env id
    compared by what it names (an alias and its Gymnasium id are the same env)."""
    from mamba_rl.envs.registry import canonical_id  # the CLI starts without JAX

    wanted = json.loads(json.dumps(planned.to_dict()))  # JSON types, as config.json holds them
    defaults = json.loads(json.dumps(Config().to_dict()))
    saved = {**{k: v for k, v in defaults.items() if k not in saved}, **saved}
    names = sorted(k for k in saved.keys() | wanted.keys()
                   if k not in BUDGET_FIELDS and saved.get(k) != wanted.get(k))
    if "env_id" in names and canonical_id(str(saved.get("env_id"))) == canonical_id(planned.env_id):
        names.remove("env_id")
    return names


# ----------------------------------------------------------------------------- the estimate

@dataclass
class Timing:
    """What one (env, preset) costs on this machine: the measurements the estimate is made of."""

    update_s: float  # one update on a full-length batch
    compile_s: float  # the update's first call: compilation
    step_call_s: float  # one act + env step of num_envs envs
    sequence_length: int
    num_sub_episodes: int
    meta_episode_length: int
    iteration_steps: int = 0  # a model-free baseline's env steps per iteration (update_s is then an iteration's)
    eval_s: float = 0.0  # a baseline's held-out evaluation


def measure_timing(config: Config) -> Timing:
    """What a run of `config` costs here: its agent's measurement (`runs.agents`)."""
    fields = agent_of(config.agent).measure_timing(config)
    return Timing(**{"step_call_s": 0.0, "sequence_length": 0, **fields})


def estimate_run_s(run: PlannedRun, timing: Timing) -> float:
    """Seconds the run should take from where it stands to its target steps (the module docstring says what is
    counted)."""
    from mamba_rl.evaluate import EVAL_BATCH  # the CLI starts without JAX
    from mamba_rl.runs.dreamer import updates_due  # the CLI starts without JAX

    c, start, end = run.config, run.env_steps, run.target_steps
    evaluations = end // c.eval_every - start // c.eval_every + 1
    if timing.iteration_steps:  # a baseline: whole iterations, one compile, its evaluations
        iterations = math.ceil(end / timing.iteration_steps) - start // timing.iteration_steps
        return timing.compile_s + iterations * timing.update_s + evaluations * timing.eval_s
    updates = updates_due(c, end, timing.num_sub_episodes) - updates_due(c, start, timing.num_sub_episodes)
    if run.status == "new":
        updates += c.pretrain_updates
    update_s = timing.update_s
    if c.sampling == "chunks":
        update_s *= min(1.0, c.chunk_length / timing.sequence_length)
    collection_s = (end - start) / c.num_envs * timing.step_call_s
    evaluation_s = evaluations * math.ceil(c.eval_tasks / EVAL_BATCH) * timing.meta_episode_length * timing.step_call_s
    return timing.compile_s + updates * update_s + collection_s + evaluation_s


def estimate_runs(runs: list[PlannedRun], console) -> dict[tuple[str, str], Timing | str]:
    """Measure each (env, preset) with a run to do and set the runs' `estimate_s` (0 for a run not to be done).
    A measurement that fails leaves those runs without an estimate and gives its error instead of a Timing."""
    timings: dict[tuple[str, str], Timing | str] = {}
    for run in runs:
        run.estimate_s = 0.0 if not run.to_do else None
        if not run.to_do:
            continue
        key = (run.env_id, run.preset)
        if key not in timings:
            console.print(f"timing one update and the collection of {run.env_id} / {run.preset} ...")
            try:
                timings[key] = measure_timing(run.config)
            except Exception as error:  # noqa: BLE001 - an estimate is a convenience, never a reason to stop
                timings[key] = last_line(error)
                console.print(f"  no estimate for {run.env_id} / {run.preset}: {timings[key]}")
        if isinstance(timings[key], Timing):
            run.estimate_s = estimate_run_s(run, timings[key])
    return timings


# ----------------------------------------------------------------------------- printing and files

def format_duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    s = int(round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m {s % 60:02d}s"
    return f"{s // 3600}h {s % 3600 // 60:02d}m"


def total_estimate(runs: list[PlannedRun]) -> float | None:
    estimates = [r.estimate_s for r in runs if r.to_do]
    return None if any(e is None for e in estimates) else float(sum(estimates))


def print_plan(runs: list[PlannedRun], backend: str, console) -> None:
    """The runs and their status, before anything is measured."""
    from rich.table import Table  # rich: the CLI starts without it

    table = Table(title=f"sweep: {len(runs)} runs, backend {backend}")
    for column in ("env", "preset", "seed"):
        table.add_column(column)
    for column in ("steps", "from", "status"):
        table.add_column(column, justify="right")
    for run in runs:
        table.add_row(run.env_id, run.preset, str(run.seed), f"{run.target_steps:,}", f"{run.env_steps:,}",
                      run.status)
    console.print(table)
    console.print(f"{sum(r.to_do for r in runs)} of {len(runs)} runs to train")
    for run in runs:
        if run.status == "blocked":
            console.print(f"blocked: {run.name}: {run.reason}")


def print_estimates(runs: list[PlannedRun], backend: str, workers: int, console) -> None:
    """What each (env, preset) run to do should take here, and the whole sweep."""
    to_do = [r for r in runs if r.to_do]
    for env_id, preset in dict.fromkeys((r.env_id, r.preset) for r in to_do):
        estimates = [r.estimate_s for r in to_do if (r.env_id, r.preset) == (env_id, preset)]
        each = "no estimate" if None in estimates else " / ".join(dict.fromkeys(map(format_duration, estimates)))
        console.print(f"  {env_id} / {preset}: {each} a run ({len(estimates)} to train)")
    total = total_estimate(runs)
    if to_do and total is not None:
        line = f"estimated {format_duration(total)} one run at a time"
        if backend == "pool" and len(to_do) > 1:
            line += f", about {format_duration(total / min(workers, len(to_do)))} with {workers} workers"
        console.print(line + " (compilation, updates, collection, evaluations: docs/sweep.md)")


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write through a temporary file, so that a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(path, lambda file: file.write(json.dumps(data, indent=2).encode()))


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def plan_record(runs: list[PlannedRun], args: argparse.Namespace, overrides: dict[str, Any],
                timings: dict[tuple[str, str], Timing | str]) -> dict[str, Any]:
    measured = []
    for (env_id, preset), timing in timings.items():
        values = dataclasses.asdict(timing) if isinstance(timing, Timing) else {"error": timing}
        measured.append({"env": env_id, "preset": preset, **values})
    return {"created": _now(), "out": str(Path(args.out).absolute()), "backend": args.backend,
            "workers": args.workers if args.backend == "pool" else None, "envs": args.env, "presets": args.preset, "seeds": args.seeds,
            "steps": preset_budgets(args.steps, args.preset), "overrides": overrides,
            "estimate": {"total_s": total_estimate(runs), "includes": ESTIMATE_INCLUDES,
                         "machine": platform.platform(), "measured": measured},
            "runs": [run.row() for run in runs]}


class StatusBook:
    """OUT/sweep_status.json: one row per run, rewritten whenever a run ends. A run skipped as done keeps, under
    `earlier`, the wall-clock and estimate an earlier sweep recorded when it trained it."""

    def __init__(self, out: Path, runs: list[PlannedRun], backend: str):
        self.path = out / STATUS_FILE
        earlier = self._earlier_rows()
        self.record = {"started": _now(), "finished": None, "backend": backend, "wall_s": None,
                       "estimate_total_s": total_estimate(runs), "runs": []}
        self.rows: dict[Path, dict[str, Any]] = {}
        self._start = time.perf_counter()
        for run in runs:
            row = {"env": run.env_id, "preset": run.preset, "seed": run.seed, "run_dir": str(run.run_dir),
                   "status_before": run.status, "status_after": "pending" if run.to_do else run.status,
                   "wall_s": 0.0, "estimate_s": run.estimate_s, "env_steps_before": run.env_steps,
                   "steps": run.target_steps}
            if run.status == "blocked":
                row["error"] = run.reason
            previous = earlier.get(str(run.run_dir))
            if run.status == "done" and previous is not None:
                if previous.get("status_after") == "done" and previous.get("wall_s"):
                    row["earlier"] = {"wall_s": previous["wall_s"], "estimate_s": previous.get("estimate_s")}
                elif "earlier" in previous:
                    row["earlier"] = previous["earlier"]
            self.rows[run.run_dir] = row
            self.record["runs"].append(row)
        self.write()

    def _earlier_rows(self) -> dict[str, dict[str, Any]]:
        try:
            return {row["run_dir"]: row for row in json.loads(self.path.read_text())["runs"]}
        except (OSError, ValueError, KeyError, TypeError):
            return {}

    def finish_run(self, run: PlannedRun, outcome: dict[str, Any]) -> None:
        row = self.rows[run.run_dir]
        row["status_after"] = outcome["status"]
        row.update({k: v for k, v in outcome.items() if k != "status"})
        self.write()
        what = (f"done in {format_duration(outcome.get('wall_s'))} (estimate {format_duration(run.estimate_s)}), "
                f"return {outcome['return_mean']:.2f}" if outcome["status"] == "done" else
                f"FAILED: {outcome.get('error')}")
        print(f"{run.name}: {what}", flush=True)

    def finish(self) -> None:
        self.record["finished"] = _now()
        self.record["wall_s"] = time.perf_counter() - self._start
        self.write()

    def write(self) -> None:
        write_json(self.path, self.record)

    def failed(self) -> list[dict[str, Any]]:
        return [row for row in self.record["runs"] if row["status_after"] != "done"]


def print_outcome(book: StatusBook, console) -> None:
    from rich.table import Table  # rich: the CLI starts without it

    table = Table(title="sweep finished")
    for column in ("run", "before", "after", "wall", "estimate", "return"):
        table.add_column(column, justify="left" if column == "run" else "right")
    for row in book.record["runs"]:
        name = f"{Path(row['run_dir']).parent.parent.name}/{row['preset']}/seed_{row['seed']}"
        ran = row["status_before"] in ("new", *RESUMED)
        table.add_row(name, row["status_before"], row["status_after"], format_duration(row["wall_s"]) if ran else "-",
                      format_duration(row["estimate_s"]) if ran else "-",
                      f"{row['return_mean']:.2f}" if "return_mean" in row else "-")
    console.print(table)
    for row in book.failed():
        console.print(f"{row['status_after']}: {row['run_dir']}: {row.get('error', '')}")


# ----------------------------------------------------------------------------- running

def last_line(error: BaseException) -> str:
    """The last line of an exception as Python prints it ('ValueError: ...')."""
    lines = "".join(traceback.format_exception_only(type(error), error)).strip().splitlines()
    return lines[-1] if lines else type(error).__name__


def _failure(error: BaseException, wall_s: float | None) -> dict[str, Any]:
    return {"status": "failed", "wall_s": wall_s, "error": last_line(error),
            "traceback": "".join(traceback.format_exception(type(error), error, error.__traceback__))}


def train_one(config: Config | int | dict, run_dir: str, resume: bool, progress: bool = False) -> dict[str, Any]:
    """Train one run (or resume it: `config` is then its budget); returns its outcome instead of raising."""
    start = time.perf_counter()
    try:
        from mamba_rl.runs.loop import train  # the CLI starts without JAX

        summary = train(config, run_dir, resume=resume, progress=progress)
    except Exception as error:  # noqa: BLE001 - a failed run is reported, the sweep goes on
        return _failure(error, time.perf_counter() - start)
    return {"status": "done", "wall_s": time.perf_counter() - start, "return_mean": summary["return_mean"],
            "task_set_hash": summary.get("task_set_hash")}


def prepare_worker(env_module_trust: tuple | None = None) -> None:
    """In a pool or Ray worker, before JAX starts: several processes share one GPU, so none may take 75% of its
    memory up front (JAX's default); an explicit setting is kept. `env_module_trust` carries over the env modules
    that the sweep's own command line trusted (a spawned process starts with none)."""
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    if env_module_trust is not None:
        from mamba_rl.envs.registry import restore_env_module_trust  # the CLI starts without JAX

        restore_env_module_trust(env_module_trust)


def _env_module_trust() -> tuple:
    from mamba_rl.envs.registry import trusted_env_modules  # the CLI starts without JAX

    return trusted_env_modules()


def train_in_worker(config: Config | int, run_dir: str, resume: bool, env_module_trust: tuple | None = None
                    ) -> dict[str, Any]:
    prepare_worker(env_module_trust)
    return train_one(config, run_dir, resume)


def run_sequential(runs: list[PlannedRun], book: StatusBook, progress: bool) -> None:
    for i, run in enumerate(runs, 1):
        print(f"[{i}/{len(runs)}] {run.name}: {run.status}, to {run.target_steps:,} steps", flush=True)
        book.finish_run(run, train_one(*run.job(), progress=progress))


def run_seed_groups(runs: list[PlannedRun], book: StatusBook, progress: bool) -> None:
    """The seeds of each (env, preset) in one process and one batched update; new and resumed seeds (and resumed
    seeds with different budgets) form separate groups, since `train_seeds` starts or resumes them all alike."""
    from mamba_rl.runs.loop import train_seeds  # the CLI starts without JAX

    groups: dict[tuple, list[PlannedRun]] = {}
    for run in runs:
        groups.setdefault((run.run_dir.parent, run.status, run.target_steps), []).append(run)
    for (logdir, status, target_steps), group in groups.items():
        seeds = [run.seed for run in group]
        print(f"{group[0].name.rsplit('/', 1)[0]}: seeds {', '.join(map(str, seeds))} together: {status}, to "
              f"{target_steps:,} steps", flush=True)
        resume = status in RESUMED
        start = time.perf_counter()
        try:
            summaries = train_seeds(group[0].budget if resume else group[0].config, seeds, logdir, resume=resume,
                                    progress=progress)
        except Exception as error:  # noqa: BLE001 - a failed group is reported, the sweep goes on
            for run in group:
                book.finish_run(run, _failure(error, time.perf_counter() - start))
            continue
        wall_s = time.perf_counter() - start
        for run, summary in zip(group, summaries):
            book.finish_run(run, {"status": "done", "wall_s": wall_s, "return_mean": summary["return_mean"],
                                  "task_set_hash": summary.get("task_set_hash"), "trained_with": seeds})


def run_pool(runs: list[PlannedRun], book: StatusBook, workers: int) -> None:
    import multiprocessing  # the pool backend's modules load only for it (start-up time)
    from concurrent.futures import ProcessPoolExecutor, as_completed  # as multiprocessing above

    # spawn: a forked child would inherit this process's JAX runtime and its threads, which fork does not copy
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(runs)), mp_context=context,
                             initializer=prepare_worker, initargs=(_env_module_trust(),)) as pool:
        futures = {pool.submit(train_one, *run.job()): run for run in runs}
        try:
            for future in as_completed(futures):
                try:
                    outcome = future.result()
                except Exception as error:  # noqa: BLE001 - the worker process died (e.g. out of memory)
                    outcome = _failure(error, None)
                book.finish_run(futures[future], outcome)
        except KeyboardInterrupt:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def run_ray(runs: list[PlannedRun], book: StatusBook, address: str, cpus: float, gpus: float) -> None:
    import ray  # the [cluster] extra

    started_here = not ray.is_initialized()
    if started_here:
        # address None: Ray's own lookup (RAY_ADDRESS, a cluster `ray start`ed on this machine), else a local one
        ray.init(address=None if address == "auto" else address)
    try:
        # a retried task would find its own half-written run directory: a failure is reported instead
        task = ray.remote(num_cpus=cpus, num_gpus=gpus, max_retries=0)(train_in_worker)
        trust = _env_module_trust()
        pending = {task.remote(*run.job(), trust): run for run in runs}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                run = pending.pop(ref)
                try:
                    outcome = ray.get(ref)
                except Exception as error:  # noqa: BLE001 - the task's worker died, or the cluster went away
                    outcome = _failure(error, None)
                book.finish_run(run, outcome)
    finally:
        if started_here:
            ray.shutdown()


# ----------------------------------------------------------------------------- the command

def positive_int(text: str) -> int:
    try:
        value = int(float(text)) if "e" in text.lower() else int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer (e.g. 100000 or 1e5), got {text!r}")
    return value


def steps_budget(text: str) -> tuple[str | None, int]:
    """'1e6' -> (None, 1000000): every preset's budget; 'rl2=2e7' -> ('rl2', 20000000): one preset's."""
    preset, _, number = text.rpartition("=")
    return preset.strip() or None, positive_int(number.strip())


def preset_budgets(values: list[tuple[str | None, int]] | int, presets: list[str]) -> dict[str, int]:
    """Each preset's env steps from the --steps values (an int: every preset's); ConfigError for a preset without
    a budget, a PRESET=N naming a preset not swept, or one given twice."""
    if isinstance(values, int):
        values = [(None, values)]
    given: dict[str | None, int] = {}
    for preset, steps in values:
        if preset in given:
            raise ConfigError(f"--steps {'' if preset is None else preset + '='}... is given more than once")
        if preset is not None and preset not in presets:
            raise ConfigError(f"--steps {preset}={steps}: {preset} is not one of the swept presets "
                              f"({', '.join(presets)})")
        given[preset] = steps
    missing = [preset for preset in presets if preset not in given and None not in given]
    if missing:
        raise ConfigError(f"no step budget for {', '.join(missing)}: give --steps N (every preset) or "
                          f"--steps {missing[0]}=N")
    return {preset: given.get(preset, given.get(None)) for preset in presets}


def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add `sweep` to the command line's subparsers; returns its parser (the caller sets the handler)."""
    p = subparsers.add_parser(
        "sweep", help="train a grid of runs: environments x presets x seeds (resumable)", epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Train every (env, preset, seed) into OUT/<env>/<preset>/seed_<n>, an ordinary run directory "
                    "each. Prints the plan first (each run's status and an estimated wall-clock); finished runs "
                    "are skipped and stopped ones resumed, so the same command continues an interrupted sweep. "
                    "Writes OUT/sweep_plan.json and OUT/sweep_status.json.")
    p.add_argument("--env", nargs="+", required=True, metavar="ID", help="one or more environment ids")
    p.add_argument("--preset", nargs="+", default=["mamba"], metavar="NAME",
                   help=f"one or more of: {', '.join(PRESETS)} (default mamba)")
    p.add_argument("--seeds", type=parse_seeds, required=True, metavar="N|A,B,...",
                   help="N: seeds 0..N-1; A,B,...: those seeds (one seed S alone: 'S,')")
    p.add_argument("--steps", type=steps_budget, action="append", required=True, metavar="N|PRESET=N",
                   help="real env steps of every run; PRESET=N (repeatable) gives one preset its own budget, e.g. "
                        "--steps 1e6 --steps rl2=2e7")
    p.add_argument("--out", required=True, metavar="DIR", help="the sweep's directory")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config field for every run, repeatable (see `mamba-rl train --help-config`)")
    p.add_argument("--backend", choices=BACKENDS, default="sequential",
                   help="sequential: one run after the other (default); seeds: the seeds of each env and preset "
                        "as one batched update; pool: a local process pool; ray: one Ray task per run")
    p.add_argument("--workers", type=positive_int, default=2, help="processes of the pool backend (2)")
    p.add_argument("--ray", default="auto", metavar="auto|ADDRESS",
                   help="ray backend: 'auto' (a running cluster Ray finds, else a local instance) or a cluster "
                        "address such as ray://head:10001")
    p.add_argument("--ray-cpus", type=_non_negative_float, default=1.0, help="CPUs per Ray task (1)")
    p.add_argument("--ray-gpus", type=_non_negative_float, default=0.0,
                   help="GPUs per Ray task (0; a fraction shares a GPU)")
    p.add_argument("--dry-run", action="store_true", help="print the plan (with the estimate) and exit")
    p.add_argument("--no-estimate", action="store_true", help="skip the timing measurements of the estimate")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bars (sequential and seeds backends; pool and Ray workers show none)")
    return p


def run_command(args: argparse.Namespace) -> int:
    """`mamba-rl sweep`: plan, print, run; 0 when every run is done, 1 when one failed or was blocked, 2 for
    bad input (ConfigError / ValueError propagate to the command line, which prints them)."""

    console = output_console()
    overrides = parse_overrides(args.set or [])
    runs = plan_sweep(args.env, args.preset, args.seeds, args.steps, args.out, overrides)
    to_do = [run for run in runs if run.to_do]
    if args.backend == "ray" and to_do and not args.dry_run:
        try:
            import ray  # noqa: F401
        except ImportError:
            print(f"error: {RAY_MISSING}", file=sys.stderr)
            return 2
    print_plan(runs, args.backend, console)  # at once; the estimate below compiles and times updates
    timings = {}
    if to_do and not args.no_estimate:
        console.print("estimating what the runs take here: a compilation and a few timed updates per environment "
                      "and preset (--no-estimate skips it)")
        timings = estimate_runs(runs, console)
        print_estimates(runs, args.backend, args.workers, console)
    if args.dry_run:
        return 0
    out = Path(args.out).absolute()
    write_json(out / PLAN_FILE, plan_record(runs, args, overrides, timings))
    book = StatusBook(out, runs, args.backend)
    if to_do:
        if args.backend == "sequential":
            run_sequential(to_do, book, progress=not args.no_progress)
        elif args.backend == "seeds":
            run_seed_groups(to_do, book, progress=not args.no_progress)
        elif args.backend == "pool":
            run_pool(to_do, book, args.workers)
        else:
            run_ray(to_do, book, args.ray, args.ray_cpus, args.ray_gpus)
    else:
        console.print("nothing to train: every run is done or blocked")
    book.finish()
    print_outcome(book, console)
    console.print(f"status written to {book.path}")
    return 1 if book.failed() else 0


__all__ = ["PlannedRun", "add_parser", "env_dir_name", "parse_seeds", "plan_sweep", "run_command", "train_one"]
