"""Throughput benchmark (same as `mamba-rl bench`): seconds per update, collection env steps/s, act latency.

    .venv/bin/python benchmarks/throughput.py --out results/throughput [--set imag_starts=64]
"""

import argparse
from pathlib import Path

from mamba_rl.bench import run_throughput
from mamba_rl.config import parse_overrides

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="results/throughput")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--set", action="append", default=[], help="config override key=value")
    args = parser.parse_args()
    run_throughput(Path(args.out), repeats=args.repeats, overrides=parse_overrides(args.set))
