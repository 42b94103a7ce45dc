"""Throughput benchmark (same as `mamba-rl bench`): seconds per update, collection env steps/s, act latency.

    .venv/bin/python benchmarks/throughput.py --out results/throughput [--set imag_starts=64]

With --reference-dir, instead: the paper's own code's update against mamba-rl's on the same environments, in one
run, alternating (reference k updates, mamba-rl k updates, ...) so that machine load hits both alike:

    .venv/bin/python benchmarks/throughput.py --reference-dir ../shared/reference/mamba \\
        --reference-python /path/to/reference-venv/bin/python --env PRN --env Rooms-3 --env EscapeRoom

The reference side is benchmarks/reference_update.py, a worker under the reference's interpreter (torch, gym 0.23;
created as .venv-reference when --reference-python is not given, as reference_run.py does). Each environment's
reference config is its own section of the reference's configs.yaml at the full world-model horizon (REFERENCE_SETUPS);
mamba-rl's side is the same environment under --preset (default `mamba`, the reference's settings). Writes
OUT/vs_reference.json and benchmarks/results/throughput_vs_reference.json: per environment the medians, every time,
and the ratio reference / mamba-rl.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

BENCHMARKS = Path(__file__).resolve().parent
RESULT_COPY = BENCHMARKS / "results" / "throughput_vs_reference.json"
# A pause before each side's turn: the other side's thread pools (OpenMP, XLA's) keep spinning for a while after
# their last op and would otherwise take CPU from the first update timed after them.
SETTLE_S = 1.0

# env id -> (configs.yaml section, the reference's task name, overrides); every one at the full world-model horizon
# (mamba-rl's bench times full-length batches): Rooms' `initial_wm_horizon` is otherwise 50 of 200 at the start of a
# run, and its `num_meta_episodes` is 1 in the reference's config where the project's Rooms-3 has 2 (README, deviations).
REFERENCE_SETUPS = {
    "PRN": ("halfcircle", "halfcircle_prn", {}),
    "Rooms-3": ("rooms", "rooms_3", {"num_meta_episodes": 2, "initial_wm_horizon": 200}),
    "EscapeRoom": ("escaperoom", "escaperoom_barrier", {}),
}


class ReferenceWorker:
    """benchmarks/reference_update.py running under the reference's interpreter, driven line by line."""

    def __init__(self, python: str, reference_dir: Path, env_id: str, threads: int, log: Path):
        section, task, overrides = REFERENCE_SETUPS[env_id]
        command = [python, str(BENCHMARKS / "reference_update.py"), "--reference-dir", str(reference_dir),
                   "--section", section, "--task", task, "--threads", str(threads),
                   *[f"--set={key}={value!r}" for key, value in overrides.items()]]
        env = {**os.environ, "PYTHONUNBUFFERED": "1",
               **{name: str(threads) for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}}
        self.log = log
        with log.open("w") as stderr:  # the reference's warnings go to the log, not the terminal
            self.process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=stderr,
                                            text=True, env=env)
        self.info = json.loads(self._reply("READY "))

    def _reply(self, prefix: str) -> str:
        for line in self.process.stdout:
            if line.startswith(prefix):
                return line[len(prefix):]
        tail = "\n".join(self.log.read_text().splitlines()[-25:])
        raise RuntimeError(f"the reference worker exited (code {self.process.wait()}) before printing {prefix!r}; "
                           f"the end of {self.log}:\n{tail}")

    def time_updates(self, count: int) -> list[float]:
        self.process.stdin.write(f"{count}\n")
        self.process.stdin.flush()
        return json.loads(self._reply("TIMES "))

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.stdin.write("quit\n")
            self.process.stdin.close()
            self.process.wait(timeout=60)


def compare_with_reference(args) -> dict:
    import jax

    from mamba_rl.bench import update_timer
    from mamba_rl.config import make_config, parse_overrides
    from reference_run import ensure_interpreter

    python = ensure_interpreter(args.reference_python)
    reference_dir = Path(args.reference_dir).resolve()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for env_id in args.env:
        if env_id not in REFERENCE_SETUPS:
            sys.exit(f"--env {env_id}: no reference setup; choose from {', '.join(REFERENCE_SETUPS)}")
        print(f"{env_id}: starting the reference worker ({REFERENCE_SETUPS[env_id][0]} config) ...", flush=True)
        worker = ReferenceWorker(python, reference_dir, env_id, args.threads, out / f"reference_{env_id}.log")
        try:
            config = make_config(args.preset, env_id, parse_overrides(args.set))
            print(f"{env_id}: compiling mamba-rl's update ({args.preset}) ...", flush=True)
            ours, ours_info = update_timer(config)
            ours()  # a second call: the first after compilation can still pay for allocation
            times = {"reference": [], "mamba_rl": []}
            for round_index in range(args.rounds):
                time.sleep(SETTLE_S)
                times["reference"] += worker.time_updates(args.per_round)
                time.sleep(SETTLE_S)
                for _ in range(args.per_round):
                    start = time.perf_counter()
                    jax.block_until_ready(ours())
                    times["mamba_rl"].append(time.perf_counter() - start)
                print(f"  round {round_index + 1}/{args.rounds}: reference "
                      f"{np.median(times['reference'][-args.per_round:]):.2f} s, mamba-rl "
                      f"{np.median(times['mamba_rl'][-args.per_round:]):.2f} s per update", flush=True)
        finally:
            worker.close()
        reference_s, ours_s = float(np.median(times["reference"])), float(np.median(times["mamba_rl"]))
        row = {"env_id": env_id, "preset": args.preset, "reference_s_median": reference_s, "mamba_rl_s_median": ours_s,
               "ratio": reference_s / ours_s, "reference_s_all": times["reference"], "mamba_rl_s_all": times["mamba_rl"],
               "reference": worker.info, "mamba_rl": ours_info}
        rows.append(row)
        print(f"{env_id}: reference {reference_s:.2f} s, mamba-rl {ours_s:.2f} s per update (median of "
              f"{len(times['mamba_rl'])}): {row['ratio']:.2f}x", flush=True)
    result = {"description": "seconds per training update, the paper's code (its Dreamer._train) against mamba-rl's "
                             "train_step, alternating in one run", "rounds": args.rounds, "per_round": args.per_round,
              "threads": args.threads, "settle_s": SETTLE_S, "rows": rows,
              "machine": {"platform": platform.platform(), "processor": cpu_name(), "jax": jax.__version__,
                          "cpu_count": os.cpu_count(), "date": time.strftime("%Y-%m-%d %H:%M")}}
    for path in (out / "vs_reference.json", RESULT_COPY):
        path.write_text(json.dumps(result, indent=2))
    print(f"written to {out / 'vs_reference.json'} and {RESULT_COPY}")
    return result


def cpu_name() -> str:
    """The CPU model from /proc/cpuinfo (platform.processor() elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="results/throughput")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--set", action="append", default=[], help="config override key=value")
    parser.add_argument("--reference-dir", default=None, help="a checkout of github zoharri/mamba: time it side by side")
    parser.add_argument("--reference-python", default=None,
                        help="interpreter with torch, numpy, ruamel.yaml, gym 0.23, opencv (default: .venv-reference)")
    parser.add_argument("--env", action="append", default=None, help=f"with --reference-dir: {', '.join(REFERENCE_SETUPS)}")
    parser.add_argument("--preset", default="mamba")
    parser.add_argument("--rounds", type=int, default=5, help="with --reference-dir: alternations")
    parser.add_argument("--per-round", type=int, default=2, help="with --reference-dir: updates per side per round")
    parser.add_argument("--threads", type=int, default=2, help="the reference's torch threads")
    args = parser.parse_args()
    if args.reference_dir:
        args.env = args.env or ["PRN"]
        compare_with_reference(args)
    else:
        from mamba_rl.bench import run_throughput
        from mamba_rl.config import parse_overrides

        run_throughput(Path(args.out), repeats=args.repeats, overrides=parse_overrides(args.set))
