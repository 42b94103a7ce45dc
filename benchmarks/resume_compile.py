"""How long a resumed run compiles its update, with JAX's persistent compilation cache and without it.

    .venv/bin/python benchmarks/resume_compile.py [--preset mamba-fast] [--env PRN]

Trains a run just past its random prefill (its first update compiles and, with the cache on, is stored), then
resumes two copies of it for a few more updates: one with the cache (`MAMBA_RL_COMPILATION_CACHE` pointing at
the first run's), one with it off (`MAMBA_RL_COMPILATION_CACHE=0`). Reads the "update compiled in N s" line each
prints and the command's wall-clock, and writes benchmarks/results/resume_compile.json. The three commands run one
after another in fresh processes, so a run that shares the machine slows all three alike.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RESULT = Path(__file__).resolve().parent / "results" / "resume_compile.json"
SETTINGS = ["--set", "eval_tasks=10", "--set", "tensorboard=false", "--no-progress"]


def train(args: list[str], cache: str) -> dict:
    """One `mamba-rl train` command; its wall-clock and the compile seconds it printed."""
    program = str(Path(sys.executable).with_name("mamba-rl"))
    start = time.monotonic()
    done = subprocess.run([program, "train", *args, *SETTINGS], capture_output=True, text=True,
                          env={**os.environ, "MAMBA_RL_COMPILATION_CACHE": cache})
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed:\n{done.stderr[-2000:]}")
    compiled = [float(s) for s in re.findall(r"update compiled in (\d+) s", done.stdout)]
    return {"wall_s": round(time.monotonic() - start, 1), "update_compile_s": compiled}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="mamba-fast")
    parser.add_argument("--env", default="PRN")
    parser.add_argument("--first-steps", type=int, default=9000, help="the first run's budget (past the prefill)")
    parser.add_argument("--resumed-steps", type=int, default=9300)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as work:
        work = Path(work)
        cache = str(work / "cache")
        base = ["--env", args.env, "--preset", args.preset]
        first = train([*base, "--steps", str(args.first_steps), "--logdir", str(work / "run")], cache)
        shutil.copytree(work / "run", work / "copy")
        resumed = ["--resume", "--steps", str(args.resumed_steps)]
        cached = train(["--logdir", str(work / "run"), *resumed], cache)
        uncached = train(["--logdir", str(work / "copy"), *resumed], "0")
    load = os.getloadavg()
    result = {"env": args.env, "preset": args.preset, "first_run": first, "resume_with_cache": cached,
              "resume_without_cache": uncached, "load_average_1_5_15": [round(x, 2) for x in load],
              "cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%d %H:%M")}
    RESULT.parent.mkdir(parents=True, exist_ok=True)
    RESULT.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
