"""The report's table as data, PREFIX_summary.json: one row per (env, method) with its cost and its score beside
the paper's number, for comparing runs across sweeps and machines without parsing the Markdown."""

from __future__ import annotations

from typing import Any

from mamba_rl.report.paper import compared_method, paper_number
from mamba_rl.report.sweep_data import Group, Sweep


def _last(values: list | None) -> Any:
    """The last known value of a curve column (None where the run logged none)."""
    known = [value for value in values or [] if value is not None]
    return known[-1] if known else None


def _mean(values: list) -> float | None:
    known = [float(value) for value in values if value is not None]
    return sum(known) / len(known) if known else None


def group_row(sweep: Sweep, group: Group, checkpoint: str) -> dict[str, Any]:
    """env, method, preset, seeds; the cost (real env steps, updates and wall-clock hours at the last evaluation,
    means over seeds); the score (`checkpoint`'s held-out return, mean and std over seeds, ddof=0); the paper's
    number for that method and environment (None where the paper has none)."""
    returns = group.returns(checkpoint)
    paper = paper_number(group.env, group.preset, group.env_id)
    hours = [None if _last(run.curve.get("wall_time_s")) is None else _last(run.curve["wall_time_s"]) / 3600
             for run in group.runs]
    return {
        "env": group.env, "method": compared_method().get(group.preset, group.preset), "preset": group.preset,
        "seeds": group.seeds, "checkpoint": checkpoint,
        "real_steps": _mean([run.final_env_steps for run in group.runs]),
        "updates": _mean([_last(run.curve.get("updates")) for run in group.runs]),
        "wall_clock_h": _mean(hours),
        "return_mean": float(returns.mean()) if returns.size else None,
        "return_std": float(returns.std()) if returns.size else None,
        "episodes": sorted({run.record.get("episodes") for run in group.runs} - {None}),
        "paper": None if paper is None else paper.mean,
    }


def summary_rows(sweep: Sweep, checkpoint: str = "best") -> list[dict[str, Any]]:
    """`group_row` of every (env, preset) of the sweep, in the report's order; the main checkpoint where the sweep
    did not score `checkpoint`."""
    name = checkpoint if checkpoint in sweep.checkpoints else sweep.main_checkpoint
    return [group_row(sweep, group, name) for env in sweep.envs for preset in sweep.presets
            if (group := sweep.group(env, preset)) is not None]


__all__ = ["group_row", "summary_rows"]
