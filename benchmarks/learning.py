"""Learning benchmark: MAMBA on PRN, held-out return against real env steps and wall-clock.

    .venv/bin/python benchmarks/learning.py --steps 1000000 --out results/learning_prn

Runs (or resumes, if OUT/run exists) `mamba-rl train` with the `mamba` preset (or --preset) on PRN,
evaluating on 100 fixed held-out tasks every `--eval-every` steps. Then writes OUT/curve.json and OUT/curve.png
with the curve, the scripted reference policy's return and a task-ignoring policy's return beside it.
`--plot-only` redraws from an existing run (e.g. while it is still training). `--seeds 1,2` trains those seeds
side by side in one process (`mamba-rl train --seeds`) into OUT/seed_N/run, with OUT/seed_N/curve.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.config import make_config, parse_overrides
from mamba_rl.envs.families.prn.policy import prn_reference_policy, prn_reference_policy_init
from mamba_rl.evaluate import HELD_OUT_SEED, run_meta_episodes
from mamba_rl.run_setup import make_env
from mamba_rl.logger import read_metrics
from mamba_rl.runs.loop import RunLoop, train


def scripted_returns(config, episodes: int = 100) -> dict[str, float]:
    """Mean held-out return of the scripted reference policy and of a task-ignoring one (go to (0, 1), stay)."""
    env = make_env(config, episodes, HELD_OUT_SEED)
    tasks = env.sample_tasks(episodes, HELD_OUT_SEED)
    step_fn = jax.jit(jax.vmap(lambda s, o: prn_reference_policy(s, o, sub_episode_length=env.sub_episode_length)))

    def reference(carry, obs, is_first):
        carry = jax.tree_util.tree_map(
            lambda init, c: jnp.where(jnp.reshape(jnp.asarray(is_first), (-1,) + (1,) * (c.ndim - 1)), init, c),
            carry_init, carry)
        action, carry = step_fn(carry, jnp.asarray(obs))
        return np.asarray(action), carry

    carry_init = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (episodes, *x.shape)),
                                        prn_reference_policy_init())
    ref = run_meta_episodes(env, tasks, reference, carry_init)
    top = np.array([0.0, 1.0])  # the arc's midpoint: the best single point for a policy that ignores the task

    def go_to_top(carry, obs, is_first):
        return np.clip((top - obs[:, :2]) / 0.1, -1.0, 1.0).astype(np.float32), carry

    ignoring = run_meta_episodes(env, tasks, go_to_top, None)
    return {"reference_policy": float(ref.returns.mean()), "task_ignoring_policy": float(ignoring.returns.mean())}


def write_curve(out: Path, config, run_dir: Path | None = None) -> dict:
    """OUT/curve.json and OUT/curve.png from the evaluations in run_dir (default OUT/run)."""
    rows = [r for r in read_metrics((run_dir or out / "run") / "metrics.jsonl") if "eval/return_mean" in r]
    curve = {"env_steps": [r["step"] for r in rows], "wall_time_s": [r.get("wall_time") for r in rows],
             "updates": [r.get("train/updates") for r in rows],
             "return_mean": [r["eval/return_mean"] for r in rows], "return_std": [r["eval/return_std"] for r in rows],
             "sub_returns": [[r.get(f"eval/sub{k}_mean") for k in range(1, 4)] for r in rows],
             "preset": config.preset, **scripted_returns(config)}
    (out / "curve.json").write_text(json.dumps(curve, indent=2))
    _plot(curve, out / "curve.png")
    return curve


def _plot(curve: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    steps = np.asarray(curve["env_steps"], float)
    hours = np.asarray([t or np.nan for t in curve["wall_time_s"]], float) / 3600
    mean, std = np.asarray(curve["return_mean"]), np.asarray(curve["return_std"])
    for ax, x, label in ((axes[0], steps, "real env steps"), (axes[1], hours, "wall-clock hours (this machine)")):
        ax.plot(x, mean, "o-", label="MAMBA (held-out mean)")
        ax.fill_between(x, mean - std, mean + std, alpha=0.2)
        ax.axhline(curve["reference_policy"], color="green", ls="--", label="scripted reference policy")
        ax.axhline(curve["task_ignoring_policy"], color="gray", ls=":", label="task-ignoring policy")
        ax.axhline(200, color="red", lw=0.8, label="target 200")
        ax.set(xlabel=label)
    axes[0].xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x / 1000:.0f}k"))
    axes[0].set(ylabel="return (sum of 3 sub-episodes)", title=f"PRN, {curve.get('preset', 'mamba')} preset")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=float, default=1e6)
    parser.add_argument("--out", default="results/learning_prn")
    parser.add_argument("--eval-every", type=int, default=50_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seeds", default=None,
                        help="comma-separated seeds trained side by side in one process (OUT/seed_N/run, "
                             "OUT/seed_N/curve.json) instead of --seed")
    parser.add_argument("--preset", default="mamba", help="config preset (e.g. mamba-fast)")
    parser.add_argument("--set", action="append", default=[], help="config override key=value")
    parser.add_argument("--plot-only", action="store_true")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args()
    out = Path(args.out)
    overrides = {"steps": int(args.steps), "seed": args.seed, "eval_every": args.eval_every,
                 "checkpoint_every": 10_000, **parse_overrides(args.set)}
    config = make_config(args.preset, "PRN", overrides)
    if args.seeds is not None:
        seeds = [int(s) for s in args.seeds.split(",")]
        run_dirs = [out / f"seed_{seed}" / "run" for seed in seeds]
        if not args.plot_only:
            resume = all((d / "config.json").exists() for d in run_dirs)
            configs = [None] * len(seeds) if resume else [dataclasses.replace(config, seed=s) for s in seeds]
            trainer = RunLoop.open(configs, run_dirs, resume=resume, progress=not args.no_progress)
            try:
                trainer.train()
            finally:
                trainer.close()
        for seed, run_dir in zip(seeds, run_dirs):
            curve = write_curve(run_dir.parent, dataclasses.replace(config, seed=seed), run_dir)
            print(seed, json.dumps({k: v for k, v in curve.items() if k != "sub_returns"}))
        return
    if not args.plot_only:
        resume = (out / "run" / "config.json").exists()
        train(config, out / "run", resume=resume, progress=not args.no_progress)
    curve = write_curve(out, config)
    print(json.dumps({k: v for k, v in curve.items() if k != "sub_returns"}, indent=1))


if __name__ == "__main__":
    main()
