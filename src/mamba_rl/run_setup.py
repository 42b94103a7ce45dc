"""What train, evaluate and bench share to set a run up: its config read back, its env and its agent built."""

from __future__ import annotations

import json
from pathlib import Path

from mamba_rl.config import Config, ConfigError, config_from_dict
from mamba_rl.dreamer.agent import DreamerAgent
from mamba_rl.envs.registry import make_vector
from mamba_rl.envs.vector import VectorMetaEnv


def make_env(config: Config, num_envs: int, seed: int) -> VectorMetaEnv:
    """`num_envs` meta-episode envs of the run's env, with its observation extras and env_kwargs."""
    return make_vector(config.env_id, num_envs, seed, reward_in_obs=config.reward_in_obs,
                       time_in_obs=config.time_in_obs, **config.env_kwargs)


def read_run_config(run_dir: str | Path) -> Config:
    """The config a run directory was trained with (its config.json); clear errors for a missing or damaged one."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        below = runs_below(run_dir)
        if below:  # a sweep, or a --seeds run's LOGDIR: name the runs in it
            shown = ", ".join(f"{run.relative_to(run_dir)}/" for run in below[:6]) + (", ..." if len(below) > 6 else "")
            sweeps = [d for d in (Path(run_dir), *Path(run_dir).parents) if (d / "sweep_plan.json").is_file()]
            whole = f"; score the whole sweep with `mamba-rl evaluate-sweep {sweeps[0]}`" if sweeps else ""
            raise FileNotFoundError(f"{run_dir} is not a run directory but holds {len(below)} "
                                    f"run{'s' * (len(below) > 1)} ({shown}): give one of them (e.g. {below[0]})"
                                    f"{whole}")
        raise FileNotFoundError(f"{run_dir} is not a mamba-rl run directory (no config.json); pass the --logdir "
                                f"of a `mamba-rl train` run")
    try:
        return config_from_dict(json.loads(path.read_text()))
    except (ValueError, TypeError, RecursionError) as error:  # not JSON, nested absurdly deep, or not a config
        raise ConfigError(f"{path} is damaged or not a mamba-rl config ({error}); restore it, or start the run "
                          f"anew in another --logdir") from None


def runs_below(directory: str | Path, depth: int = 4) -> list[Path]:
    """The run directories (those with a config.json) under `directory`, up to `depth` levels down, sorted."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    return sorted(path.parent for level in range(1, depth + 1)
                  for path in directory.glob("/".join(["*"] * level) + "/config.json"))


def build_agent(config: Config, env: VectorMetaEnv | None = None) -> DreamerAgent:
    """The run's agent, shaped by `env` (or by a one-env probe of the run's env, closed again)."""
    probe = env if env is not None else make_env(config, 1, 0)
    try:
        return DreamerAgent(config, probe.obs_dim, probe.action_dim, probe.discrete, probe.image_shape)
    finally:
        if env is None:
            probe.close()


__all__ = ["build_agent", "make_env", "read_run_config"]
