"""Meta-RL task families, the meta-episode wrapper and the environment registry."""

from mamba_rl.envs.core import FunctionalEnv, GymnasiumAdapter, MetaEnv, check_meta_env
from mamba_rl.envs.escape_room import EscapeRoom, escape_room_reference_policy, escape_room_reference_policy_init
from mamba_rl.envs.meta import MetaEpisode, MetaEpisodeFn, MetaState
from mamba_rl.envs.humanoid_dir import HumanoidDir
from mamba_rl.envs.humanoid_policy import HumanoidReferencePolicy
from mamba_rl.envs.panda_policy import PandaReferencePolicy
from mamba_rl.envs.panda_reacher import PandaReacher
from mamba_rl.envs.point_robot import PointRobotNavigation, prn_reference_policy, prn_reference_policy_init
from mamba_rl.envs.point_robot_wind import PointRobotWind, prn_wind_reference_policy, prn_wind_reference_policy_init
from mamba_rl.envs.reacher import ReacherN
from mamba_rl.envs.reacher_policy import ReacherReferencePolicy
from mamba_rl.envs.registry import list_envs, make_functional, make_vector
from mamba_rl.envs.rooms import Rooms, rooms_reference_policy, rooms_reference_policy_init
from mamba_rl.envs.vector import FunctionalVectorEnv, GymnasiumVectorEnv, StepBatch, VectorMetaEnv
from mamba_rl.envs.visual_reacher import VisualReacher

__all__ = [
    "EscapeRoom",
    "FunctionalEnv",
    "FunctionalVectorEnv",
    "GymnasiumAdapter",
    "GymnasiumVectorEnv",
    "HumanoidDir",
    "HumanoidReferencePolicy",
    "MetaEnv",
    "MetaEpisode",
    "MetaEpisodeFn",
    "MetaState",
    "PandaReacher",
    "PandaReferencePolicy",
    "PointRobotNavigation",
    "PointRobotWind",
    "ReacherN",
    "ReacherReferencePolicy",
    "Rooms",
    "StepBatch",
    "VectorMetaEnv",
    "VisualReacher",
    "check_meta_env",
    "escape_room_reference_policy",
    "escape_room_reference_policy_init",
    "list_envs",
    "make_functional",
    "make_vector",
    "prn_reference_policy",
    "prn_reference_policy_init",
    "prn_wind_reference_policy",
    "prn_wind_reference_policy_init",
    "rooms_reference_policy",
    "rooms_reference_policy_init",
]
