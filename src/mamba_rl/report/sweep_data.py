"""Reading what `mamba-rl evaluate-sweep DIR` wrote: DIR/sweep_eval.json (the index, with per-run records and
per-(env, preset) groups) and, where the index lacks a field, the run's own RUN/eval_sweep.json; several evaluated
sweeps pooled into one (`load_sweeps`: one report over sweeps run apart, e.g. one environment per machine or day)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mamba_rl.report.paper import env_order, method_order

SWEEP_EVAL_FILE = "sweep_eval.json"
RUN_EVAL_FILE = "eval_sweep.json"
CHECKPOINTS = ("best", "latest")


class SweepEvalMissing(FileNotFoundError):
    """The sweep has not been evaluated yet."""


class SweepsOverlap(ValueError):
    """Two of the sweeps pooled into one report hold the same seed of one (env, preset)."""


@dataclass
class Run:
    """One (env, preset, seed) run's evaluation record."""

    record: dict[str, Any]
    root: Path = Path(".")  # the sweep directory that the record's run_dir is relative to

    @property
    def run_dir(self) -> Path:
        return self.root / self.record["run_dir"]

    @property
    def env(self) -> str:
        return self.record["env"]

    @property
    def preset(self) -> str:
        return self.record["preset"]

    @property
    def seed(self) -> int:
        return int(self.record["seed"])

    def checkpoint(self, name: str) -> dict[str, Any] | None:
        return (self.record.get("checkpoints") or {}).get(name)

    def return_mean(self, checkpoint: str) -> float | None:
        result = self.checkpoint(checkpoint)
        return None if result is None else float(result["return_mean"])

    def sub_means(self, checkpoint: str) -> list[float]:
        result = self.checkpoint(checkpoint)
        return [] if result is None else [float(value) for value in result.get("sub_means", [])]

    @property
    def curve(self) -> dict[str, list]:
        return self.record.get("curve") or {}

    @property
    def steps_to_convergence(self) -> int | None:
        value = self.record.get("steps_to_convergence")
        return None if value is None else int(value)

    @property
    def final_env_steps(self) -> int | None:
        value = self.record.get("final_env_steps")
        return None if value is None else int(value)


@dataclass
class Group:
    """The seeds of one (env, preset)."""

    env: str
    env_id: str
    preset: str
    runs: list[Run]
    record: dict[str, Any] = field(default_factory=dict)  # the index's group record (may be empty)

    def returns(self, checkpoint: str) -> np.ndarray:
        """The per-seed mean returns at ``checkpoint`` (runs without it are left out)."""
        values = [run.return_mean(checkpoint) for run in self.runs]
        return np.array([value for value in values if value is not None], dtype=np.float64)

    def sub_returns(self, checkpoint: str) -> np.ndarray:
        """[seeds, K] per-seed sub-episode means at ``checkpoint``."""
        rows = [run.sub_means(checkpoint) for run in self.runs]
        rows = [row for row in rows if row]
        width = min((len(row) for row in rows), default=0)
        return np.array([row[:width] for row in rows], dtype=np.float64).reshape(len(rows), width)

    @property
    def seeds(self) -> list[int]:
        return [run.seed for run in self.runs]


@dataclass
class Sweep:
    roots: list[Path]  # the sweep directory read, or every one pooled here (`load_sweeps`)
    index: dict[str, Any]
    groups: list[Group]

    @property
    def root(self) -> Path:
        return self.roots[0]

    @property
    def name(self) -> str:
        """The sweep directory's name; the names joined by ' + ' for pooled sweeps."""
        return " + ".join(root.resolve().name for root in self.roots)

    @property
    def envs(self) -> list[str]:
        return _ordered({group.env for group in self.groups}, env_order())

    @property
    def presets(self) -> list[str]:
        return _ordered({group.preset for group in self.groups}, method_order())

    def group(self, env: str, preset: str) -> Group | None:
        return next((g for g in self.groups if g.env == env and g.preset == preset), None)

    def env_id(self, env: str) -> str:
        return next(group.env_id for group in self.groups if group.env == env)

    def task_set_hashes(self) -> dict[str, list[str]]:
        """env -> the distinct held-out task-set hashes of its runs (one, when every run saw the same tasks)."""
        hashes: dict[str, list[str]] = {}
        for group in self.groups:
            for run in group.runs:
                value = run.record.get("task_set_hash")
                if value and value not in hashes.setdefault(group.env, []):
                    hashes[group.env].append(value)
        return {env: hashes.get(env, []) for env in self.envs}

    @property
    def checkpoints(self) -> list[str]:
        """The checkpoints evaluated for at least one run (`evaluate-sweep --checkpoints` may have left one out)."""
        return [name for name in CHECKPOINTS if any(run.checkpoint(name) for g in self.groups for run in g.runs)]

    @property
    def main_checkpoint(self) -> str:
        """`best` (what the paper reports) when it was evaluated, else `latest`."""
        return "best" if "best" in self.checkpoints or not self.checkpoints else self.checkpoints[0]

    @property
    def skipped(self) -> list[dict[str, Any]]:
        return list(self.index.get("skipped") or [])


def _ordered(names: set[str], preferred: list[str]) -> list[str]:
    known = [name for name in preferred if name in names]
    return known + sorted(names - set(known))


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not valid JSON: {error}") from None


class SweepEvalDamaged(ValueError):
    """DIR/sweep_eval.json is not of the shape `evaluate-sweep` writes."""


def _inside(root: Path, relative: Any, what: str) -> Path:
    """root / relative, refused where it resolves outside the sweep directory (a record from elsewhere)."""
    path = root / str(relative)
    if not path.resolve().is_relative_to(root.resolve()):
        raise SweepEvalDamaged(f"{root / SWEEP_EVAL_FILE}: a run's {what} {relative!r} points outside {root}; the "
                               f"file is damaged or not from `mamba-rl evaluate-sweep`: run `mamba-rl evaluate-sweep "
                               f"{root} --force` to write it anew")
    return path


def _full_record(root: Path, record: dict[str, Any]) -> dict[str, Any]:
    """The index's run record, completed from RUN/eval_sweep.json where it lacks the checkpoints or the curve."""
    _inside(root, record.get("run_dir", ""), "run_dir")
    if "checkpoints" in record and "curve" in record:
        return record
    path = _inside(root, record.get("path", Path(record.get("run_dir", "")) / RUN_EVAL_FILE), "path")
    if not path.is_file():
        return record
    return {**_read_json(path), **{k: v for k, v in record.items() if k not in ("checkpoints", "curve")}}


def _check_shape(index: Any, path: Path) -> None:
    """The fields the report reads, with their types; SweepEvalDamaged naming the first that is wrong."""
    def fail(what: str) -> None:
        raise SweepEvalDamaged(f"{path} is not of the shape `mamba-rl evaluate-sweep` writes ({what}); run "
                               f"`mamba-rl evaluate-sweep {path.parent} --force` to write it anew")

    if not isinstance(index, dict):
        fail(f"a JSON object expected, got {type(index).__name__}")
    for name in ("runs", "groups"):
        if not isinstance(index.get(name, []), list) or not all(isinstance(r, dict) for r in index.get(name, [])):
            fail(f"'{name}' must be a list of objects")
    for record in index.get("runs", []):
        for key, kind in (("env", str), ("preset", str), ("seed", int)):
            if not isinstance(record.get(key), kind) or isinstance(record.get(key), bool):
                fail(f"a run record's {key!r} must be {'text' if kind is str else 'an integer'}, got "
                     f"{record.get(key)!r}")
        for key in ("checkpoints", "curve"):
            if not isinstance(record.get(key, {}), dict):
                fail(f"a run record's {key!r} must be an object")
    for group in index.get("groups", []):
        if not isinstance(group.get("env"), str) or not isinstance(group.get("preset"), str):
            fail("a group record needs 'env' and 'preset' as text")


def load_sweep(root: str | Path) -> Sweep:
    """Read DIR/sweep_eval.json and its runs; SweepEvalMissing when the sweep has not been evaluated."""
    root = Path(root)
    index_path = root / SWEEP_EVAL_FILE
    if not index_path.is_file():
        raise SweepEvalMissing(f"{index_path} not found: run `mamba-rl evaluate-sweep {root}` first")
    index = _read_json(index_path)
    _check_shape(index, index_path)
    by_key: dict[tuple[str, str], list[Run]] = {}
    env_ids: dict[str, str] = {}
    for record in index.get("runs", []):
        run = Run(_full_record(root, record), root)
        by_key.setdefault((run.env, run.preset), []).append(run)
        env_ids.setdefault(run.env, record.get("env_id", run.env))
    records = {(g["env"], g["preset"]): g for g in index.get("groups", [])}
    # a group that evaluate-sweep did not average (its runs saw different task sets) is listed under "skipped" only
    groups = [Group(env, env_ids[env], preset, sorted(runs, key=lambda r: r.seed), records[(env, preset)])
              for (env, preset), runs in by_key.items() if (env, preset) in records]
    return Sweep([root], index, groups)


def _pooled(values: list[Any]) -> Any:
    """One value where the sweeps agree, else their distinct values joined by ' / '."""
    distinct = list(dict.fromkeys(values))
    return distinct[0] if len(distinct) == 1 else " / ".join(str(value) for value in distinct)


def load_sweeps(roots: list[str | Path]) -> Sweep:
    """Several evaluated sweeps as one: their runs pooled by (env, preset) (seeds of one pair may come from
    different sweeps); SweepsOverlap where two sweeps hold the same seed of one (env, preset). The index's fields
    are kept where the sweeps agree and listed side by side where they differ (e.g. the evaluation dates)."""
    sweeps = [load_sweep(root) for root in roots]
    if len(sweeps) == 1:
        return sweeps[0]
    runs: dict[tuple[str, str], list[Run]] = {}
    env_ids: dict[str, str] = {}
    for sweep in sweeps:
        for group in sweep.groups:
            pooled = runs.setdefault((group.env, group.preset), [])
            for run in group.runs:
                twin = next((other for other in pooled if other.seed == run.seed), None)
                if twin is not None:
                    raise SweepsOverlap(f"{group.env} / {group.preset} seed {run.seed} is in both {twin.root} and "
                                        f"{run.root}: report each sweep on its own, or leave one of them out")
                pooled.append(run)
            env_ids.setdefault(group.env, group.env_id)
    index = {key: _pooled([sweep.index.get(key, "unknown") for sweep in sweeps])
             for key in ("created", "episodes", "held_out_seed", "convergence")}
    index["skipped"] = [{**entry, "run_dir": str(sweep.root / str(entry.get("run_dir", "?")))}
                        for sweep in sweeps for entry in sweep.skipped]
    groups = [Group(env, env_ids[env], preset, sorted(members, key=lambda r: r.seed))
              for (env, preset), members in runs.items()]
    return Sweep([sweep.root for sweep in sweeps], index, groups)
