"""One change at a time on PRN: which setting moves the learning curve.

    nice -n 5 .venv/bin/python experiments/one_change_at_a_time/one_change_at_a_time.py --steps 300000 \\
        --out results/one_change
    .venv/bin/python experiments/one_change_at_a_time/one_change_at_a_time.py --out results/one_change --table-only

Each row is a preset plus `--set` overrides, trained (or resumed, the same command) one after the other with
`benchmarks/learning.py` into OUT/<row>/ (held-out return on the 100 fixed tasks every 50k real steps), then
tabulated from each row's OUT/<row>/run/metrics.jsonl into OUT/table.json and OUT/table.md: the return at 100k /
250k / 500k / 1M real steps (the evaluation at that step; '-' if the run has not got there) and the wall-clock.

Two groups of rows (`--rows` picks some by name):
- `items`: the faithful `mamba` preset's four world-model items put back one at a time onto the earlier behaviour
  (the issue's table: initialisation, local-reconstruction heads, KL at every step, the imagination horizon).
- `levers`: `mamba-fast`'s changes taken one at a time onto the faithful `mamba` preset, and each taken back out
  of `mamba-fast`, so that the ones it learns through show.
Rows run in the order listed; a row that has reached --steps is skipped.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

LEARNING = Path(__file__).resolve().parents[2] / "benchmarks" / "learning.py"  # the learning benchmark each row runs
EARLIER = ["init_scheme=lecun", "reconstruction_window=0", "kl_steps=indices", "imag_horizon=3",
           "pretrain_updates=100", "initial_wm_horizon=50", "wm_horizon_steps=200000"]
# mamba-fast's changes to mamba on PRN (config.PRESETS and PRESET_ENV_DEFAULTS), as
# (name, mamba-fast's value, mamba's value) overrides
LEVERS = [("model_lr", ["model_lr=1e-3"], ["model_lr=1e-4"]),
          ("reward_indices", ["wm_reward_indices=0.25"], ["wm_reward_indices=0"]),
          ("reward_head_deter", ["reward_head_input=deter"], ["reward_head_input=features"]),
          ("horizon_10", ["imag_horizon=10", "imag_starts=64"], ["imag_horizon=2", "imag_starts=512"]),
          ("actor_critic_lr", ["actor_lr=1e-4", "critic_lr=3e-4"], ["actor_lr=3e-5", "critic_lr=3e-5"]),
          ("train_ratio", ["train_ratio=0.02"], ["train_ratio=0.01"])]  # PRN's (config.PRESET_ENV_DEFAULTS)


def _items() -> dict[str, tuple[str, list[str]]]:
    rows = {"earlier": ("mamba", EARLIER)}
    for name, flip in (("init", "init_scheme"), ("multi_heads", "reconstruction_window"), ("kl_all", "kl_steps"),
                       ("horizon_2", "imag_horizon")):
        rows[f"earlier+{name}"] = ("mamba", [s for s in EARLIER if not s.startswith(flip + "=")])
    return rows


def _levers() -> dict[str, tuple[str, list[str]]]:
    rows = {"mamba": ("mamba", []), "mamba-fast": ("mamba-fast", [])}
    for name, fast, faithful in LEVERS:
        rows[f"mamba+{name}"] = ("mamba", fast)
        rows[f"mamba-fast-{name}"] = ("mamba-fast", faithful)
    return rows


ROWS = {**_items(), **_levers()}
MILESTONES = (100_000, 250_000, 500_000, 1_000_000)


def row_table(out: Path, names: list[str]) -> list[dict]:
    """One entry per row: its preset and overrides, the held-out return at each milestone and the wall-clock."""
    table = []
    for name in names:
        preset, overrides = ROWS[name]
        metrics = out / name / "run" / "metrics.jsonl"
        evals = [json.loads(line) for line in metrics.read_text().splitlines()] if metrics.exists() else []
        evals = [row for row in evals if "eval/return_mean" in row]
        at = {row["step"]: row for row in evals}
        table.append({"row": name, "preset": preset, "overrides": overrides,
                      "return_at": {str(step): round(at[step]["eval/return_mean"], 1) if step in at else None
                                    for step in MILESTONES},
                      "last": None if not evals else {"env_steps": evals[-1]["step"],
                                                      "return": round(evals[-1]["eval/return_mean"], 1),
                                                      "wall_time_h": round(evals[-1].get("wall_time", 0) / 3600, 2)}})
    return table


def write_table(out: Path, names: list[str]) -> None:
    table = row_table(out, names)
    (out / "table.json").write_text(json.dumps(table, indent=2) + "\n")
    lines = ["| row | preset + overrides | " + " | ".join(f"{s // 1000}k" for s in MILESTONES) + " | last eval |",
             "|---|---|" + "---|" * len(MILESTONES) + "---|"]
    for entry in table:
        returns = " | ".join("-" if r is None else f"{r}" for r in entry["return_at"].values())
        last = entry["last"]
        last_text = "-" if last is None else f"{last['return']} at {last['env_steps'] // 1000}k, {last['wall_time_h']} h"
        lines.append(f"| {entry['row']} | `{entry['preset']}` {' '.join(entry['overrides'])} | {returns} | {last_text} |")
    (out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results/one_change"))
    parser.add_argument("--steps", type=int, default=300_000, help="real env steps per row")
    parser.add_argument("--rows", nargs="+", choices=sorted(ROWS), default=None,
                        help="rows to run (default: every row, items then levers)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--table-only", action="store_true", help="only tabulate what the rows have reached")
    args = parser.parse_args()
    names = args.rows or list(ROWS)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in [] if args.table_only else names:
        done = row_table(args.out, [name])[0]["last"]
        if done is not None and done["env_steps"] >= args.steps:
            continue
        preset, overrides = ROWS[name]
        command = [sys.executable, str(LEARNING), "--preset", preset,
                   "--steps", str(args.steps), "--out", str(args.out / name), "--seed", str(args.seed), "--no-progress"]
        command += [arg for setting in overrides for arg in ("--set", setting)]
        print("running", " ".join(command), flush=True)
        subprocess.run(command, check=True)
        write_table(args.out, names)
    write_table(args.out, names)


if __name__ == "__main__":
    main()
