"""Held-out return of a run's checkpoints with the actor's mode (what `mamba-rl eval` scores) and with actions
sampled from the actor (what the training envs are collected with), on the same held-out tasks.

    .venv/bin/python experiments/collapse/mode_vs_sample.py results/mamba_fast_prn_s1/run \
        --out benchmarks/results/mamba_fast_prn_s1_mode_vs_sample.json

A policy whose sampled actions still find the goals while its mode does not has not lost the search behaviour, only
the deterministic version of it (a mode stuck at a fixed point that the action noise knocks it out of).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mamba_rl.evaluate import HELD_OUT_SEED, evaluate_policy
from mamba_rl.load import load_checkpoint


def score(run_dir: Path, checkpoint: str, explore: bool, episodes: int, seed: int) -> dict:
    policy, metadata = load_checkpoint(run_dir, checkpoint, seed)
    policy.explore = explore
    started = time.time()
    result = evaluate_policy(policy, episodes=episodes, seed=HELD_OUT_SEED)
    sub_means = result.sub_returns.mean(axis=0)
    return {"checkpoint": checkpoint, "env_steps": int(metadata["env_steps"]), "actions": "sampled" if explore else "mode",
            "return_mean": float(result.returns.mean()), "return_std": float(result.returns.std()),
            "sub_returns": [round(float(x), 2) for x in sub_means], "task_set_hash": result.task_set_hash,
            "seconds": round(time.time() - started, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--checkpoints", nargs="+", default=["best", "latest"], choices=["best", "latest"])
    parser.add_argument("--episodes", type=int, default=100, help="held-out tasks (the learning curves' 100)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampled actions")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    rows = [score(args.run_dir, checkpoint, explore, args.episodes, args.seed)
            for checkpoint in args.checkpoints for explore in (False, True)]
    for row in rows:
        print(f"{row['checkpoint']:>6} ({row['env_steps']} steps), {row['actions']:>7}: {row['return_mean']:.1f} "
              f"(std {row['return_std']:.1f}), sub-episodes {row['sub_returns']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"benchmark": "mode_vs_sample", "run_dir": str(args.run_dir),
                                    "episodes": args.episodes, "rows": rows}, indent=2) + "\n")
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
