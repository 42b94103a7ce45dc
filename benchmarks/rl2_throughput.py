"""RL2 (and VariBAD) throughput on PRN: env steps/s of the whole compiled loop (collection + PPO update, and VariBAD's
VAE updates) and of collection alone.

Each measurement is the median over ``--repeats`` timed calls after a compile call; one call runs one iteration of
N tasks x H = 300 steps (collection, GAE, 2 epochs x 8 minibatches of PPO). Also records the process CPU time per
iteration (the loop is sequential: on 2 cores it runs on about one). Writes ``benchmarks/results/rl2_throughput.json``.

    .venv/bin/python benchmarks/rl2_throughput.py --num-tasks 256 1024 --repeats 5 [--algorithms rl2 varibad]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import jax

from mamba_rl.baselines.rl2 import RL2, RL2Config
from mamba_rl.baselines.varibad import VariBAD, VariBADConfig
from mamba_rl.baselines.rollout import collect
from mamba_rl.envs.families.prn.env import PointRobotNavigation

from throughput import cpu_name  # beside this file

RESULTS = Path(__file__).parent / "results" / "rl2_throughput.json"


def _timed(fn, state, repeats: int) -> tuple[float, list[float], list[float], object]:
    """(compile + first call seconds, the timed calls' wall and CPU seconds, final state): fn(state) -> (state, out)."""
    start = time.perf_counter()
    state, out = fn(state)
    jax.block_until_ready(out)
    first = time.perf_counter() - start
    times, cpu = [], []
    for _ in range(repeats):
        start, cpu_start = time.perf_counter(), time.process_time()
        state, out = fn(state)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - cpu_start)
    return first, times, cpu, state


def measure(num_tasks: int, repeats: int, algorithm: str) -> dict:
    if algorithm == "varibad":
        agent = VariBAD(PointRobotNavigation(), VariBADConfig(num_tasks=num_tasks))
    else:
        agent = RL2(PointRobotNavigation(), RL2Config(num_tasks=num_tasks))
    steps = agent.steps_per_iteration
    state = agent.init(jax.random.PRNGKey(0))

    def collect_only(state):
        rollout, trajectory, _, _ = collect(agent.meta_fn, agent.policy_step, state.params, state.rollout,
                                            agent.rollout_steps)
        return state._replace(rollout=rollout), trajectory.rewards

    collect_jit = jax.jit(collect_only)
    collect_first, collect_times, _, state = _timed(collect_jit, state, repeats)
    train = lambda s: agent.train_iterations(s, num_iterations=1)  # noqa: E731
    train_first, train_times, train_cpu, state = _timed(train, state, repeats)
    collect_median, train_median = statistics.median(collect_times), statistics.median(train_times)
    return {
        "algorithm": algorithm, "num_tasks": num_tasks, "steps_per_iteration": steps,
        "with_updates": {"steps_per_s": steps / train_median, "seconds_per_iteration_median": train_median,
                         "seconds": train_times, "cpu_seconds": train_cpu,
                         "steps_per_cpu_s": steps / statistics.median(train_cpu),
                         "compile_and_first_call_s": train_first},
        "collection_only": {"steps_per_s": steps / collect_median, "seconds_median": collect_median,
                            "seconds": collect_times, "compile_and_first_call_s": collect_first},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-tasks", type=int, nargs="+", default=[256, 1024])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--algorithms", nargs="+", choices=("rl2", "varibad"), default=["rl2"])
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    load_at_start = os.getloadavg()
    rows = []
    for algorithm in args.algorithms:
        for n in args.num_tasks:
            row = measure(n, args.repeats, algorithm)
            print(f"{algorithm} N={n}: {row['with_updates']['steps_per_s']:,.0f} env steps/s with updates "
                  f"({row['with_updates']['steps_per_cpu_s']:,.0f} per CPU-second), "
                  f"{row['collection_only']['steps_per_s']:,.0f} collection only "
                  f"(compile {row['with_updates']['compile_and_first_call_s']:.1f} s)", flush=True)
            rows.append(row)
    result = {"env": "PRN", "meta_episode_length": 300, "cpu": cpu_name(), "cpu_count": os.cpu_count(),
              "jax": jax.__version__, "backend": jax.default_backend(), "load_average_at_start": load_at_start,
              "load_average_at_end": os.getloadavg(),
              "date": time.strftime("%Y-%m-%d %H:%M"), "repeats": args.repeats, "results": rows}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
