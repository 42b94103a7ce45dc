"""The baselines' host path (physics envs): env steps/s of one iteration (collection of whole meta-episodes on the
host, one jitted policy call per env step, then the jitted PPO update), of its two parts, and of the vector env
alone (random actions), with the preset's per-family defaults (16 envs).

Each number is the median over ``--repeats`` timed iterations after a first (compiling) one. Writes
``benchmarks/results/baseline_host_throughput.json``.

    .venv/bin/python benchmarks/baseline_host_throughput.py --env Reacher-1 --repeats 3 [--algorithm rl2]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import jax
import numpy as np

from mamba_rl.baselines.host_path import collect_meta_episodes
from mamba_rl.baselines.run import baseline_iterations, build_baseline
from mamba_rl.config import make_config

from throughput import cpu_name  # beside this file

RESULTS = Path(__file__).parent / "results" / "baseline_host_throughput.json"


def _timed(fn, repeats: int) -> list[tuple[float, float]]:
    """(wall, CPU) seconds of ``repeats`` calls of fn after a first (compiling) one."""
    fn()
    times = []
    for _ in range(repeats):
        start, cpu_start = time.perf_counter(), time.process_time()
        fn()
        times.append((time.perf_counter() - start, time.process_time() - cpu_start))
    return times


def _row(steps: int, times: list[tuple[float, float]]) -> dict:
    wall, cpu = [t[0] for t in times], [t[1] for t in times]
    return {"steps_per_s": steps / statistics.median(wall), "steps_per_cpu_s": steps / statistics.median(cpu),
            "seconds": wall, "cpu_seconds": cpu}


def measure(env_id: str, algorithm: str, repeats: int) -> dict:
    config = make_config(algorithm, env_id)
    agent = build_baseline(config)
    loop = baseline_iterations(config, agent)
    env, steps = loop.env, agent.steps_per_iteration
    state = {"state": agent.init(jax.random.PRNGKey(0))}
    parts: dict[str, list[tuple[float, float]]] = {"collection_only": [], "update_only": []}

    def iteration():  # HostIterations.iteration, its two parts timed
        s = state["state"]
        start, cpu_start = time.perf_counter(), time.process_time()
        rollout, trajectory, last_value, episodes = collect_meta_episodes(env, loop._step, s.params, s.rollout,
                                                                          loop._initial_carry)
        middle, cpu_middle = time.perf_counter(), time.process_time()
        state["state"], metrics = agent.learn(s, rollout, loop._initial_carry, trajectory, last_value, episodes)
        jax.block_until_ready(metrics)
        parts["collection_only"].append((middle - start, cpu_middle - cpu_start))
        parts["update_only"].append((time.perf_counter() - middle, time.process_time() - cpu_middle))

    rng = np.random.default_rng(0)

    def env_only():
        env.reset()
        for _ in range(env.meta_episode_length):
            env.step(rng.uniform(-1, 1, (env.num_envs, env.action_dim)).astype(np.float32))

    rows = {"with_updates": _row(steps, _timed(iteration, repeats))}
    rows.update({name: _row(steps, times[1:]) for name, times in parts.items()})  # [0]: the compiling call
    rows["env_only"] = _row(steps, _timed(env_only, repeats))
    loop.close()
    return {"env": env_id, "algorithm": algorithm, "num_envs": env.num_envs,
            "meta_episode_length": env.meta_episode_length, "steps_per_iteration": steps, **rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", nargs="+", default=["Reacher-1"])
    parser.add_argument("--algorithm", choices=("rl2", "varibad", "hyperx"), default="rl2")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    load_at_start = os.getloadavg()
    rows = []
    for env_id in args.env:
        row = measure(env_id, args.algorithm, args.repeats)
        print(f"{args.algorithm} on {env_id}, {row['num_envs']} envs, env steps/s (per CPU-second): "
              + ", ".join(f"{name} {row[name]['steps_per_s']:,.0f} ({row[name]['steps_per_cpu_s']:,.0f})"
                          for name in ("with_updates", "collection_only", "update_only", "env_only")), flush=True)
        rows.append(row)
    result = {"cpu": cpu_name(), "cpu_count": os.cpu_count(), "jax": jax.__version__,
              "backend": jax.default_backend(), "load_average_at_start": load_at_start,
              "load_average_at_end": os.getloadavg(), "date": time.strftime("%Y-%m-%d %H:%M"),
              "repeats": args.repeats, "results": rows}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
