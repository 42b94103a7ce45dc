"""The Panda Reacher scripted reference policy's meta-episode return over held-out tasks.

    .venv/bin/python benchmarks/scripted_panda.py --out benchmarks/results/scripted_panda.json

Held-out goals: ``held_out_goals(num_tasks, seed)`` (drawn in order from ``np.random.default_rng(seed)``); one
meta-episode (K = 3 sub-episodes of T = 50 steps) per goal with ``PandaReferencePolicy``. The env runs with
``observation_type="state"``: the policy reads the end-effector position (privileged) and the reward, never the
image, and the physics is the same, so the returns equal those with images, without the rendering time.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from mamba_rl.envs.families.panda_reacher.policy import reference_policy_returns


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-tasks", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=12345)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/scripted_panda.json"))
    args = parser.parse_args()
    start = time.perf_counter()
    returns = reference_policy_returns(num_tasks=args.num_tasks, seed=args.seed)  # f64[num_tasks, K]
    totals = returns.sum(-1)
    report = {
        "env": "mamba_rl/PandaReacher-v0",
        "policy": "mamba_rl.envs.families.panda_reacher.policy.PandaReferencePolicy (reads the end-effector position: privileged)",
        "num_tasks": args.num_tasks,
        "seed": args.seed,
        "return_mean": float(totals.mean()),
        "return_std": float(totals.std()),
        "return_min": float(totals.min()),
        "return_max": float(totals.max()),
        "sub_episode_return_mean": [float(r) for r in returns.mean(0)],
        "paper_mamba": 137.6,
        "seconds": time.perf_counter() - start,
        "load_average_after": os.getloadavg(),
    }
    print(json.dumps(report, indent=2))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
