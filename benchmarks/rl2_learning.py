"""RL2 (or VariBAD) learning benchmark: held-out return on 100 fixed PRN tasks against env steps and wall-clock.

    nice -n 5 .venv/bin/python benchmarks/rl2_learning.py --steps 20000000 --out results/rl2_prn --max-minutes 20
    nice -n 5 .venv/bin/python benchmarks/rl2_learning.py --algorithm varibad --steps 20000000 --out DIR

Trains RL2 (``mamba_rl.baselines.train_rl2``) or VariBAD on PRN, evaluating the deterministic policy on the
project's 100 held-out tasks every ``--eval-every`` steps, and writes OUT/curve.json (the evaluations, with the
scripted reference policy's and a task-ignoring policy's returns and the paper's number beside them),
OUT/history.json (every iteration's training metrics) and OUT/curve.png. OUT is relative to ``benchmarks/`` unless
absolute.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from mamba_rl.baselines import RL2Config, VariBADConfig, train_rl2, train_varibad  # noqa: E402
from mamba_rl.baselines.trainer import sub_episode_means  # noqa: E402
from mamba_rl.config import Config  # noqa: E402

from learning import scripted_returns  # noqa: E402  (beside this file)

PAPER_PRN = {"rl2": 239.0, "varibad": 218.0}  # the MAMBA paper's Table 1 on PRN (10-15M frames)
TARGET = 180.0  # within 20M env steps


def plot(curve: dict, path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    steps = [s / 1e6 for s in curve["env_steps"]]
    minutes = [t / 60 for t in curve["wall_clock_s"]]
    for ax, x, label in ((axes[0], steps, "env steps (M)"), (axes[1], minutes, "wall-clock (min)")):
        ax.plot(x, curve["return_mean"], "o-", color="tab:blue",
                label=f"{curve['algorithm']} (held-out, deterministic)")
        ax.axhline(curve["reference_policy"], color="tab:green", ls="--", label="scripted reference policy")
        ax.axhline(curve["task_ignoring_policy"], color="tab:gray", ls=":", label="task-ignoring policy")
        ax.axhline(curve["paper"], color="tab:red", ls="-.", label=f"paper's {curve['algorithm']} (10-15M frames)")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("return on 100 held-out PRN tasks")
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle(f"{curve['algorithm']} on PRN, seed {curve['seed']}, {curve['config']['num_tasks']} parallel tasks")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algorithm", choices=("rl2", "varibad"), default="rl2")
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-tasks", type=int, default=256)
    parser.add_argument("--eval-every", type=int, default=500_000)
    parser.add_argument("--max-minutes", type=float, default=None, help="stop (and evaluate) after this wall-clock")
    args = parser.parse_args()
    out = args.out if args.out.is_absolute() else Path(__file__).parent / args.out
    out.mkdir(parents=True, exist_ok=True)
    config = (VariBADConfig if args.algorithm == "varibad" else RL2Config)(num_tasks=args.num_tasks)
    train = train_varibad if args.algorithm == "varibad" else train_rl2

    def log(row: dict) -> None:
        if "eval/return_mean" in row:
            print(f"{row['step']:>11,} steps  {row['wall_time']:7.0f} s  held-out return "
                  f"{row['eval/return_mean']:6.1f} +- {row['eval/return_std']:5.1f}  "
                  f"sub-episodes {[round(x, 1) for x in sub_episode_means(row)]}", flush=True)

    started = time.strftime("%Y-%m-%d %H:%M")
    result = train("PRN", args.steps, seed=args.seed, config=config, eval_every_steps=args.eval_every,
                       eval_episodes=100, max_seconds=None if args.max_minutes is None else 60 * args.max_minutes,
                       log_fn=log)
    evaluations = result.evaluations
    last = result.history[-1]
    curve = {
        "env": "PRN", "algorithm": args.algorithm, "seed": args.seed, "started": started,
        "config": dataclasses.asdict(config),
        "env_steps": [e["step"] for e in evaluations],
        "wall_clock_s": [e["wall_time"] for e in evaluations],
        "return_mean": [e["eval/return_mean"] for e in evaluations],
        "return_std": [e["eval/return_std"] for e in evaluations],
        "sub_means": [sub_episode_means(e) for e in evaluations],
        "task_set_hash": evaluations[-1]["task_set_hash"],
        "best_return_mean": max(e["eval/return_mean"] for e in evaluations),
        "steps_per_s_overall": last["step"] / last["wall_time"],
        "paper": PAPER_PRN[args.algorithm], "target": TARGET,
        **scripted_returns(Config(env_id="PRN")),
    }
    (out / "curve.json").write_text(json.dumps(curve, indent=1) + "\n")
    (out / "history.json").write_text(json.dumps(result.history) + "\n")
    plot(curve, out / "curve.png")
    print(f"wrote {out / 'curve.json'}, {out / 'curve.png'}; best held-out return {curve['best_return_mean']:.1f}")


if __name__ == "__main__":
    main()
