"""`mamba-rl report DIR`: the command line of the sweep report (everything heavy is imported when it runs)."""

from __future__ import annotations

import argparse
import sys


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add `report` to the command line's subparsers; returns its parser (the caller sets the handler)."""
    p = subparsers.add_parser(
        "report", help="write a Markdown and a self-contained HTML report of an evaluated sweep",
        description="Read DIR/sweep_eval.json (written by `mamba-rl evaluate-sweep DIR`) and write DIR/report.md "
                    "(PNGs in DIR/report_files/) and DIR/report.html (images embedded): the returns in the "
                    "paper's Table 1 format beside the paper's numbers, IQMs with bootstrap CIs, learning curves, "
                    "returns per sub-episode and meta-episode pictures.")
    p.add_argument("sweep_dir", metavar="DIR", help="a sweep directory evaluated by `mamba-rl evaluate-sweep`")
    p.add_argument("--out", default=None, metavar="PATH_PREFIX",
                   help="write PATH_PREFIX.md, PATH_PREFIX.html and PATH_PREFIX_files/ (default DIR/report)")
    p.add_argument("--no-pictures", action="store_true",
                   help="skip the scripted meta-episode pictures (they run each env's scripted policy)")
    return p


def run_command(args: argparse.Namespace) -> int:
    """0 when written; 2 (one line on stderr) when DIR has no sweep_eval.json."""
    from mamba_rl.report.build import build_report  # numpy and matplotlib: the CLI starts without them
    from mamba_rl.report.sweep_data import SweepEvalMissing  # numpy: the CLI starts without it

    try:
        files = build_report(args.sweep_dir, args.out, pictures=not args.no_pictures)
    except SweepEvalMissing as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"written: {files.markdown} (images in {files.images}), {files.html} and {files.summary}")
    return 0
