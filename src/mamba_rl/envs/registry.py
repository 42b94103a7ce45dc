"""Environment ids -> constructors, and their registration with Gymnasium.

Every family of mamba-rl has a functional (pure JAX) constructor and a Gymnasium id (``mamba_rl/<Name>-v0``,
plus a short alias such as ``PRN``). ``make_vector`` takes the fast functional path when the id has one and
otherwise wraps ANY registered Gymnasium id whose env implements the ``MetaEnv`` protocol (``sample_task`` /
``set_task``), so user environments work with no change to the library.

Reacher-N (``mamba_rl/Reacher{N}-v0``, alias ``Reacher-N``) is a built-in Gymnasium-only family: it runs on
dm_control's MuJoCo physics, so it always takes the Gymnasium path and needs the ``mujoco`` extra. Its ids are
registered and listed without dm_control (constructing the env then names the install command).

For a plain Gymnasium user env, K and T come from the kwargs ``num_sub_episodes`` / ``sub_episode_length``
or, when absent, from the env's attributes of those names. Those two kwargs are also forwarded to the env's
constructor when it accepts them.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import os
import sys
import traceback
from typing import Any, Callable, NamedTuple

import gymnasium

from mamba_rl.envs import humanoid_dir as _humanoid  # the physics modules import no simulator
from mamba_rl.envs import panda_reacher as _panda
from mamba_rl.envs import visual_reacher as _visual_reacher
from mamba_rl.envs.core import FunctionalEnv, GymnasiumAdapter, action_space_of, observation_space_of
from mamba_rl.envs.escape_room import EscapeRoom
from mamba_rl.envs.meta import MetaEpisodeFn
from mamba_rl.envs.point_robot import PointRobotNavigation
from mamba_rl.envs.point_robot_wind import PointRobotWind
from mamba_rl.envs.reacher import (
    INSTALL_HINT,
    NUM_SUB_EPISODES,
    default_sub_episode_length,
    dm_control_available,
    reacher_action_space,
    reacher_observation_space,
)
from mamba_rl.envs.rooms import Rooms
from mamba_rl.envs.vector import FunctionalVectorEnv, GymnasiumVectorEnv, VectorMetaEnv

_EPISODE_KWARGS = ("sub_episode_length", "num_sub_episodes")


class EnvEntry(NamedTuple):
    gym_id: str
    alias: str
    make: Callable[..., FunctionalEnv]


_FUNCTIONAL: dict[str, EnvEntry] = {}  # Gymnasium id -> entry
_ALIASES: dict[str, str] = {}  # short alias -> Gymnasium id
_GYMNASIUM_ONLY: dict[str, dict[str, Any]] = {}  # built-in Gymnasium-only id -> its `mamba-rl envs` row


def register_functional(gym_id: str, alias: str, make: Callable[..., FunctionalEnv]) -> None:
    """Register a functional family under ``gym_id`` (also registered with Gymnasium) and ``alias``."""
    _FUNCTIONAL[gym_id] = EnvEntry(gym_id, alias, make)
    _ALIASES[alias] = gym_id
    if gym_id not in gymnasium.registry:
        gymnasium.register(id=gym_id, entry_point=_gymnasium_creator(make), disable_env_checker=True)


def register_gymnasium_only(gym_id: str, alias: str, entry_point: str, row: dict[str, Any], **kwargs: Any) -> None:
    """Register a built-in family that has no functional form (``row``: what ``list_envs`` shows for it)."""
    _GYMNASIUM_ONLY[gym_id] = {"id": gym_id, "alias": alias, **row}
    _ALIASES[alias] = gym_id
    if gym_id not in gymnasium.registry:
        gymnasium.register(id=gym_id, entry_point=entry_point, kwargs=kwargs, disable_env_checker=True)


def _gymnasium_creator(make: Callable[..., FunctionalEnv]) -> Callable[..., gymnasium.Env]:
    def create(render_mode: str | None = None, **kwargs: Any) -> gymnasium.Env:
        return GymnasiumAdapter(make(**kwargs), render_mode=render_mode)

    return create


def canonical_id(env_id: str) -> str:
    """The Gymnasium id of an alias (e.g. 'PRN' -> 'mamba_rl/PRN-v0'); any other id unchanged."""
    return _ALIASES.get(env_id, env_id)


def _known_ids_message(env_id: str) -> str:
    ours = ", ".join(
        [f"{entry.gym_id} (alias {entry.alias})" for entry in _FUNCTIONAL.values()]
        + [f"{row['id']} (alias {row['alias']})" for row in _GYMNASIUM_ONLY.values()]
    )
    return (
        f"unknown environment id {env_id!r}. Known ids: {ours}. Any registered Gymnasium id whose env "
        "implements the MetaEnv protocol (sample_task(rng), set_task(task)) also works: register it with "
        "gymnasium.register(...) (or pass 'your_module:YourEnv-v0') first."
    )


class UserEnvironmentError(RuntimeError):
    """Importing the module of a 'module:Env-v0' id raised: the message holds the module's own traceback."""


def import_env_module(env_id: str) -> str:
    """Import the module of a 'module:Env-v0' id (its import registers the id) and return the bare id 'Env-v0'.

    The current directory goes first on sys.path, as ``python -m`` puts it there, so that a module next to the
    user's shell works without PYTHONPATH. A module that is not found is a ValueError naming where it was looked
    for; an error raised inside the module is a ``UserEnvironmentError`` that carries its traceback unchanged.
    """
    module, _, bare_id = env_id.partition(":")
    current = os.getcwd()
    if current not in sys.path and "" not in sys.path:
        sys.path.insert(0, current)
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as error:
        if error.name is not None and (module == error.name or module.startswith(error.name + ".")):
            raise ValueError(f"environment id {env_id!r}: no module named {error.name!r} in the current directory "
                             f"({current}) or on sys.path; run from the directory that holds {error.name}.py, or "
                             f"install it") from None
        raise UserEnvironmentError(_module_failure(env_id, module, error)) from error
    except Exception as error:
        raise UserEnvironmentError(_module_failure(env_id, module, error)) from error
    if bare_id not in gymnasium.registry:
        raise ValueError(f"environment id {env_id!r}: module {module!r} was imported but did not register "
                         f"{bare_id!r}; call gymnasium.register(id={bare_id!r}, entry_point=...) in it")
    return bare_id


def _module_failure(env_id: str, module: str, error: BaseException) -> str:
    trace = "".join(traceback.format_exception(error)).rstrip()
    return f"importing module {module!r} for environment id {env_id!r} failed:\n{trace}"


def _gymnasium_id_exists(env_id: str) -> bool:
    if ":" in env_id:  # 'module:Env-v0': importing the module registers the id
        import_env_module(env_id)
        return True
    return env_id in gymnasium.registry


def make_functional(env_id: str, **kwargs: Any) -> FunctionalEnv | None:
    """The functional env for ``env_id``; None for a Gymnasium id without one; ValueError if unknown."""
    gym_id = canonical_id(env_id)
    if gym_id in _FUNCTIONAL:
        make = _FUNCTIONAL[gym_id].make
        parameters = inspect.signature(make).parameters.values()
        if all(p.kind is not inspect.Parameter.VAR_KEYWORD for p in parameters):
            names = [p.name for p in parameters if p.kind is not inspect.Parameter.VAR_POSITIONAL]
            unknown = [name for name in kwargs if name not in names]
            if unknown:
                raise ValueError(f"environment {env_id} takes no argument {unknown[0]!r} (given as --set "
                                 f"env_kwargs.{unknown[0]}=...); its arguments: {', '.join(names)}")
        return make(**kwargs)
    if _gymnasium_id_exists(gym_id):
        return None
    raise ValueError(_known_ids_message(env_id))


def _creator_accepts(env_id: str, name: str) -> bool:
    """Whether the Gymnasium id's constructor takes keyword ``name`` (directly or through **kwargs)."""
    creator = gymnasium.spec(env_id.rpartition(":")[2]).entry_point  # 'module:Env-v0' was imported already
    if isinstance(creator, str):
        creator = gymnasium.envs.registration.load_env_creator(creator)
    try:
        parameters = inspect.signature(creator).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.name == name or p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters)


def make_vector(
    env_id: str,
    num_envs: int,
    seed: int,
    reward_in_obs: bool = True,
    time_in_obs: bool = True,
    inner_wrapper: Callable[[gymnasium.Env], gymnasium.Env] | None = None,
    **env_kwargs: Any,
) -> VectorMetaEnv:
    """``num_envs`` meta-environments of ``env_id``: functional when possible, else over Gymnasium.

    ``inner_wrapper`` (Gymnasium path only, ValueError for a functional id) wraps each inner env inside its
    ``MetaEpisode``, where it sees every inner reset and step (e.g. to record the agent's positions)."""
    env_id = canonical_id(env_id)
    functional = make_functional(env_id, **env_kwargs)
    if functional is not None and inner_wrapper is not None:
        raise ValueError(f"{env_id} is a functional env: inner_wrapper applies to Gymnasium envs only")
    if functional is not None:
        return FunctionalVectorEnv(MetaEpisodeFn(functional, reward_in_obs, time_in_obs), num_envs, seed)

    episode = {name: env_kwargs.pop(name) for name in _EPISODE_KWARGS if name in env_kwargs}
    constructor_kwargs = dict(env_kwargs)
    for name, value in episode.items():
        if _creator_accepts(env_id, name):
            constructor_kwargs[name] = value

    def make_one() -> gymnasium.Env:
        env = gymnasium.make(env_id, **constructor_kwargs)
        return env if inner_wrapper is None else inner_wrapper(env)

    return GymnasiumVectorEnv(
        [make_one] * num_envs,
        seed,
        reward_in_obs=reward_in_obs,
        time_in_obs=time_in_obs,
        sub_episode_length=episode.get("sub_episode_length"),
        num_sub_episodes=episode.get("num_sub_episodes"),
    )


def list_envs() -> list[dict[str, Any]]:
    """One dict per built-in family: id, alias, observation_space, action_space, T, K, description.

    The functional families come first, then the Gymnasium-only ones (listed even without their extra).
    """
    rows = []
    for entry in _FUNCTIONAL.values():
        env = entry.make()
        rows.append(
            {
                "id": entry.gym_id,
                "alias": entry.alias,
                "observation_space": str(observation_space_of(env)),
                "action_space": str(action_space_of(env)),
                "T": env.sub_episode_length,
                "K": env.num_sub_episodes,
                "description": env.description,
            }
        )
    rows.extend(dict(row) for row in _GYMNASIUM_ONLY.values())
    return rows


register_functional("mamba_rl/PRN-v0", "PRN", PointRobotNavigation)
register_functional("mamba_rl/PRN-Wind-v0", "PRN-Wind", PointRobotWind)
register_functional("mamba_rl/EscapeRoom-v0", "EscapeRoom", EscapeRoom)
for _num_rooms in range(1, 9):  # Rooms-N, N = 1..8; Rooms(num_rooms=...) builds any other N
    register_functional(
        f"mamba_rl/Rooms{_num_rooms}-v0", f"Rooms-{_num_rooms}", functools.partial(Rooms, num_rooms=_num_rooms)
    )


def _extra_note(available: bool, install_hint: str) -> str:
    """What `mamba-rl envs` appends to a physics family's description when its extra is missing."""
    return "" if available else f" [needs {install_hint}]"


_REACHER_EXTRA_NOTE = _extra_note(dm_control_available(), INSTALL_HINT)
for _num_goals in range(1, 5):  # Reacher-N, N = 1..4; ReacherN(num_goals=...) builds any other N
    register_gymnasium_only(
        f"mamba_rl/Reacher{_num_goals}-v0",
        f"Reacher-{_num_goals}",
        "mamba_rl.envs.reacher:ReacherN",
        {
            "observation_space": str(reacher_observation_space()),
            "action_space": str(reacher_action_space()),
            "T": default_sub_episode_length(_num_goals),
            "K": NUM_SUB_EPISODES,
            "description": f"two-link arm finds {_num_goals} hidden goal(s) in order (dm_control reacher)"
            + _REACHER_EXTRA_NOTE,
        },
        num_goals=_num_goals,
    )


# Panda Reacher: panda-gym's Panda arm (pybullet) finds a hidden goal from images; needs the `panda` extra
register_gymnasium_only(
    "mamba_rl/PandaReacher-v0",
    "PandaReacher",
    "mamba_rl.envs.panda_reacher:PandaReacher",
    {
        "observation_space": str(_panda.panda_observation_space()),
        "action_space": str(_panda.panda_action_space()),
        "T": _panda.SUB_EPISODE_LENGTH,
        "K": _panda.NUM_SUB_EPISODES,
        "description": _panda.DESCRIPTION + _extra_note(_panda.pybullet_available(), _panda.INSTALL_HINT),
    },
)


# The visual Reacher: Reacher-1 with 64x64 RGB image observations, T x K = 300 x 2; needs the `mujoco` extra
register_gymnasium_only(
    "mamba_rl/VisualReacher-v0",
    "VisualReacher",
    "mamba_rl.envs.visual_reacher:VisualReacher",
    {
        "observation_space": str(_visual_reacher.visual_observation_space()),
        "action_space": str(reacher_action_space()),
        "T": _visual_reacher.VISUAL_SUB_EPISODE_LENGTH,
        "K": _visual_reacher.VISUAL_NUM_SUB_EPISODES,
        "description": _visual_reacher.DESCRIPTION + _REACHER_EXTRA_NOTE,
    },
)


# Humanoid-Dir: Gymnasium's MuJoCo humanoid walks in a hidden direction, T x K = 200 x 2; needs the `mujoco` extra
register_gymnasium_only(
    "mamba_rl/HumanoidDir-v0",
    "HumanoidDir",
    "mamba_rl.envs.humanoid_dir:HumanoidDir",
    {
        "observation_space": str(_humanoid.humanoid_observation_space()),
        "action_space": str(_humanoid.humanoid_action_space()),
        "T": _humanoid.SUB_EPISODE_LENGTH,
        "K": _humanoid.NUM_SUB_EPISODES,
        "description": _humanoid.DESCRIPTION + _extra_note(_humanoid.mujoco_available(), INSTALL_HINT),
    },
)
