"""Several seeds of one config trained in one process, in lockstep: one vmapped update and one vmapped act.

Each seed is an ordinary `Trainer` with its own run directory (LOGDIR/seed_N), environments, replay, random
streams, metrics and checkpoints; `mamba-rl eval` and `--resume` treat each one like a single run. Only the
two jitted calls are shared: the agent's `act_seeds` and `train_step_seeds` run all seeds' networks as one
batched computation. That pays where one seed leaves the hardware idle (a GPU, many cores); on 2 CPU cores the
PRN update is compute-bound and S seeds take about S times as long (`benchmarks/README.md`).

Each seed draws exactly the random numbers it would draw alone (the same keys, replay samples and tasks), so it
follows its single-seed run up to the float rounding of batched against unbatched matmuls.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.config import Config
from mamba_rl.dreamer.agent import TrainState
from mamba_rl.run_setup import read_run_config
from mamba_rl.train import StopSignals, Trainer, _Display, _StopRequested, compile_ahead, open_trainer, train

def seed_run_dirs(logdir: str | Path, seeds: list[int]) -> list[Path]:
    """The run directory of each seed: LOGDIR/seed_N."""
    return [Path(logdir) / f"seed_{seed}" for seed in seeds]


def stack_seeds(trees: list) -> Any:
    """Per-seed pytrees of equal structure -> one pytree whose leaves gain a leading seed axis [S, ...]."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def _row(tree: Any, i: int) -> Any:
    return jax.tree_util.tree_map(lambda x: x[i], tree)


class MultiSeedTrainer:
    """Trains the seeds' `Trainer`s side by side; `train()` returns each seed's final evaluation summary."""

    def __init__(self, configs: list[Config | int | None], run_dirs: list[str | Path], resume: bool = False,
                 progress: bool = True):
        """configs: one per seed, equal apart from `seed` (with resume=True: None or a new step budget, as for
        `Trainer`); run_dirs: one per seed."""
        if len(configs) != len(run_dirs) or not configs:
            raise ValueError(f"one config per run directory: got {len(configs)} configs for {len(run_dirs)} dirs")
        self.progress = progress
        self.trainers: list[Trainer] = []
        try:
            for config, run_dir in zip(configs, run_dirs):
                self.trainers.append(open_trainer(config, run_dir, resume=resume, progress=False))
            _check_same_config([t.config for t in self.trainers])
        except BaseException:
            self.close()
            raise
        # The seeds' agents differ only in the initial parameters (already in each trainer's state): one agent,
        # so that each jitted function (the evaluations' `act` too) compiles once.
        self.agent = self.trainers[0].agent
        self._stop = StopSignals()  # one for all seeds: a signal stops them together, each saving `latest`
        for trainer in self.trainers:
            trainer.agent, trainer._stop = self.agent, self._stop
        self.state: TrainState = stack_seeds([t.state for t in self.trainers])  # every leaf [S, ...]
        self._compiled: set = set()

    # ----- what the progress display reads -----
    @property
    def config(self) -> Config:
        return self.trainers[0].config

    @property
    def env_steps(self) -> int:
        return min(t.env_steps for t in self.trainers)

    @property
    def updates(self) -> int:
        return min(t.updates for t in self.trainers)

    @property
    def recent_return(self) -> float | None:
        """The seeds' mean recent training meta-episode return (see `Trainer.recent_return`)."""
        returns = [t.recent_return for t in self.trainers if t.recent_return is not None]
        return float(np.mean(returns)) if returns else None

    @property
    def last_eval(self) -> float | None:
        evals = [t.last_eval for t in self.trainers if t.last_eval is not None]
        return float(np.mean(evals)) if evals else None

    # ----- the loop -----
    def train(self) -> list[dict[str, Any]]:
        for trainer in self.trainers:
            trainer.start_collection()
        display = _Display(self, self.progress)
        with self._stop, display:
            try:
                # updates and periodic jobs first, as in `Trainer.train` (a resumed seed finishes what was owed)
                live = [i for i, t in enumerate(self.trainers) if not t.finished]
                while live:
                    self._train_owed(display)
                    for i in live:
                        trainer = self.trainers[i]
                        if trainer.state_needed():
                            trainer.state = _row(self.state, i)
                        trainer.periodic_jobs(display)
                    if not (live := [i for i, t in enumerate(self.trainers) if not t.finished]):
                        break
                    self._collect(live)
                    self._stop.check()
                display.status("final evaluation")
                summaries = []
                for i, trainer in enumerate(self.trainers):
                    trainer.state = _row(self.state, i)
                    summaries.append(trainer.finish())
            except _StopRequested:
                display.status("saving")
                for i, trainer in enumerate(self.trainers):
                    trainer.state = _row(self.state, i)
                    trainer.save("latest")
                raise self._stop.interrupted(self.env_steps) from None
        return summaries

    def _collect(self, live: list[int]) -> None:
        """One env step of every live seed; the prefilled ones act through one batched call."""
        trainers = self.trainers
        placeholder = jax.random.PRNGKey(0)  # the key of a seed that sits out; its output is discarded
        acting = [i for i in live if trainers[i].prefilled]
        if acting:
            keys = jnp.stack([trainers[i]._next_key() if i in acting else placeholder
                              for i in range(len(trainers))])
            obs = jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.stack(xs)), *[t.obs for t in trainers])
            actions, carry = self.agent.act_seeds(self.state.world_model, self.state.actor,
                                                  stack_seeds([t.carry for t in trainers]), obs,
                                                  jnp.asarray(np.stack([t.is_first for t in trainers])), keys)
            actions = np.asarray(actions)  # [S, N, A]
        for i in live:
            trainer = trainers[i]
            if i in acting:
                trainer.carry = _row(carry, i)
                trainer.collect(actions[i])
            else:
                trainer.collect(trainer.policy_actions())  # still in the prefill: random actions

    def _train_owed(self, display: _Display) -> None:
        """Batched updates until no seed owes one; a seed that owes none sits the call out unchanged. Seeds whose
        batches differ in length (a world-model horizon schedule at different env steps) take turns."""
        trainers = self.trainers
        placeholder = jax.random.PRNGKey(0)  # the key of a seed that sits out; its state is kept as it was
        while owing := [i for i, t in enumerate(trainers) if t.updates_owed() > 0]:
            length = trainers[owing[0]].batch_length()
            group = [i for i in owing if trainers[i].batch_length() == length]
            batches = {i: trainers[i]._sample_batch() for i in group}
            filler = batches[group[0]]
            batch = stack_seeds([batches.get(i, filler) for i in range(len(trainers))])
            keys = jnp.stack([trainers[i]._next_key() if i in batches else placeholder
                              for i in range(len(trainers))])
            active = jnp.asarray([i in batches for i in range(len(trainers))])
            compile_ahead(self.agent.train_step_seeds, (self.state, batch, keys, active), self._compiled, display)
            display.status(trainers[owing[0]].update_phase())
            self.state, metrics = self.agent.train_step_seeds(self.state, batch, keys, active)
            metrics = jax.device_get(metrics)  # each [S]
            for i in group:
                trainers[i].record_update({k: v[i] for k, v in metrics.items()})
            display.refresh()
            self._stop.check()

    def close(self) -> None:
        for trainer in self.trainers:
            trainer.close()


def _check_same_config(configs: list[Config]) -> None:
    base = {k: v for k, v in configs[0].to_dict().items() if k != "seed"}
    for config in configs[1:]:
        other = {k: v for k, v in config.to_dict().items() if k != "seed"}
        if other != base:
            differing = sorted(k for k in base.keys() | other.keys() if base.get(k) != other.get(k))
            raise ValueError(f"seeds trained together must share their config apart from `seed`; seed {config.seed}"
                             f" differs from seed {configs[0].seed} in: {', '.join(differing)}")
    seeds = [c.seed for c in configs]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"each seed once: got {seeds}")


def train_seeds(config: Config | int | None, seeds: list[int], logdir: str | Path, resume: bool = False,
                progress: bool = True) -> list[dict[str, Any]]:
    """Train `config` once per seed into LOGDIR/seed_N, all in one process (or continue them with resume=True,
    where `config` is None or a new step budget); returns the final evaluation of each seed."""
    if resume:
        configs = [config] * len(seeds)
    else:
        configs = [dataclasses.replace(config, seed=seed) for seed in seeds]
    run_dirs = seed_run_dirs(logdir, seeds)
    agent = read_run_config(run_dirs[0]).agent if resume else config.agent
    if agent != "dreamer":  # a model-free baseline's iterations are batched over tasks already: one seed at a time
        return [train(c, run_dir, resume=resume, progress=progress) for c, run_dir in zip(configs, run_dirs)]
    trainer = MultiSeedTrainer(configs, seed_run_dirs(logdir, seeds), resume=resume, progress=progress)
    try:
        return trainer.train()
    finally:
        trainer.close()


__all__ = ["MultiSeedTrainer", "seed_run_dirs", "stack_seeds", "train_seeds"]
