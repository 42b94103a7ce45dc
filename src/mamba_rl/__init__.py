"""mamba-rl: model-based meta-reinforcement learning (MAMBA) in JAX.

Python API:
    make_config(preset, env_id, overrides) -> Config
    train(config, run_dir, resume=False, progress=True) -> final evaluation summary
    load_policy(run_dir, checkpoint="best") -> Policy (with .act(obs, is_first))
    evaluate_policy(policy, episodes=1000, seed=...) -> EvalResult (.returns, .sub_returns, .summary())

The names are imported on first use (PEP 562), so that `import mamba_rl` (and `mamba-rl --help`) does not load JAX.
`import mamba_rl` registers the environments' Gymnasium ids (`mamba_rl/PRN-v0`, ...) at once where Gymnasium is
imported already, else as soon as it is: `import mamba_rl, gymnasium as gym; gym.make("mamba_rl/PRN-v0")`, the
other order, `gym.register_envs(mamba_rl)` and `gym.make("mamba_rl:mamba_rl/PRN-v0")` all work.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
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


class _RegisterWithGymnasium(importlib.abc.MetaPathFinder):
    """Registers the environments' ids right after Gymnasium is first imported, where `import mamba_rl` came first:
    until then nothing is loaded (the ids' module imports JAX, 1.5 s that a CLI or a JAX-free user would pay)."""

    def find_spec(self, name: str, path: Any = None, target: Any = None) -> Any:
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)  # once; the spec comes from the finders after this one
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        execute = spec.loader.exec_module  # this spec's own loader instance

        def exec_module(module: Any) -> None:
            execute(module)
            importlib.import_module("mamba_rl.envs")  # Gymnasium is whole now: its `register` takes the ids

        spec.loader.exec_module = exec_module
        return spec


if "gymnasium" in sys.modules:  # a Gymnasium user (gym.make("mamba_rl:...") imports this module): the ids, now
    importlib.import_module("mamba_rl.envs")
elif not any(isinstance(finder, _RegisterWithGymnasium) for finder in sys.meta_path):
    sys.meta_path.insert(0, _RegisterWithGymnasium())
