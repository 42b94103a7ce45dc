"""What `loop.RunLoop` asks of a learner, and the pieces learners share.

A learner trains one run (or several seeds at once) and owns everything that is its agent's: the envs, the
replay, the agent state, the random streams. The loop owns the run directory: checkpoints, metrics, clocks,
signals, evaluations, the display. A learner provides:

    members                   the runs it trains, each a member (a single-run learner is its own only member)
    evaluates_at_start        evaluate the untrained policy at step 0 of a fresh run (the baselines' curves do)
    env_steps, updates        the slowest member's counters (what the display shows)
    planned_steps             the env steps the run ends at (config.steps, or whole iterations past it)
    start(display, check_stop)  before the first step; `check_stop()` raises at a safe point once a stop came
    catch_up() -> Rows        what a resumed run still owed at its checkpoint (updates between a step and its jobs)
    advance(until) -> Rows    train until a member's env steps reach until[member], a metrics row is due, or
                              all finish (at least one step); Rows are the metrics rows, logged as they come
    close()

and per member:

    env_steps, updates, finished, can_evaluate, recent_return
    evaluate(check_stop) -> EvalResult     on the held-out tasks
    state_template()                       the structure a checkpoint's state is restored onto
    saved_state(name) -> (state, metadata, extras or None)   what a checkpoint `name` holds of the learner
    saved(name)                            after the save (a replay drops the files it no longer needs)
    restore(state, metadata, extras) -> problems   the learner's part of a resume; problems (strings) where the
                                           run's files no longer match the checkpoint
"""

from __future__ import annotations

import math
from typing import Any

from mamba_rl.checkpoint import Checkpointer

Rows = list[tuple[int, int, dict[str, Any]]]  # (member index, env step, metrics row) to log


class TrainingDiverged(RuntimeError):
    """A loss, or an environment's output, became NaN or infinite; the last good checkpoint is left untouched."""


class Diverged(Exception):
    """Raised by a learner for the loop to stop on: `what` went non-finite; the loop adds where the last good
    checkpoint is and `advice`, and raises TrainingDiverged."""

    def __init__(self, what: str, advice: str | None = None, member: int = 0, stopping: str = "stopping"):
        super().__init__(what)
        self.what, self.advice, self.member, self.stopping = what, advice, member, stopping


def last_good_checkpoint(checkpointer: Checkpointer) -> str:
    """Where a stopped run's last good state is, for its error message."""
    latest = checkpointer.latest_step("latest")
    return (f"the last good checkpoint is {checkpointer.directory / 'latest'} (env step {latest}), left as it was"
            if latest is not None else "no checkpoint had been saved yet")


class Every:
    """A period on a growing counter: `due` once the counter passes the next multiple, `fire` also moves on."""

    def __init__(self, period: int, start: int):
        self.period = period
        self.next = (start // period + 1) * period

    def due(self, value: int) -> bool:
        return value >= self.next

    def fire(self, value: int) -> bool:
        if value < self.next:
            return False
        self.next = (value // self.period + 1) * self.period
        return True


def finite_or_none(value: float) -> float | None:
    """A number for JSON metadata: None for -inf (nothing evaluated yet) and NaN."""
    return value if math.isfinite(value) else None


__all__ = ["Diverged", "Every", "Rows", "TrainingDiverged", "finite_or_none", "last_good_checkpoint"]
