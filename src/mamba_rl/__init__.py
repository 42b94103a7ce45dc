"""mamba-rl: model-based meta-reinforcement learning (MAMBA) in JAX.

Python API:
    make_config(preset, env_id, overrides) -> Config
    train(config, run_dir, resume=False, progress=True) -> final evaluation summary
    load_policy(run_dir, checkpoint="best") -> Policy (with .act(obs, is_first))
    evaluate_policy(policy, episodes=1000, seed=...) -> EvalResult (.returns, .sub_returns, .summary())
"""

__version__ = "0.1.0"

from mamba_rl.config import Config, ConfigError, make_config  # noqa: E402
from mamba_rl.evaluate import EvalResult, Policy, evaluate_policy, load_policy  # noqa: E402
from mamba_rl.train import Trainer, TrainingDiverged, train  # noqa: E402

__all__ = ["Config", "ConfigError", "make_config", "train", "Trainer", "TrainingDiverged", "load_policy",
           "evaluate_policy", "Policy", "EvalResult"]
