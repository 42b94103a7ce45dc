"""Meta-RL task families, the meta-episode wrapper and the environment registry.

The shared machinery is here (``core``, ``meta``, ``vector``, ``registry``, ``observations``, ``scripted``,
``family``); each task family lives in its own folder under ``families/`` (env, scripted policy, pictures and the
``spec.py`` record that the registry, the run config and the pictures read), e.g.
``from mamba_rl.envs.families.prn.env import PointRobotNavigation``.
"""

from mamba_rl.envs.core import FunctionalEnv, GymnasiumAdapter, MetaEnv, check_meta_env
from mamba_rl.envs.families import family_specs
from mamba_rl.envs.family import EnvId, FamilySpec, ScriptedPicture
from mamba_rl.envs.meta import MetaEpisode, MetaEpisodeFn, MetaState
from mamba_rl.envs.registry import family_of, list_envs, make_functional, make_vector
from mamba_rl.envs.vector import FunctionalVectorEnv, GymnasiumVectorEnv, StepBatch, VectorMetaEnv

__all__ = [
    "EnvId",
    "FamilySpec",
    "FunctionalEnv",
    "FunctionalVectorEnv",
    "GymnasiumAdapter",
    "GymnasiumVectorEnv",
    "MetaEnv",
    "MetaEpisode",
    "MetaEpisodeFn",
    "MetaState",
    "ScriptedPicture",
    "StepBatch",
    "VectorMetaEnv",
    "check_meta_env",
    "family_of",
    "family_specs",
    "list_envs",
    "make_functional",
    "make_vector",
]
