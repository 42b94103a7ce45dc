"""Environment throughput: vectorised env steps per second of the functional 2D meta-environments.

    .venv/bin/python benchmarks/env_throughput.py --out results/env_throughput.json

For each of PRN, PRN-Wind, EscapeRoom and Rooms-3 this measures

* ``vector``: ``FunctionalVectorEnv.step`` (built by ``make_vector``) at N = 10 and N = 4096 parallel tasks,
  i.e. what the trainer sees: host -> device actions, one jitted vmapped step with auto-resets, and the
  result back as numpy. 200 calls per repeat, median of 7 repeats, after a warm-up that compiles.
* ``raw``: ``jax.vmap(MetaEpisodeFn.step)`` under ``jax.lax.scan`` for 200 steps inside ONE jitted call at
  N = 4096, so per-call Python, dispatch and transfer overhead is excluded (no meta-episode auto-reset here:
  the inner sub-episode resets of ``MetaEpisodeFn`` still run, the outer reset of the vector env does not).

Random actions are generated up front (continuous: uniform [-1, 1] f32[N, 2]; Rooms: int32[N] in [0, 5)) and
are not timed. Steps per second = N * 200 / seconds. The result JSON (``--out``) records the target
(>= 1M env steps/s at 4096 tasks, vectorised) and whether it is met; a bar chart is written beside it
(same name, ``.png``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.envs.registry import make_vector
from mamba_rl.envs.vector import FunctionalVectorEnv

ENV_IDS = ("PRN", "PRN-Wind", "EscapeRoom", "Rooms-3")
TARGET_STEPS_PER_S = 1_000_000
TARGET_NUM_ENVS = 4096


def random_actions(rng: np.random.Generator, num_batches: int, num_envs: int, discrete: bool, action_dim: int):
    """Pre-generated action batches: int32[B, N] in [0, action_dim) or f32[B, N, action_dim] in [-1, 1]."""
    if discrete:
        return rng.integers(0, action_dim, size=(num_batches, num_envs), dtype=np.int32)
    return rng.uniform(-1.0, 1.0, size=(num_batches, num_envs, action_dim)).astype(np.float32)


def bench_vector(env_id: str, num_envs: int, steps: int, repeats: int, warmup: int, seed: int) -> dict:
    """Median env steps/s of ``steps`` calls to ``FunctionalVectorEnv.step`` (``repeats`` repeats)."""
    env = make_vector(env_id, num_envs, seed)
    if not isinstance(env, FunctionalVectorEnv):
        raise TypeError(f"{env_id} did not give a FunctionalVectorEnv (got {type(env).__name__})")
    actions = random_actions(np.random.default_rng(seed), steps, num_envs, env.discrete, env.action_dim)
    env.reset()
    for i in range(warmup):  # compiles the step (and exercises the auto-reset branch if H is short)
        env.step(actions[i % steps])
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(steps):
            env.step(actions[i])  # returns numpy, so each call is complete when it returns
        seconds.append(time.perf_counter() - start)
    env.close()
    return _summary(seconds, num_envs, steps)


def bench_raw(env_id: str, num_envs: int, steps: int, repeats: int, seed: int) -> dict:
    """Median env steps/s of ``steps`` vmapped ``MetaEpisodeFn.step`` calls in one jitted ``lax.scan``."""
    env = make_vector(env_id, num_envs, seed)  # only used for its MetaEpisodeFn
    meta_fn = env.meta_fn
    base_key = jax.random.key(seed)
    task_key, reset_key, run_key = jax.random.split(base_key, 3)
    tasks = jax.vmap(meta_fn.env.sample_task)(jax.random.split(task_key, num_envs))
    state, _ = jax.vmap(meta_fn.reset)(jax.random.split(reset_key, num_envs), tasks)
    env_keys = jax.random.split(run_key, num_envs)
    actions = jnp.asarray(random_actions(np.random.default_rng(seed), steps, num_envs, env.discrete, env.action_dim))
    step_all = jax.vmap(meta_fn.step)

    @jax.jit
    def rollout(state, actions):
        def body(carry, xs):
            meta_state, checksum = carry
            index, action = xs
            keys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(env_keys, index)
            meta_state, obs, reward, is_last, sub_start = step_all(keys, meta_state, action)
            # fold every output into a scalar so XLA cannot drop any of the work
            checksum = checksum + jnp.sum(obs) + jnp.sum(reward) + jnp.sum(is_last) + jnp.sum(sub_start)
            return (meta_state, checksum), None

        indices = jnp.arange(actions.shape[0], dtype=jnp.uint32)
        (state, checksum), _ = jax.lax.scan(body, (state, jnp.float32(0.0)), (indices, actions))
        return state, checksum

    jax.block_until_ready(rollout(state, actions))  # compile + warm-up
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(rollout(state, actions))
        seconds.append(time.perf_counter() - start)
    return _summary(seconds, num_envs, steps)


def _summary(seconds: list[float], num_envs: int, steps: int) -> dict:
    median = statistics.median(seconds)
    return {
        "num_envs": num_envs,
        "steps_per_repeat": steps,
        "repeats": len(seconds),
        "median_seconds": median,
        "steps_per_s": num_envs * steps / median,
        "us_per_call": median / steps * 1e6,
        "steps_per_s_all_repeats": [num_envs * steps / s for s in seconds],
    }


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = [
        ("vector, N=10", lambda r: r["vector"]["10"]),
        (f"vector, N={TARGET_NUM_ENVS}", lambda r: r["vector"][str(TARGET_NUM_ENVS)]),
        (f"raw jitted scan, N={TARGET_NUM_ENVS}", lambda r: r["raw"][str(TARGET_NUM_ENVS)]),
    ]
    env_ids = list(results["envs"])
    x = np.arange(len(env_ids))
    width = 0.8 / len(series)
    fig, ax = plt.subplots(figsize=(7.5, 4.0))
    for i, (label, get) in enumerate(series):
        values = [get(results["envs"][e])["steps_per_s"] for e in env_ids]
        ax.bar(x + (i - (len(series) - 1) / 2) * width, values, width, label=label)
    ax.axhline(TARGET_STEPS_PER_S, color="k", linestyle="--", linewidth=1, label="target 1M steps/s")
    ax.set_yscale("log")
    ax.set_xticks(x, env_ids)
    ax.set_ylabel("env steps / s")
    ax.set_title("Functional env throughput (random actions, median of repeats)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="results/env_throughput.json")
    parser.add_argument("--envs", nargs="+", default=list(ENV_IDS))
    parser.add_argument("--num-envs", nargs="+", type=int, default=[10, TARGET_NUM_ENVS])
    parser.add_argument("--raw-num-envs", type=int, default=TARGET_NUM_ENVS)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    started = time.time()
    envs = {}
    for env_id in args.envs:
        envs[env_id] = {"vector": {}, "raw": {}}
        for n in args.num_envs:
            envs[env_id]["vector"][str(n)] = bench_vector(env_id, n, args.steps, args.repeats, args.warmup, args.seed)
        envs[env_id]["raw"][str(args.raw_num_envs)] = bench_raw(
            env_id, args.raw_num_envs, args.steps, args.repeats, args.seed
        )
        print(f"  {env_id} done ({time.time() - started:.0f} s)", flush=True)

    key = str(TARGET_NUM_ENVS)
    met = {e: r["vector"][key]["steps_per_s"] >= TARGET_STEPS_PER_S for e, r in envs.items() if key in r["vector"]}
    results = {
        "benchmark": "env_throughput",
        "command": f".venv/bin/python benchmarks/env_throughput.py --out {args.out}",
        "method": (
            f"vector: FunctionalVectorEnv.step from make_vector(env_id, N, seed={args.seed}), {args.steps} calls "
            f"per repeat, median of {args.repeats} repeats after {args.warmup} warm-up calls (compilation "
            "excluded); includes host->device actions, auto-resets and the numpy result. raw: jax.vmap("
            f"MetaEpisodeFn.step) under jax.lax.scan for {args.steps} steps in one jit (no per-call overhead, "
            "no outer meta-episode auto-reset). Actions pre-generated: uniform [-1,1] f32[N,2] (continuous), "
            "int32[N] in [0,5) (Rooms). steps_per_s = N * steps / median seconds."
        ),
        "target": {
            "description": f">= 1M env steps/s at {TARGET_NUM_ENVS} tasks, vectorised (FunctionalVectorEnv.step)",
            "steps_per_s": TARGET_STEPS_PER_S,
            "num_envs": TARGET_NUM_ENVS,
            "met": met,
            "met_all": bool(met) and all(met.values()),
        },
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "load_average_at_end": list(os.getloadavg()),
            "jax_version": jax.__version__,
            "jax_backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()],
        },
        "total_seconds": time.time() - started,
        "envs": envs,
    }
    out.write_text(json.dumps(results, indent=2) + "\n")
    png = out.with_suffix(".png")
    plot(results, png)

    header = f"{'env':<12}" + "".join(f"{'vector N=' + n:>16}" for n in map(str, args.num_envs))
    header += f"{'raw N=' + str(args.raw_num_envs):>16}{'target met':>12}"
    print(header)
    for env_id, r in envs.items():
        row = f"{env_id:<12}" + "".join(f"{r['vector'][str(n)]['steps_per_s']:>16,.0f}" for n in args.num_envs)
        row += f"{r['raw'][str(args.raw_num_envs)]['steps_per_s']:>16,.0f}"
        row += f"{str(met.get(env_id, '-')):>12}"
        print(row)
    print(f"(env steps/s; target >= {TARGET_STEPS_PER_S:,} at N={TARGET_NUM_ENVS}, vectorised)")
    print(f"wrote {out} and {png} in {time.time() - started:.0f} s")


if __name__ == "__main__":
    main()
