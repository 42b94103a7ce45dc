"""The one place that tells agents apart: `config.agent` -> its learner, its seeds-together learner, its checkpoint
loader (for `eval`, the pictures and `load_policy`), its cost measurement (for a sweep's plan) and its own
hyperparameters. Each entry names its functions as "module:name", imported on first use, so that reading the
registry loads neither JAX nor an agent's code."""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from mamba_rl.config import FIELDS, Config, ConfigError


@dataclass(frozen=True)
class Agent:
    name: str
    learner: str  # Learner(config, run_dir, resuming): one run (runs/learner.py says what it provides)
    checkpoint_loader: str  # load(config, run_dir, checkpoint, seed) -> (policy, checkpoint metadata)
    timing: str  # measure(config) -> the fields of `sweep.Timing` for this agent's runs
    seeds_learner: str | None = None  # Learner(configs, run_dirs, resumings): seeds trained together in lockstep
    hyperparameters: str | None = None  # describe(config) -> text: the agent's own hyperparameters (`baseline.*`)
    reads_baseline: bool = False  # whether `config.baseline` sets this agent's hyperparameters
    reads_only: tuple[str, ...] | None = None  # the config fields this agent reads (None: all of them)
    world_model: bool = False  # whether its policy carries a world model (the Rooms belief picture reads one)

    @staticmethod
    def resolve(spec: str) -> Any:
        module, name = spec.split(":")
        return getattr(importlib.import_module(module), name)

    def check_fields(self, config: Config, given: Iterable[str] = ()) -> None:
        """ConfigError where the config sets fields this agent does not read: `baseline.*` for an agent without
        them, or one of the `given` field names (what the user set, as --set / --config give them) outside
        `reads_only`."""
        if config.baseline and not self.reads_baseline:
            raise ConfigError(f"baseline.* sets a model-free baseline's hyperparameters, but agent={self.name} "
                              f"(preset {config.preset!r}); use --preset rl2, varibad, varibad-local or hyperx")
        if self.reads_only is None:
            return
        for name in given:
            field = name.split(".")[0]
            if field in FIELDS and field not in self.reads_only:
                raise ConfigError(
                    f"{field} is not read by agent={self.name} (preset {config.preset!r}): it reads the run fields "
                    f"({', '.join(self.reads_only)}) and its own hyperparameters as baseline.NAME=VALUE "
                    f"(`mamba-rl train --preset {config.preset} --help-config` lists them)")

    def build_learner(self, configs: list[Config], run_dirs: list[Path], resumings: list[bool]) -> Any:
        """The learner of these runs: one run's, or (several) the seeds-together learner's."""
        for config in configs:
            self.check_fields(config)
        if len(configs) == 1:
            return self.resolve(self.learner)(configs[0], run_dirs[0], resumings[0])
        if self.seeds_learner is None:
            raise ValueError(f"agent={self.name} trains one seed at a time: open each seed's run on its own")
        return self.resolve(self.seeds_learner)(configs, run_dirs, resumings)

    def load_checkpoint(self, config: Config, run_dir: str | Path, checkpoint: str, seed: int = 0) -> tuple[Any, dict]:
        return self.resolve(self.checkpoint_loader)(config, run_dir, checkpoint, seed)

    def measure_timing(self, config: Config) -> dict[str, Any]:
        return self.resolve(self.timing)(config)

    def describe_hyperparameters(self, config: Config) -> str | None:
        return None if self.hyperparameters is None else self.resolve(self.hyperparameters)(config)


# What a model-free baseline reads of a Config: the run (env, seed, budget, evaluation, checkpoints, logging), and
# its own hyperparameters in `baseline`.
RUN_FIELDS = ("agent", "preset", "env_id", "env_kwargs", "seed", "steps", "max_hours", "eval_every", "eval_tasks",
              "checkpoint_every", "log_every", "tensorboard", "wandb", "baseline")

_BASELINE = dict(learner="mamba_rl.baselines.learner:run_learner",
                 checkpoint_loader="mamba_rl.baselines.run:load_baseline_checkpoint",
                 timing="mamba_rl.baselines.run:measure_iteration",
                 hyperparameters="mamba_rl.baselines.run:describe_baseline", reads_baseline=True,
                 reads_only=RUN_FIELDS)

AGENTS: dict[str, Agent] = {
    "dreamer": Agent("dreamer", learner="mamba_rl.runs.dreamer:DreamerLearner",
                     checkpoint_loader="mamba_rl.runs.dreamer:load_checkpoint", timing="mamba_rl.bench:sweep_timing",
                     seeds_learner="mamba_rl.runs.seeds:SeedsLearner", world_model=True),
    **{name: Agent(name, **_BASELINE) for name in ("rl2", "varibad", "hyperx")},
}


def agent_of(name: str) -> Agent:
    """The registry entry of `config.agent`; ConfigError naming the known agents for another name."""
    if name not in AGENTS:
        raise ConfigError(f"agent={name!r} is not known; choose one of: {', '.join(AGENTS)}")
    return AGENTS[name]


__all__ = ["AGENTS", "Agent", "agent_of"]
