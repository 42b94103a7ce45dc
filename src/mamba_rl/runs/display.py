"""What a run shows while it trains: a progress bar on a terminal, one-line summaries otherwise."""

from __future__ import annotations

import sys
import time
from typing import Any

LINE_EVERY_S = 30.0  # seconds between one-line summaries when the output is not a terminal


def clock_text(seconds: float) -> str:
    """'m:ss', or 'h:mm:ss' from an hour on."""
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}:{rest // 60:02d}:{rest % 60:02d}" if hours else f"{rest // 60}:{rest % 60:02d}"


def bar_columns(width: int) -> list:
    """The progress bar's columns for a terminal `width` characters wide: steps, last evaluation, training return
    and ETA always (~72 characters), then the bar and the update count from 100, speed and elapsed time from 120,
    wider phase and bar from 135."""
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn  # only on a terminal (start-up time)

    phase = 16 if width >= 135 else 12
    columns = [TextColumn(f"[bold]{{task.fields[phase]:<{phase}.{phase}}}")]
    if width >= 100:
        columns.append(BarColumn(bar_width=20 if width >= 135 else 10))
    columns.append(TextColumn("{task.completed:>9,.0f}/{task.total:,.0f} st"))
    if width >= 100:
        columns.append(TextColumn("upd {task.fields[updates]:>6}"))
    columns += [TextColumn("eval {task.fields[eval]:>7}"), TextColumn("ret {task.fields[ret]:>7}")]
    if width >= 120:
        columns += [TextColumn("{task.fields[sps]:>6} st/s"), TimeElapsedColumn()]
    columns.append(TextColumn("eta {task.fields[eta]}"))
    return columns


class Display:
    """A rich progress bar on a terminal (phase, env steps, updates, last eval return, training meta-episode
    return, steps/s, elapsed, ETA), else one-line summaries every LINE_EVERY_S seconds and after each evaluation;
    and a message while something compiles.

    `trainer` is what it reads: `config` (env_id, preset), `planned_steps` (where the run ends), `env_steps`,
    `updates`, `last_eval`, `recent_return`. The ETA is the remaining env steps over the speed measured since the first update finished,
    compile time left out: before that (the random prefill is fast, the first compile slow) the speed says nothing
    about the rest. progress: True (bar on a terminal, lines otherwise), "lines", or False (nothing)."""

    def __init__(self, trainer: Any, progress: bool | str = True, console: Any = None):
        """console: a rich Console to draw the bar on (a terminal of its own width); None: stdout."""
        self.trainer = trainer
        if isinstance(progress, str) and progress != "lines":
            raise ValueError(f"progress must be True, False or 'lines', got {progress!r}")
        if not progress:
            self.mode = "off"
        else:
            terminal = console.is_terminal if console is not None else sys.stdout.isatty()
            self.mode = "bar" if progress != "lines" and terminal else "lines"
        self._console = console
        self._progress = None
        self._task = None
        self._phase = "prefill"
        self._last_refresh = 0.0
        self._compiling = "update"  # what the last `compiling` call named
        self._compile_seconds = 0.0  # total time spent compiling, left out of the speed
        self._anchor: tuple[float, int, float] | None = None  # (time, env steps, compile seconds) at the first update
        self._last_line = 0.0
        self._last_line_eval: float | None = None

    def __enter__(self) -> Display:
        if self.mode == "off":
            return self
        t = self.trainer
        self._t0, self._s0, self._u0 = time.monotonic(), t.env_steps, t.updates
        self._last_line = self._t0
        if self.mode == "bar":
            from rich import get_console  # only on a terminal (start-up time)
            from rich.progress import Progress  # as above

            console = self._console or get_console()
            self._progress = Progress(*bar_columns(console.width), console=console)
            self._progress.__enter__()
            self._task = self._progress.add_task("train", total=t.planned_steps, completed=t.env_steps,
                                                 phase=self._phase, updates=t.updates, eval="-", ret="-", sps="-",
                                                 eta="-")
        else:
            print(f"training {t.config.env_id} ({t.config.preset}) to {t.planned_steps:,} env steps", flush=True)
        return self

    def message(self, text: str) -> None:
        """A line above the bar (or on its own line without one)."""
        if self.mode == "bar":
            self._progress.console.print(text, markup=False, highlight=False)
        elif self.mode == "lines":
            print(text, flush=True)

    def compiling(self, first: bool, batch_length: int | None = None, what: str = "the update") -> None:
        """`what` starts compiling (`first`: the first time; later ones are a new world-model horizon)."""
        length = f" for batch length {batch_length}" if batch_length else ""
        self._compiling = what.removeprefix("the ")
        self.message(f"compiling {what}{length}, ~1-2 min the first time" if first else
                     f"compiling {what}{length} (a new world-model horizon)")
        self.status(f"compiling {self._compiling}")

    def compiled(self, seconds: float) -> None:
        self._compile_seconds += seconds
        self.message(f"{self._compiling} compiled in {seconds:.0f} s")

    def status(self, phase: str) -> None:
        if phase != self._phase:
            self._phase = phase
            self.refresh(force=True)

    def speed(self) -> float | None:
        """Env steps per second since the first update finished, compile time excluded (None before)."""
        if self._anchor is None:
            return None
        start, steps, compile_seconds = self._anchor
        seconds = time.monotonic() - start - (self._compile_seconds - compile_seconds)
        done = self.trainer.env_steps - steps
        return done / seconds if done > 0 and seconds > 0 else None

    def eta(self) -> float | None:
        speed = self.speed()
        remaining = max(self.trainer.planned_steps - self.trainer.env_steps, 0)
        return remaining / speed if speed else None

    def refresh(self, force: bool = False) -> None:
        if self.mode == "off":
            return
        now = time.monotonic()
        t = self.trainer
        if self._anchor is None and t.updates > self._u0:
            self._anchor = (now, t.env_steps, self._compile_seconds)
        if self.mode == "lines":
            evaluated = t.last_eval is not None and t.last_eval != self._last_line_eval
            if evaluated or now - self._last_line >= LINE_EVERY_S:
                self.print_line()
            return
        if not force and now - self._last_refresh < 0.5:
            return
        self._last_refresh = now
        speed = self.speed() or (t.env_steps - self._s0) / max(now - self._t0, 1e-9)
        eta = self.eta()
        ret = t.recent_return
        self._progress.update(self._task, completed=min(t.env_steps, t.planned_steps), phase=self._phase,
                              updates=t.updates, sps=f"{speed:,.0f}", eta="-" if eta is None else clock_text(eta),
                              eval="-" if t.last_eval is None else f"{t.last_eval:.1f}",
                              ret="-" if ret is None else f"{ret:.1f}")

    def summary_line(self) -> str:
        t = self.trainer
        now = time.monotonic()
        speed = self.speed() or (t.env_steps - self._s0) / max(now - self._t0, 1e-9)
        eta, ret = self.eta(), t.recent_return
        return (f"steps {t.env_steps:,}/{t.planned_steps:,} | updates {t.updates:,} | {speed:,.0f} steps/s | "
                f"train return {'-' if ret is None else f'{ret:.1f}'} | "
                f"eval {'-' if t.last_eval is None else f'{t.last_eval:.1f}'} | {self._phase} | "
                f"elapsed {clock_text(now - self._t0)} | eta {'-' if eta is None else clock_text(eta)}")

    def print_line(self) -> None:
        self._last_line = time.monotonic()
        self._last_line_eval = self.trainer.last_eval
        print(self.summary_line(), flush=True)

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self.refresh(force=True)
            self._progress.__exit__(*exc)
        elif self.mode == "lines" and exc[0] is None:
            self.print_line()


__all__ = ["Display", "LINE_EVERY_S", "clock_text"]
