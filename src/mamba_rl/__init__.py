"""mamba-rl: model-based meta-reinforcement learning (MAMBA) in JAX.

Python API:
    make_config(preset, env_id, overrides) -> Config
    train(config, run_dir, resume=False, progress=True) -> final evaluation summary
    load_policy(run_dir, checkpoint="best") -> Policy (with .act(obs, is_first))
    evaluate_policy(policy, episodes=1000, seed=...) -> EvalResult (.returns, .sub_returns, .summary())

The names are imported on first use (PEP 562), so that `import mamba_rl` (and `mamba-rl --help`) does not load JAX.
Where Gymnasium is imported already, `import mamba_rl` registers the environments' Gymnasium ids (`mamba_rl/PRN-v0`,
...), so that `import gymnasium as gym, mamba_rl; gym.make("mamba_rl/PRN-v0")` and
`gym.make("mamba_rl:mamba_rl/PRN-v0")` work; otherwise `import mamba_rl.envs` registers them.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any

__version__ = "0.1.0"

_HOMES = {
    "Config": "mamba_rl.config", "ConfigError": "mamba_rl.config", "make_config": "mamba_rl.config",
    "EvalResult": "mamba_rl.evaluate", "Policy": "mamba_rl.evaluate", "evaluate_policy": "mamba_rl.evaluate",
    "load_policy": "mamba_rl.load",
    "RunLoop": "mamba_rl.runs.loop", "TrainingDiverged": "mamba_rl.runs.learner", "train": "mamba_rl.runs.loop",
}

__all__ = ["Config", "ConfigError", "make_config", "train", "RunLoop", "TrainingDiverged", "load_policy",
           "evaluate_policy", "Policy", "EvalResult"]


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module 'mamba_rl' has no attribute {name!r}")
    value = getattr(importlib.import_module(_HOMES[name]), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(list(globals()) + list(_HOMES))


if "gymnasium" in sys.modules:  # a Gymnasium user (gym.make("mamba_rl:...") imports this module): the ids, now
    importlib.import_module("mamba_rl.envs")
