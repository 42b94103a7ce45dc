"""Several seeds of one config trained in one process, in lockstep: one vmapped update and one vmapped act.

Each seed is an ordinary `DreamerLearner` with its own run directory (LOGDIR/seed_N), environments, replay, random
streams, metrics and checkpoints; `mamba-rl eval` and `--resume` treat each one like a single run. Only the two
jitted calls are shared: the agent's `act_seeds` and `train_step_seeds` run all seeds' networks as one batched
computation. That pays where one seed leaves the hardware idle (a GPU, many cores); on 2 CPU cores the PRN update
is compute-bound and S seeds take about S times as long (docs/results.md).

Each seed draws exactly the random numbers it would draw alone (the same keys, replay samples and tasks), so it
follows its single-seed run up to the float rounding of batched against unbatched matmuls.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.config import Config
from mamba_rl.dreamer.agent import TrainState
from mamba_rl.evaluate import EvalResult
from mamba_rl.runs import dreamer
from mamba_rl.runs.display import Display
from mamba_rl.runs.dreamer import DreamerLearner
from mamba_rl.runs.learner import Rows


def stack_seeds(trees: list) -> Any:
    """Per-seed pytrees of equal structure -> one pytree whose leaves gain a leading seed axis [S, ...]."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def seed_row(tree: Any, i: int) -> Any:
    """Seed i's part of a pytree stacked by `stack_seeds`."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


class SeedMember:
    """Seed i as the loop's member: its learner, with the stacked state's row i handed over whenever it is read."""

    def __init__(self, seeds: SeedsLearner, i: int):
        self.seeds, self.i = seeds, i
        self.learner = seeds.learners[i]

    env_steps = property(lambda self: self.learner.env_steps)
    updates = property(lambda self: self.learner.updates)
    finished = property(lambda self: self.learner.finished)
    can_evaluate = property(lambda self: self.learner.can_evaluate)
    recent_return = property(lambda self: self.learner.recent_return)

    def sync(self) -> None:
        """Seed i's learner gets its row of the stacked state."""
        if self.seeds.state is not None:
            self.learner.state = seed_row(self.seeds.state, self.i)

    def evaluate(self, check_stop: Callable | None = None) -> EvalResult:
        self.sync()
        return self.learner.evaluate(check_stop)

    def state_template(self) -> Any:
        return self.learner.state_template()

    def saved_state(self, name: str):
        self.sync()
        return self.learner.saved_state(name)

    def saved(self, name: str) -> None:
        self.learner.saved(name)

    def restore(self, state: Any, meta: dict, extras: dict | None) -> list[str]:
        return self.learner.restore(state, meta, extras)


class SeedsLearner:
    """The seeds' `DreamerLearner`s side by side; their agent states stacked into one [S, ...] state."""

    evaluates_at_start = False

    def __init__(self, configs: list[Config], run_dirs: list[Path], resumings: list[bool]):
        """configs: one per seed, equal apart from `seed`; run_dirs: one per seed."""
        self.learners: list[DreamerLearner] = []
        try:
            for i, (config, run_dir, resuming) in enumerate(zip(configs, run_dirs, resumings)):
                self.learners.append(DreamerLearner(config, run_dir, resuming))
                self.learners[-1].member_index = i
        except BaseException:
            self.close()
            raise
        # The seeds' agents differ only in the initial parameters (already in each learner's state): one agent, so
        # that each jitted function (the evaluations' `act` too) compiles once.
        self.agent = self.learners[0].agent
        for learner in self.learners:
            learner.agent = self.agent
        self.state: TrainState | None = None  # every leaf [S, ...], stacked at `start` (after any restore)
        self._compiled: set = set()
        self.members = [SeedMember(self, i) for i in range(len(self.learners))]

    # ----- what the display reads -----
    @property
    def planned_steps(self) -> int:
        return self.learners[0].planned_steps

    @property
    def env_steps(self) -> int:
        return min(learner.env_steps for learner in self.learners)

    @property
    def updates(self) -> int:
        return min(learner.updates for learner in self.learners)

    @property
    def recent_return(self) -> float | None:
        """The seeds' mean recent training meta-episode return."""
        returns = [learner.recent_return for learner in self.learners if learner.recent_return is not None]
        return float(np.mean(returns)) if returns else None

    # ----- training -----
    def start(self, display: Display, check_stop: Callable[[], None]) -> None:
        self.display, self.check_stop = display, check_stop
        for learner in self.learners:
            learner.start(display, check_stop)
        self.state = stack_seeds([learner.state for learner in self.learners])

    def catch_up(self) -> Rows:
        live = [i for i, learner in enumerate(self.learners) if not learner.finished]
        self._train_owed()
        return [row for i in live for row in self.learners[i].log_if_due()]

    def advance(self, until: list[int]) -> Rows:
        """Lockstep steps of the live seeds, each followed by the updates it makes due, until a live seed reaches
        its until[i], a metrics row is due, or all have finished."""
        while True:
            live = [i for i, learner in enumerate(self.learners) if not learner.finished]
            self._collect(live)
            self.check_stop()
            self._train_owed()
            rows = [row for i in live for row in self.learners[i].log_if_due()]
            self.display.refresh()
            if all(learner.finished for learner in self.learners):
                for member in self.members:  # each seed's learner holds its final state, as a single run's does
                    member.sync()
                return rows
            if rows or any(self.learners[i].env_steps >= until[i] for i in live):
                return rows

    def _collect(self, live: list[int]) -> None:
        """One env step of every live seed; the prefilled ones act through one batched call."""
        learners = self.learners
        placeholder = jax.random.PRNGKey(0)  # the key of a seed that sits out; its output is discarded
        acting = [i for i in live if learners[i].prefilled]
        if acting:
            keys = jnp.stack([learners[i].next_key() if i in acting else placeholder for i in range(len(learners))])
            obs = jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.stack(xs)), *[s.obs for s in learners])
            actions, carry = self.agent.act_seeds(self.state.world_model, self.state.actor,
                                                  stack_seeds([s.carry for s in learners]), obs,
                                                  jnp.asarray(np.stack([s.is_first for s in learners])), keys)
            actions = np.asarray(actions)  # [S, N, A]
        for i in live:
            learner = learners[i]
            if i in acting:
                learner.carry = seed_row(carry, i)
                learner.collect(actions[i])
            else:
                learner.collect(learner.policy_actions())  # still in the prefill: random actions

    def _train_owed(self) -> None:
        """Batched updates until no seed owes one; a seed that owes none sits the call out unchanged. Seeds whose
        batches differ in length (a world-model horizon schedule at different env steps) take turns."""
        learners = self.learners
        placeholder = jax.random.PRNGKey(0)  # the key of a seed that sits out; its state is kept as it was
        while owing := [i for i, s in enumerate(learners) if s.updates_owed() > 0]:
            length = learners[owing[0]].batch_length()
            group = [i for i in owing if learners[i].batch_length() == length]
            batches = {i: learners[i].sample_batch() for i in group}
            filler = batches[group[0]]
            batch = stack_seeds([batches.get(i, filler) for i in range(len(learners))])
            keys = jnp.stack([learners[i].next_key() if i in batches else placeholder for i in range(len(learners))])
            active = jnp.asarray([i in batches for i in range(len(learners))])
            dreamer.compile_ahead(self.agent.train_step_seeds, (self.state, batch, keys, active), self._compiled,
                                  self.display)
            self.display.status(learners[owing[0]].update_phase())
            self.state, metrics = self.agent.train_step_seeds(self.state, batch, keys, active)
            metrics = jax.device_get(metrics)  # each [S]
            for i in group:
                learners[i].record_update({k: v[i] for k, v in metrics.items()})
            self.display.refresh()
            self.check_stop()

    def close(self) -> None:
        for learner in self.learners:
            learner.close()


__all__ = ["SeedMember", "SeedsLearner", "seed_row", "stack_seeds"]
