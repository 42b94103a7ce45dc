"""A model-free baseline's learner (RL2, VariBAD, VariBAD-Local, HyperX), driven by `mamba_rl.runs.loop.RunLoop`.

Iterations run in compiled chunks of a fixed length (one compile; fewer iterations when evaluations are due more
often); the loop evaluates on the fixed held-out tasks after each chunk that crosses a multiple of eval_every
(and at step 0 and at the end), and saves `latest` at every evaluation and after each chunk that crosses a
multiple of checkpoint_every. A checkpoint holds the whole agent state (parameters, optimiser states, the rollout's
envs and hidden states, reward normaliser, VAE buffer, RNG key), so a resumed run continues exactly where its
checkpoint was (the iterations after it are redone). On the host path (an env without a functional form,
`host_path.py`) the metadata also holds the training envs' `rng_state`: a resumed run draws new tasks where the
saved stream stood.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mamba_rl.baselines.run import baseline_evaluator, baseline_iterations, build_baseline
from mamba_rl.config import Config
from mamba_rl.runs.learner import Diverged, Rows

CHUNK_ITERATIONS = 10  # iterations per compiled call at most (fewer when evaluations are due more often)


def _crossed(before: int, after: int, period: int) -> bool:
    """Whether (before, after] holds a multiple of period."""
    return after // period > before // period


def run_learner(config: Config, run_dir: Path, resuming: bool) -> BaselineLearner:
    """The learner of a run directory's baseline run (the registry's `learner`)."""
    agent = build_baseline(config)  # a bad hyperparameter fails here, before anything is written
    per_eval = max(1, config.eval_every // agent.steps_per_iteration)
    # the host path has nothing to compile ahead: one iteration per chunk answers Ctrl-C and logs sooner
    chunk = min(CHUNK_ITERATIONS, per_eval) if agent.functional else 1
    return BaselineLearner(agent, baseline_iterations(config, agent), baseline_evaluator(config, agent,
                                                                                         config.eval_tasks),
                           config.steps, config.seed, config.log_every, chunk)


class BaselineLearner:
    """One baseline run's agent, its compiled iterations and its held-out evaluator; its own single member.
    `run_learner` builds it for a run directory's config, `baselines.train_agent` for an agent instance."""

    evaluates_at_start = True  # the untrained policy's score is the curve's first point, as in the originals

    def __init__(self, agent: Any, iterations: Any, evaluator: Any, steps: int, seed: int, log_every: int,
                 chunk: int):
        """iterations: what runs `train_iterations(state, num_iterations)` (the agent, or the host path's envs);
        evaluator(params) -> EvalResult; chunk: iterations per compiled call at most."""
        self.agent, self.loop, self.evaluator = agent, iterations, evaluator
        self.steps, self.seed, self.log_every, self.chunk = steps, seed, log_every, chunk
        self.state = self.agent.init(jax.random.PRNGKey(seed))
        self.iterations = 0
        self.recent_return: float | None = None  # the last chunk's training meta-episode return
        self._pending: list[dict[str, float]] = []  # iteration rows not yet logged (log_every)
        self._compiled = not self.agent.functional
        self.members = [self]

    # ----- what the loop reads -----
    @property
    def env_steps(self) -> int:
        return self.iterations * self.agent.steps_per_iteration

    @property
    def updates(self) -> int:
        return self.iterations

    @property
    def target_iterations(self) -> int:
        return max(1, math.ceil(self.steps / self.agent.steps_per_iteration))

    @property
    def planned_steps(self) -> int:
        """The env steps the run ends at: whole iterations, the first at or past the step budget."""
        return self.target_iterations * self.agent.steps_per_iteration

    @property
    def finished(self) -> bool:
        return self.iterations >= self.target_iterations

    can_evaluate = True

    def evaluate(self, check_stop=None):
        return self.evaluator(self.state.params)

    # ----- checkpoints -----
    def state_template(self) -> Any:
        return self.agent.init(jax.random.PRNGKey(self.seed))

    def saved_state(self, name: str) -> tuple[Any, dict[str, Any], None]:
        meta = {"iterations": self.iterations, "pending_rows": self._pending}
        if not self.agent.functional:  # between iterations: no meta-episode is under way
            meta["env_rng"] = self.loop.env.rng_state()
        return self.state, meta, None

    def saved(self, name: str) -> None:
        pass

    def restore(self, state: Any, meta: dict[str, Any], extras: Any) -> list[str]:
        self.state = state
        if not self.agent.functional and meta.get("env_rng") is not None:
            self.loop.env.set_rng_state(meta["env_rng"])  # new tasks where the saved stream stood
        self.iterations = int(meta["iterations"])
        # the rows of the iterations since the last log line still enter its mean
        self._pending = list(meta.get("pending_rows", []))
        return []

    # ----- training -----
    def start(self, display, check_stop) -> None:
        self.display, self.check_stop = display, check_stop
        if self.planned_steps != self.steps:
            count = self.target_iterations
            display.message(f"--steps {self.steps:,} = {count:,} iteration{'s' * (count > 1)} of "
                            f"{self.agent.steps_per_iteration:,} env steps: runs {self.planned_steps:,}")

    def catch_up(self) -> Rows:
        return []

    def advance(self, until: list[int]) -> Rows:
        """One compiled chunk of iterations (whole iterations: `until` is not a stop inside one)."""
        self.check_stop()
        count = min(self.chunk, self.target_iterations - self.iterations)
        if not self._compiled:
            self.display.compiling(first=True, what="the training loop")
        else:
            self.display.status("training")
        start = time.perf_counter()
        self.state, metrics = self.loop.train_iterations(self.state, num_iterations=count)
        metrics = jax.device_get(metrics)  # each [count]
        self._compiled = True
        self.iterations += count
        rows = self._rows(metrics, count, time.perf_counter() - start)
        if "episode_return" in metrics:
            self.recent_return = float(np.mean(metrics["episode_return"]))
        self.display.refresh()
        return rows

    def _rows(self, metrics: dict[str, np.ndarray], count: int, seconds: float) -> Rows:
        """The chunk's iterations as metrics rows: one whenever a multiple of log_every is crossed, the mean of the
        iterations since the last one (every iteration when an iteration is longer than log_every)."""
        bad = sorted(k for k, v in metrics.items() if not np.isfinite(np.asarray(v)).all())
        if bad:  # raised before this chunk's state is evaluated or saved
            raise Diverged(f"non-finite {', '.join(bad)} in iterations {self.iterations - count + 1}.."
                           f"{self.iterations}", "try a lower learning rate (baseline.lr)")
        per, rows = self.agent.steps_per_iteration, []
        for i in range(count):
            iteration = self.iterations - count + i + 1
            self._pending.append({f"train/{k}": float(np.asarray(v)[i]) for k, v in metrics.items()})
            if _crossed((iteration - 1) * per, iteration * per, self.log_every) or \
                    iteration == self.target_iterations:
                row = {k: float(np.mean([r[k] for r in self._pending])) for k in self._pending[0]}
                row.update({"train/updates": iteration, "train/steps_per_second": count * per / max(seconds, 1e-9)})
                rows.append((0, iteration * per, row))
                self._pending.clear()
        return rows

    def close(self) -> None:
        self.evaluator.close()
        if self.loop is not self.agent:
            self.loop.close()
