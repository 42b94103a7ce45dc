"""Scripted reference returns of Reacher-N and of the visual Reacher, over held-out tasks.

    .venv/bin/python benchmarks/scripted_reacher.py      # writes benchmarks/results/scripted_reacher.json

* Reacher-N, N = 1..4: ``reacher_policy.reference_policy_returns(N, num_tasks, seed=12345)``: one meta-episode
  of ``MetaEpisode(ReacherN(N))`` (T x K = 300 x 3, 400 x 3 for N >= 3) per task, the tasks drawn in turn from
  ``np.random.default_rng(12345)``.
* The visual Reacher (T x K = 300 x 2): ``MetaEpisode(VisualReacher())``, rendering every image; the same
  policy reads the state the env exposes (``VisualReacher.state()``: fingertip, joint velocities) beside the
  wrapper's [last reward, t / H]. The tasks are the same draws as Reacher-1's, and the physics, reward and
  policy are the same, so each task's two sub-episode returns must equal Reacher-1's first two: the script
  checks it (``max_abs_difference_vs_reacher_1``). Rendering makes it ~100x slower, so it runs on fewer tasks;
  the same returns over all the Reacher-1 tasks are reported beside (``from_reacher_1_first_two``).

Figures: mean +- std of the meta-episode return, the per-sub-episode means, min and max.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from mamba_rl.envs.meta import MetaEpisode
from mamba_rl.envs.families.reacher.policy import ReacherReferencePolicy, reference_policy_returns
from mamba_rl.envs.scripted import scripted_returns
from mamba_rl.envs.families.visual_reacher.env import VisualReacher

RESULTS = Path(__file__).resolve().parent / "results"
TASK_SEED = 12345


def visual_reacher_returns(num_tasks: int, seed: int = TASK_SEED) -> np.ndarray:
    """f64[num_tasks, 2]: per-sub-episode returns of the scripted policy on the visual Reacher."""
    env = MetaEpisode(VisualReacher())
    inner = env.unwrapped
    policy = ReacherReferencePolicy(1, env.sub_episode_length)

    def state_view(obs):  # what MetaEpisode(ReacherN(1)) would show: the state, then [last reward, t / H]
        return np.concatenate([inner.state(), obs["vector"]])

    try:
        return scripted_returns(env, policy, num_tasks, seed, policy_input=state_view)[0]
    finally:
        env.close()


def summary(returns: np.ndarray, seconds: float) -> dict:
    totals = returns.sum(axis=1)
    return {
        "num_tasks": int(len(returns)),
        "mean": float(totals.mean()),
        "std": float(totals.std()),
        "sub_episode_means": [float(m) for m in returns.mean(axis=0)],
        "min": float(totals.min()),
        "max": float(totals.max()),
        "seconds": seconds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(RESULTS / "scripted_reacher.json"))
    parser.add_argument("--tasks", type=int, default=1000, help="held-out tasks per Reacher-N")
    parser.add_argument("--visual-tasks", type=int, default=100, help="held-out tasks of the visual Reacher")
    parser.add_argument("--num-goals", type=int, nargs="+", default=[1, 2, 3, 4])
    args = parser.parse_args()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)

    results = {"benchmark": "scripted_reacher", "command": ".venv/bin/python benchmarks/scripted_reacher.py",
               "task_seed": TASK_SEED, "load_average_at_start": list(os.getloadavg()), "envs": {}}
    per_task = {}
    for num_goals in args.num_goals:
        start = time.perf_counter()
        per_task[num_goals] = reference_policy_returns(num_goals, num_tasks=args.tasks, seed=TASK_SEED)
        results["envs"][f"Reacher-{num_goals}"] = summary(per_task[num_goals], time.perf_counter() - start)
        print(f"Reacher-{num_goals}: {results['envs'][f'Reacher-{num_goals}']}", flush=True)

    start = time.perf_counter()
    visual = visual_reacher_returns(args.visual_tasks)
    row = summary(visual, time.perf_counter() - start)
    if 1 in per_task:
        reacher_1 = per_task[1][:, :2]
        row["max_abs_difference_vs_reacher_1"] = float(np.abs(visual - reacher_1[: len(visual)]).max())
        row["from_reacher_1_first_two"] = summary(reacher_1, 0.0)
    results["envs"]["VisualReacher"] = row
    print(f"VisualReacher: {row}", flush=True)
    results["load_average_at_end"] = list(os.getloadavg())
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
