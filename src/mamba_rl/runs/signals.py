"""Stopping a run cleanly: SIGINT / SIGTERM noted and acted on at the loop's next safe point."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from typing import Any, Iterator


class TrainingInterrupted(KeyboardInterrupt):
    """SIGINT (Ctrl-C) or SIGTERM stopped training at a safe point; `latest` was saved there first."""

    def __init__(self, env_steps: int, signal_name: str):
        super().__init__(f"{signal_name} at env step {env_steps}; 'latest' saved there")
        self.env_steps, self.signal_name = env_steps, signal_name


class StopRequested(Exception):
    """Raised at a safe point of the loop once a stop signal came (the loop saves `latest`, then stops)."""


class StopSignals:
    """While training: SIGINT and SIGTERM are noted instead of raised, and the loop stops at its next safe point
    (after an env step, an update, or an evaluation step) with `latest` saved whole; a second signal quits at once
    (KeyboardInterrupt), except during a checkpoint save, which always finishes. Outside the `with` block, or off
    the main thread (which alone receives signals), nothing is installed and `check` never fires."""

    def __init__(self, install: bool = True):
        """install=False: never take the signals over (a library call's loop: Ctrl-C raises as it always does)."""
        self.install = install
        self.signum: int | None = None
        self.saving = False  # a checkpoint save is under way: a second signal waits for it
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        if self.install and threading.current_thread() is threading.main_thread() and not self._previous:
            self._previous = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc) -> None:
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        self._previous = {}

    def _handle(self, signum: int, frame) -> None:
        if self.signum is None:
            self.signum = signum
            os.write(2, f"\n{signal.Signals(signum).name}: stopping at the next safe point and saving 'latest' "
                        f"(send it again to quit without saving)\n".encode())
        elif not self.saving:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def while_saving(self) -> Iterator[None]:
        """Inside: a checkpoint save is under way, and a stop signal waits for it to finish."""
        self.saving = True
        try:
            yield
        finally:
            self.saving = False

    def check(self, *_: Any) -> None:
        """Raise StopRequested if a signal came (also usable as an `on_progress` callback)."""
        if self.signum is not None:
            raise StopRequested

    def interrupted(self, env_steps: int) -> TrainingInterrupted:
        return TrainingInterrupted(env_steps, signal.Signals(self.signum).name)


__all__ = ["StopRequested", "StopSignals", "TrainingInterrupted"]
