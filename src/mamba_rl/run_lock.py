"""One writer per run directory: an exclusive `flock` on RUN/.writer.lock, held for as long as a process trains.

The lock belongs to the open file, so the operating system lets go of it when the process ends in any way (kill -9
included): a lock file left behind never blocks a later run. The file holds the writer's PID for the message a
second writer gets. Readers (`eval`, `plot`, `report`, `evaluate-sweep`) take no lock and work beside a live run.
The file is never deleted while it may be locked (a deleted, re-created lock file would let two writers in).
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

LOCK_FILE = ".writer.lock"


class RunDirectoryBusy(RuntimeError):
    """Another live process is writing this run directory."""


class RunLock:
    """Take the run directory's writer lock (creating the directory, as a run would); RunDirectoryBusy if another
    process holds it. `release()` (or the end of the process) lets it go."""

    def __init__(self, run_dir: str | Path):
        self.run_dir = Path(run_dir)
        self.created_dir = not self.run_dir.exists()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.run_dir / LOCK_FILE
        self._fd: int | None = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = self._holder()
            os.close(self._fd)
            self._fd = None
            raise RunDirectoryBusy(
                f"{self.run_dir} is being written by another process ({holder}): one run directory takes one "
                f"writer. Wait for that run to end (or stop it: it saves and exits on Ctrl-C), then --resume; or "
                f"choose another --logdir") from None
        os.ftruncate(self._fd, 0)
        os.write(self._fd, f"{os.getpid()}\n".encode())

    def _holder(self) -> str:
        try:
            pid = os.pread(self._fd, 32, 0).decode().strip()
        except OSError:
            pid = ""
        return f"PID {pid}" if pid.isdigit() else "PID unknown"

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self, discard_new_dir: bool = False) -> None:
        """Let go of the lock. discard_new_dir: the run never started (a refused config): remove the directory
        again where this lock created it and nothing else was written into it."""
        if self._fd is None:
            return
        try:
            if discard_new_dir and self.created_dir and [p.name for p in self.run_dir.iterdir()] == [LOCK_FILE]:
                self.path.unlink()  # still locked by us: no one else can hold this file
                self.run_dir.rmdir()
        except OSError:
            pass
        finally:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


__all__ = ["LOCK_FILE", "RunDirectoryBusy", "RunLock"]
