"""VariBAD against VariBAD-Local on Rooms-4: held-out return against env steps, both trained at the same budget.

    nice -n 5 .venv/bin/python benchmarks/varibad_local_rooms.py --steps 20000000 --out results/varibad_local_rooms4

Trains VariBAD (global reconstruction: every belief decodes the whole meta-episode) and VariBAD-Local (each belief
decodes only the ``--window`` = 10 transitions around its step, the MAMBA paper's section 3.2 and appendix), one
after the other, with the same hyperparameters, seed and budget; each is scored with its deterministic policy on
the project's ``--eval-episodes`` held-out Rooms-4 tasks every ``--eval-every`` steps. Writes OUT/curve.json (both
curves, the scripted reference policy's return and the paper's numbers beside them), OUT/history.json (every
iteration's training metrics of both) and OUT/curve.png. OUT is relative to ``benchmarks/`` unless absolute.

Hyperparameters: VariBAD's original grid-world configuration (``BASELINES.md``: gamma 0.95, GAE lambda 0.95,
clip 0.05, entropy 0.01, 4 minibatches, policy [32], GRU 64, reward decoder [32, 32], KL weight 0.01, VAE batch 25)
on top of ``VariBADConfig``'s, except the VAE buffer: ``--buffer-size`` meta-episodes (default 10k; the original's
100k of 200 steps would take ~0.8 GB) and the reward decoder, a regression head rather than the original's
multi-head Bernoulli over grid cells.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from mamba_rl.baselines import VariBAD, VariBADConfig, train_agent  # noqa: E402
from mamba_rl.baselines.held_out import HeldOutEvaluator  # noqa: E402
from mamba_rl.baselines.run import BASELINE_ENV_DEFAULTS  # noqa: E402
from mamba_rl.baselines.trainer import resolve_functional_env, sub_episode_means  # noqa: E402
from mamba_rl.envs.meta import MetaEpisodeFn  # noqa: E402
from mamba_rl.envs.families.rooms.policy import rooms_reference_policy, rooms_reference_policy_init  # noqa: E402

ENV = "Rooms-4"
PAPER_ROOMS4 = {"varibad": 14.1, "varibad_local": 88.1, "mamba": 136.7}  # the MAMBA paper's appendix table
GRID_WORLD = BASELINE_ENV_DEFAULTS["varibad"]["Rooms"]  # what `--preset varibad` trains on Rooms
COLOURS = {"varibad": "tab:blue", "varibad_local": "tab:orange"}


def reference_return(meta_fn: MetaEpisodeFn, episodes: int) -> float:
    """Mean held-out return of the scripted Rooms policy, scored by the baselines' own held-out rollout."""
    env = meta_fn.env
    act = jax.vmap(partial(rooms_reference_policy, num_rooms=env.num_rooms,
                           sub_episode_length=env.sub_episode_length))

    def step(_params, memory, observation):  # one meta-episode per task: the memory starts fresh, never resets
        action, memory = act(memory, observation.obs)
        return memory, action

    def initial_memory(n: int):
        return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n, *x.shape)),
                                      rooms_reference_policy_init(env.num_rooms))

    return float(HeldOutEvaluator(meta_fn, step, initial_memory, episodes)(None).returns.mean())


def plot(curve: dict, path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True, layout="constrained")
    fig.suptitle(f"VariBAD vs VariBAD-Local on {ENV}, seed {curve['seed']}, {curve['num_tasks']} parallel tasks")
    axes[0].set_ylabel(f"return on {curve['eval_episodes']} held-out {ENV} tasks")
    for name, run in curve["runs"].items():
        label = f"{name} (window {run['decode_window']})" if run["decode_window"] else name
        for ax, x in ((axes[0], [s / 1e6 for s in run["env_steps"]]), (axes[1], [t / 60 for t in run["wall_clock_s"]])):
            ax.plot(x, run["return_mean"], "o-", color=COLOURS[name], label=label)
    for ax, xlabel in zip(axes, ("env steps (M)", "wall-clock (min)")):
        ax.axhline(curve["reference_policy"], color="tab:green", ls="--", label="scripted reference policy")
        for name, value in curve["paper"].items():
            ax.axhline(value, color=COLOURS.get(name, "tab:red"), ls=":", lw=1, label=f"paper's {name}")
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper left")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, required=True, help="env steps per variant")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-tasks", type=int, default=256)
    parser.add_argument("--window", type=int, default=10, help="VariBAD-Local's decode window")
    parser.add_argument("--buffer-size", type=int, default=10_000)
    parser.add_argument("--eval-every", type=int, default=1_000_000)
    parser.add_argument("--eval-episodes", type=int, default=100)
    return parser.parse_args()


def main() -> None:
    args = arguments()
    out = args.out if args.out.is_absolute() else Path(__file__).parent / args.out
    out.mkdir(parents=True, exist_ok=True)
    env = resolve_functional_env(ENV)
    base = VariBADConfig(num_tasks=args.num_tasks).replace(**GRID_WORLD, buffer_size=args.buffer_size)
    curve = {"env": ENV, "seed": args.seed, "num_tasks": args.num_tasks, "eval_episodes": args.eval_episodes,
             "started": time.strftime("%Y-%m-%d %H:%M"), "config": dataclasses.asdict(base), "runs": {},
             "paper": PAPER_ROOMS4}
    histories = {}
    for name, window in (("varibad", 0), ("varibad_local", args.window)):
        agent = VariBAD(env, base.replace(decode_window=window))

        def log(row: dict, name: str = name) -> None:
            if "eval/return_mean" in row:
                print(f"{name:>13} {row['step']:>11,} steps  {row['wall_time']:7.0f} s  held-out return "
                      f"{row['eval/return_mean']:6.1f} +- {row['eval/return_std']:5.1f}", flush=True)

        result = train_agent(agent, args.steps, args.seed, eval_every_steps=args.eval_every,
                             eval_episodes=args.eval_episodes, log_fn=log)
        evaluations, last = result.evaluations, result.history[-1]
        curve["runs"][name] = {
            "decode_window": window,
            "env_steps": [e["step"] for e in evaluations],
            "wall_clock_s": [e["wall_time"] for e in evaluations],
            "return_mean": [e["eval/return_mean"] for e in evaluations],
            "return_std": [e["eval/return_std"] for e in evaluations],
            "sub_means": [sub_episode_means(e) for e in evaluations],
            "best_return_mean": max(e["eval/return_mean"] for e in evaluations),
            "steps_per_s_overall": last["step"] / last["wall_time"],
        }
        curve["task_set_hash"] = evaluations[-1]["task_set_hash"]
        histories[name] = result.history
    curve["reference_policy"] = reference_return(agent.meta_fn, args.eval_episodes)
    (out / "curve.json").write_text(json.dumps(curve, indent=1) + "\n")
    (out / "history.json").write_text(json.dumps(histories) + "\n")
    plot(curve, out / "curve.png")
    best = {name: round(run["best_return_mean"], 1) for name, run in curve["runs"].items()}
    print(f"wrote {out / 'curve.json'}, {out / 'curve.png'}; best held-out returns {best}, "
          f"scripted reference {curve['reference_policy']:.1f}")


if __name__ == "__main__":
    main()
