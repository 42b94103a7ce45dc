"""A trained run directory loaded: its checkpoint as a policy, whichever agent trained it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mamba_rl.run_setup import read_run_config
from mamba_rl.runs.agents import agent_of


def load_policy(run_dir: str | Path, checkpoint: str = "best", seed: int = 0) -> Any:
    """Load a run directory into a policy (`evaluate.Policy` for MAMBA / Dreamer, `BaselinePolicy` for a
    baseline; deterministic actions), as `evaluate.evaluate_policy` and the pictures take it."""
    return load_checkpoint(run_dir, checkpoint, seed)[0]


def load_checkpoint(run_dir: str | Path, checkpoint: str = "best", seed: int = 0) -> tuple[Any, dict[str, Any]]:
    """`load_policy`, also returning the metadata saved with the checkpoint (`env_steps`, `updates`, ...)."""
    if checkpoint not in ("best", "latest"):
        raise ValueError(f"checkpoint must be 'best' or 'latest', got {checkpoint!r}")
    config = read_run_config(run_dir)
    return agent_of(config.agent).load_checkpoint(config, run_dir, checkpoint, seed)


__all__ = ["load_checkpoint", "load_policy"]
