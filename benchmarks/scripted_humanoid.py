"""The Humanoid-Dir scripted reference policy's meta-episode return over held-out tasks.

    .venv/bin/python benchmarks/scripted_humanoid.py --out benchmarks/results/scripted_humanoid.json

Held-out directions: drawn in order from ``np.random.default_rng(seed)`` by the env's ``sample_task``; one
meta-episode (K = 2 sub-episodes of T = 200 steps) per direction through ``MetaEpisode(HumanoidDir())``, the
env seeded with ``seed + task index``, with ``HumanoidReferencePolicy`` (an LQR that stands; it ignores the
reward, so it never walks). ``reference_policy_returns`` does the loop.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from mamba_rl.envs.families.humanoid_dir.policy import reference_policy_returns


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-tasks", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=12345)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/scripted_humanoid.json"))
    args = parser.parse_args()
    start = time.perf_counter()
    load_before = os.getloadavg()
    returns, steps = reference_policy_returns(num_tasks=args.num_tasks, seed=args.seed)  # f64[num_tasks, K] each
    totals = returns.sum(-1)
    report = {
        "env": "mamba_rl/HumanoidDir-v0",
        "policy": "mamba_rl.envs.families.humanoid_dir.policy.HumanoidReferencePolicy (LQR standing controller; does not walk)",
        "num_tasks": args.num_tasks,
        "seed": args.seed,
        "return_mean": float(totals.mean()),
        "return_std": float(totals.std()),
        "return_min": float(totals.min()),
        "return_max": float(totals.max()),
        "sub_episode_return_mean": [float(r) for r in returns.mean(0)],
        "sub_episodes_fallen": int((steps < 200).sum()),
        "sub_episodes": int(steps.size),
        "paper_mamba": 2405.9,
        "seconds": time.perf_counter() - start,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
    }
    print(json.dumps(report, indent=2))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
