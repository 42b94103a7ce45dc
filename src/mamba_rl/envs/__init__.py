"""Meta-RL task families, the meta-episode wrapper and the environment registry."""

from mamba_rl.envs.core import FunctionalEnv, GymnasiumFace, MetaEnv, check_meta_env
from mamba_rl.envs.meta import MetaEpisode, MetaEpisodeFn, MetaState
from mamba_rl.envs.point_robot import PointRobotNavigation, prn_reference_policy, prn_reference_policy_init
from mamba_rl.envs.registry import list_envs, make_functional, make_vector
from mamba_rl.envs.vector import FunctionalVectorEnv, GymnasiumVectorEnv, StepBatch, VectorMetaEnv

__all__ = [
    "FunctionalEnv",
    "FunctionalVectorEnv",
    "GymnasiumFace",
    "GymnasiumVectorEnv",
    "MetaEnv",
    "MetaEpisode",
    "MetaEpisodeFn",
    "MetaState",
    "PointRobotNavigation",
    "StepBatch",
    "VectorMetaEnv",
    "check_meta_env",
    "list_envs",
    "make_functional",
    "make_vector",
    "prn_reference_policy",
    "prn_reference_policy_init",
]
