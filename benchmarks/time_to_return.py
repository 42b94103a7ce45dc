"""Time to return: S seeds of a preset on PRN, the held-out return against wall-clock, updates and real env steps.

    nice -n 5 .venv/bin/python benchmarks/time_to_return.py --preset mamba-fast --seeds 0,1,2,3 --steps 500000 \\
        --out results/ttr_mamba_fast [--set key=value ...] [--summary benchmarks/results/time_to_return_prn.json]
    .venv/bin/python benchmarks/time_to_return.py --runs results/a/run results/b/run --summary FILE   # tabulate only

The seeds train one after the other (`train`, in this process), each into OUT/seed_N/run, evaluated on 100 fixed
held-out tasks every --eval-every steps; the same command resumes an unfinished seed. The wall-clock of a row is
the run's own (`wall_time`: compile, collection, updates, evaluations and saves, summed over resumed sessions) plus
the seconds from the command's start to the trainer's first start (imports, env build), recorded in
OUT/seed_N/launch.json; `cpu_s` is the process's CPU time (both cores busy: ~2x the wall-clock; well under it: the
cores were shared or the run paused). Writes the summary JSON (default OUT/time_to_return.json): per seed the
curve and the first evaluation >= 180 and >= 200 (env steps, updates, wall-clock), the returns at 250k and 500k,
and over seeds their medians and the IQM at 500k; RL2's time to 180 on the same machine
(benchmarks/results/rl2_learning_prn_s0/curve.json) beside it. Also writes SUMMARY.png: return against wall-clock
and against real env steps, every seed, RL2's curve on the same axes.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from throughput import cpu_name  # benchmarks/ is on sys.path when this file runs

COMMAND_START = time.time()

RESULTS = Path(__file__).resolve().parent / "results"
RL2_CURVE = RESULTS / "rl2_learning_prn_s0" / "curve.json"
THRESHOLDS = (180.0, 200.0)


def train_seed(config, run_dir: Path) -> None:
    """Train (or resume) one seed; the first session records how long the command ran before the trainer started."""
    from mamba_rl.runs.loop import RunLoop

    resume = (run_dir / "config.json").exists()
    trainer = RunLoop.resume(run_dir, config.steps, "lines") if resume else RunLoop.new(config, run_dir, "lines")
    launch = run_dir.parent / "launch.json"
    if not launch.exists():
        launch.write_text(json.dumps({"offset_s": trainer.runs[0].session_start - COMMAND_START}))
    try:
        trainer.train()
    finally:
        trainer.close()


def seed_curve(run_dir: Path) -> dict:
    from mamba_rl.logger import read_metrics
    from mamba_rl.run_setup import read_run_config

    launch = run_dir.parent / "launch.json"
    offset = json.loads(launch.read_text())["offset_s"] if launch.exists() else 0.0
    rows = [r for r in read_metrics(run_dir / "metrics.jsonl") if "eval/return_mean" in r]
    curve = [{"env_steps": int(r["step"]), "updates": int(r.get("train/updates", 0)),
              "wall_clock_s": round(float(r.get("wall_time", np.nan)) + offset, 1),
              "cpu_s": None if r.get("cpu_time") is None else round(float(r["cpu_time"]), 1),
              "return_mean": round(float(r["eval/return_mean"]), 2),
              "return_std": round(float(r["eval/return_std"]), 2)} for r in rows]
    record = {"seed": read_run_config(run_dir).seed, "run_dir": str(run_dir), "curve": curve}
    for threshold in THRESHOLDS:
        first = next((row for row in curve if row["return_mean"] >= threshold), None)
        record[f"first_{threshold:.0f}"] = first and {k: first[k] for k in ("env_steps", "updates", "wall_clock_s")}
        if first is not None:  # held on: the lowest return at a later evaluation
            record[f"lowest_after_{threshold:.0f}"] = min(row["return_mean"] for row in curve
                                                         if row["env_steps"] >= first["env_steps"])
    for steps in (250_000, 500_000):
        at = next((row for row in curve if row["env_steps"] == steps), None)
        record[f"return_at_{steps // 1000}k"] = None if at is None else at["return_mean"]
    return record


def iqm(values: list[float]) -> float | None:
    """Interquartile mean (the middle 50%, as rliable computes it for few runs)."""
    if not values:
        return None
    ordered, cut = sorted(values), int(0.25 * len(values))  # scipy.stats.trim_mean(values, 0.25)
    return float(np.mean(ordered[cut:len(ordered) - cut]))


def rl2_reference() -> dict | None:
    if not RL2_CURVE.exists():
        return None
    curve = json.loads(RL2_CURVE.read_text())
    first = next((i for i, value in enumerate(curve["return_mean"]) if value >= 180.0), None)
    return {"source": str(RL2_CURVE.relative_to(RESULTS.parent.parent)),
            "wall_clock_s_to_180": None if first is None else round(curve["wall_clock_s"][first], 1),
            "env_steps_to_180": None if first is None else int(curve["env_steps"][first]),
            "curve": {k: curve[k] for k in ("env_steps", "wall_clock_s", "return_mean")}}


def summarise(records: list[dict], config: dict, preset: str) -> dict:
    summary = {"env": "PRN", "preset": preset, "config": config, "cpu": cpu_name(), "seeds": records,
               "rl2": rl2_reference()}
    for threshold in THRESHOLDS:
        key = f"first_{threshold:.0f}"
        reached = [r[key]["wall_clock_s"] for r in records if r.get(key)]
        summary[f"median_wall_clock_s_to_{threshold:.0f}"] = (float(np.median(reached)) if len(reached) == len(records)
                                                              else None)  # None: some seed never reached it
        summary[f"seeds_reaching_{threshold:.0f}"] = len(reached)
    at_500k = [r["return_at_500k"] for r in records if r["return_at_500k"] is not None]
    summary["iqm_return_at_500k"] = iqm(at_500k) if len(at_500k) == len(records) else None
    summary["min_return_at_500k"] = min(at_500k) if at_500k else None
    return summary


def plot(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (by_clock, by_steps) = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    for record in summary["seeds"]:
        curve = record["curve"]
        minutes = [row["wall_clock_s"] / 60 for row in curve]
        steps = [row["env_steps"] / 1000 for row in curve]
        returns = [row["return_mean"] for row in curve]
        by_clock.plot(minutes, returns, "o-", ms=3, label=f"{summary.get('label') or summary['preset']}, seed "
                                                          f"{record['seed']}")
        by_steps.plot(steps, returns, "o-", ms=3)
    rl2 = summary.get("rl2")
    if rl2:
        curve = rl2["curve"]
        by_clock.plot(np.asarray(curve["wall_clock_s"]) / 60, curve["return_mean"], "k--", label="RL2, seed 0")
        steps = np.asarray(curve["env_steps"], float)
        by_steps.plot(steps[steps > 0] / 1000, np.asarray(curve["return_mean"])[steps > 0], "k--")  # log axis
        by_steps.set_xscale("log")
    for ax in (by_clock, by_steps):
        ax.axhline(200, color="red", lw=0.8)
        ax.axhline(180, color="gray", lw=0.8, ls=":")
    by_clock.axvline(20, color="red", lw=0.8, ls=":")
    by_clock.set(xlabel="wall-clock minutes (2 cores)", ylabel="held-out return (100 tasks)", title="PRN")
    by_steps.set(xlabel="real env steps (thousands, log)")
    by_clock.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="mamba-fast")
    parser.add_argument("--set", action="append", default=[], help="config override key=value")
    parser.add_argument("--seeds", default="0,1,2,3")
    parser.add_argument("--steps", type=float, default=500_000)
    parser.add_argument("--eval-every", type=int, default=25_000)
    parser.add_argument("--out", default="results/time_to_return")
    parser.add_argument("--runs", nargs="+", default=None, metavar="RUN_DIR",
                        help="tabulate these finished or running runs instead of training")
    parser.add_argument("--summary", default=None, help="summary JSON to write (default OUT/time_to_return.json)")
    parser.add_argument("--label", default=None, help="the config's name in the summary and the picture")
    args = parser.parse_args()

    from mamba_rl.config import make_config, parse_overrides
    from mamba_rl.run_setup import read_run_config

    if args.runs:
        run_dirs = [Path(run) for run in args.runs]
        config = read_run_config(run_dirs[0])
    else:
        overrides = {"steps": int(args.steps), "eval_every": args.eval_every, "checkpoint_every": args.eval_every,
                     **parse_overrides(args.set)}
        config = make_config(args.preset, "PRN", overrides)
        run_dirs = []
        for seed in [int(s) for s in args.seeds.split(",")]:
            run_dir = Path(args.out) / f"seed_{seed}" / "run"
            run_dir.parent.mkdir(parents=True, exist_ok=True)
            train_seed(config.__class__(**{**config.to_dict(), "seed": seed}), run_dir)
            run_dirs.append(run_dir)
    records = [seed_curve(run_dir) for run_dir in run_dirs]
    summary = summarise(records, {k: v for k, v in config.to_dict().items() if k != "seed"}, config.preset)
    summary["label"] = args.label
    out = Path(args.summary) if args.summary else Path(args.out) / "time_to_return.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary, indent=1))
    plot(summary, out.with_suffix(".png"))
    print(json.dumps({k: v for k, v in summary.items() if k not in ("seeds", "config", "rl2")}, indent=1))
    print(f"written to {out} and {out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
