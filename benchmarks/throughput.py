"""Throughput benchmark: `mamba-rl bench` with the same options, and the CPU model the benchmarks beside this file
record (`cpu_name`).

    .venv/bin/python benchmarks/throughput.py --output results/throughput [--set imag_starts=64]
    .venv/bin/python benchmarks/throughput.py --reference-dir ../shared/reference/mamba \\
        --reference-python /path/to/reference-venv/bin/python --env PRN --env Rooms-3 --env EscapeRoom

Seconds per update, collection env steps/s and act latency (`mamba_rl.bench`); with --reference-dir, the paper's
own code's update against mamba-rl's on the same environments, alternating in one run
(`mamba_rl.reference_code.timing`), kept in benchmarks/results/throughput_vs_reference.json too.
"""

from __future__ import annotations

import sys

from mamba_rl.reference_code.timing import cpu_name  # noqa: F401  (the benchmarks beside this file import it here)

if __name__ == "__main__":
    from mamba_rl.cli import main

    sys.exit(main(["bench", *sys.argv[1:]]))
