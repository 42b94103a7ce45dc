"""The rich Console the commands print through: the terminal's width on a terminal, whole lines in a file or pipe."""

from __future__ import annotations

import os
import sys

FILE_WIDTH = 200  # a log file or pipe has no width: tables get this many columns, and text lines are not wrapped


def output_console():
    """A Console on stdout. Off a terminal rich would wrap every line at 80 columns (a log then reads
    'latest 1.11 (env ' / 'step 6,000)'): there lines stay whole, and tables get $COLUMNS columns where it is set,
    else FILE_WIDTH."""
    from rich.console import Console  # rich: the CLI starts without it

    if sys.stdout.isatty():
        return Console()
    return Console(width=None if os.environ.get("COLUMNS") else FILE_WIDTH, soft_wrap=True)


__all__ = ["FILE_WIDTH", "output_console"]
