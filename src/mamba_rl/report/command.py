"""`mamba-rl report DIR`: the command line of the sweep report (everything heavy is imported when it runs)."""

from __future__ import annotations

import argparse
import sys


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add `report` to the command line's subparsers; returns its parser (the caller sets the handler)."""
    p = subparsers.add_parser(
        "report", help="write a Markdown and a self-contained HTML report of an evaluated sweep",
        description="Read DIR/sweep_eval.json (written by `mamba-rl evaluate-sweep DIR`) and write DIR/report.md "
                    "(PNGs in DIR/report_files/), DIR/report.html (images embedded) and DIR/report_summary.json: "
                    "the returns in the paper's Table 1 format beside the paper's numbers, IQMs with bootstrap "
                    "CIs, learning curves, returns per sub-episode and meta-episode pictures. Several DIRs give one "
                    "report over all their runs (sweeps run apart, e.g. one environment a day), written to --out.",
        epilog="examples:\n"
               "  mamba-rl report sweeps/prn\n"
               "  mamba-rl report sweeps/prn_wind sweeps/rooms3 --out tables/paper   # one table over two sweeps",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sweep_dirs", nargs="+", metavar="DIR",
                   help="a sweep directory evaluated by `mamba-rl evaluate-sweep`; several: one report over them")
    p.add_argument("--out", default=None, metavar="PATH_PREFIX",
                   help="write PATH_PREFIX.md, PATH_PREFIX.html, PATH_PREFIX_summary.json and PATH_PREFIX_files/ "
                        "(default DIR/report; required with several DIRs)")
    p.add_argument("--no-pictures", action="store_true",
                   help="skip the scripted meta-episode pictures (they run each env's scripted policy)")
    return p


def run_command(args: argparse.Namespace) -> int:
    """0 when written; 2 (one line on stderr) when a DIR has no sweep_eval.json, when several DIRs come without
    --out, or when two of them hold the same run."""
    from mamba_rl.report.build import build_report  # numpy and matplotlib: the CLI starts without them
    from mamba_rl.report.sweep_data import SweepEvalMissing, SweepsOverlap  # numpy: the CLI starts without it

    if len(args.sweep_dirs) > 1 and args.out is None:
        print(f"error: a report over {len(args.sweep_dirs)} sweeps is written to --out PATH_PREFIX (it belongs to "
              "none of them); add e.g. --out tables/report", file=sys.stderr)
        return 2
    try:
        files = build_report(args.sweep_dirs, args.out, pictures=not args.no_pictures)
    except (SweepEvalMissing, SweepsOverlap) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"written: {files.markdown} (images in {files.images}), {files.html} and {files.summary}")
    return 0
