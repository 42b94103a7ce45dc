"""Environment ids -> constructors, and their registration with Gymnasium.

Every built-in family declares its ids, aliases and constructor in its own ``envs/families/<name>/spec.py``
(``envs/family.py``); they are registered here, when this module is imported and again before every lookup (so a
family folder added at run time is found). A functional family (pure JAX) has a Gymnasium id (``mamba_rl/<Name>-v0``,
plus a short alias such as ``PRN``) over a ``GymnasiumAdapter``; ``make_vector`` takes the fast functional path when
the id has one and otherwise wraps ANY registered Gymnasium id whose env implements the ``MetaEnv`` protocol
(``sample_task`` / ``set_task``), so user environments work with no change to the library.

The physics families (Reacher-N, the visual Reacher, Panda Reacher, Humanoid-Dir) are Gymnasium-only: they always
take the Gymnasium path and need their extra. Their ids are registered and listed without it (constructing the env
then names the install command).

For a plain Gymnasium user env, K and T come from the kwargs ``num_sub_episodes`` / ``sub_episode_length``
or, when absent, from the env's attributes of those names. Those two kwargs are also forwarded to the env's
constructor when it accepts them.
"""

from __future__ import annotations

import difflib
import functools
import importlib
import inspect
import os
import sys
import traceback
from typing import Any, Callable, NamedTuple

import gymnasium

from mamba_rl.envs.core import FunctionalEnv, GymnasiumAdapter, action_space_of, observation_space_of
from mamba_rl.envs.families import family_specs
from mamba_rl.envs.family import FamilySpec
from mamba_rl.envs.meta import MetaEpisodeFn
from mamba_rl.envs.vector import FunctionalVectorEnv, GymnasiumVectorEnv, VectorMetaEnv

_EPISODE_KWARGS = ("sub_episode_length", "num_sub_episodes")


class EnvEntry(NamedTuple):
    gym_id: str
    alias: str
    make: Callable[..., FunctionalEnv]


_FUNCTIONAL: dict[str, EnvEntry] = {}  # Gymnasium id -> entry
_ALIASES: dict[str, str] = {}  # short alias -> Gymnasium id
_GYMNASIUM_ONLY: dict[str, dict[str, Any]] = {}  # built-in Gymnasium-only id -> its `mamba-rl envs` row
_FAMILY_OF: dict[str, FamilySpec] = {}  # Gymnasium id of a built-in family -> its record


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


def alias_of(gym_id: str) -> str:
    """The short alias of a Gymnasium id ('mamba_rl/PRN-v0' -> 'PRN'), or the id itself where it has none."""
    return {target: name for name, target in _ALIASES.items()}.get(gym_id, gym_id)


def canonical_id(env_id: str) -> str:
    """The Gymnasium id of an alias (e.g. 'PRN' -> 'mamba_rl/PRN-v0'), also of one spelled in another case where
    that names one id ('prn'); any other id unchanged."""
    if env_id not in _ALIASES and env_id not in _FUNCTIONAL and env_id not in _GYMNASIUM_ONLY:
        _register_families()  # a family folder added since
    if env_id in _ALIASES or env_id in _FUNCTIONAL or env_id in _GYMNASIUM_ONLY or env_id in gymnasium.registry:
        return _ALIASES.get(env_id, env_id)
    same_but_case = {gym_id for name, gym_id in _own_ids().items() if name.lower() == env_id.lower()}
    return same_but_case.pop() if len(same_but_case) == 1 else env_id


def _own_ids() -> dict[str, str]:
    """Every alias and Gymnasium id of the project's environments -> its Gymnasium id."""
    return {**_ALIASES, **{gym_id: gym_id for gym_id in (*_FUNCTIONAL, *_GYMNASIUM_ONLY)}}


def _known_ids_message(env_id: str) -> str:
    by_lower = {name.lower(): name for name in _own_ids()}
    close = [by_lower[name] for name in difflib.get_close_matches(env_id.lower(), by_lower, n=3, cutoff=0.6)]
    suggestion = f" Did you mean {' or '.join(close)}?" if close else ""
    return (
        f"unknown environment id {env_id!r}.{suggestion} Known: {', '.join(_ALIASES)} (each also as its "
        "Gymnasium id, e.g. mamba_rl/PRN-v0; `mamba-rl envs` lists them). Any registered Gymnasium id whose env "
        "implements the MetaEnv protocol (sample_task(rng), set_task(task)) also works: register it with "
        "gymnasium.register(...) (or pass 'your_module:YourEnv-v0') first."
    )


class UserEnvironmentError(RuntimeError):
    """Importing the module of a 'module:Env-v0' id raised: the message holds the module's own traceback."""


class UntrustedEnvModuleError(ValueError):
    """A 'module:Env-v0' id that came from a file (a saved run, a sweep, a --config file), not from the user."""


# Modules that a 'module:Env-v0' id may import: those the user named (`--env` on the command line), or every one
# after `--trust-env-module`. An id read from a run or sweep directory imports nothing by itself, so that a
# downloaded directory cannot decide what code runs.
_TRUSTED_MODULES: set[str] = set()
_TRUST_EVERY_MODULE = False


def env_module_name(env_id: str) -> str | None:
    """The module a 'module:Env-v0' id imports (None for an id without one); ValueError for a malformed one."""
    if ":" not in env_id:
        return None
    module, _, bare_id = env_id.partition(":")
    if not module or not bare_id or not all(part.isidentifier() for part in module.split(".")):
        raise ValueError(f"environment id {env_id!r} is not of the form 'module:Env-v0' (a dotted Python module "
                         f"name, a colon, a registered Gymnasium id), e.g. 'mymodule:MyEnv-v0'")
    return module


def trust_env_module(env_id: str) -> None:
    """Allow the module of `env_id` to be imported (the user named it); a plain id is left alone."""
    module = env_module_name(env_id)
    if module is not None:
        _TRUSTED_MODULES.add(module)


def trust_every_env_module(on: bool = True) -> None:
    """`--trust-env-module`: let the env ids that saved runs name import their modules."""
    global _TRUST_EVERY_MODULE
    _TRUST_EVERY_MODULE = on


def trusted_env_modules() -> tuple[tuple[str, ...], bool]:
    """What this process trusts, to hand to a worker process (`restore_env_module_trust`)."""
    return tuple(sorted(_TRUSTED_MODULES)), _TRUST_EVERY_MODULE


def restore_env_module_trust(trust: tuple[tuple[str, ...], bool]) -> None:
    modules, every = trust
    _TRUSTED_MODULES.update(modules)
    trust_every_env_module(every)


def _check_trusted(env_id: str, module: str) -> None:
    if _TRUST_EVERY_MODULE or module in _TRUSTED_MODULES or module in sys.modules:  # imported already: runs nothing
        return
    raise UntrustedEnvModuleError(
        f"environment id {env_id!r} would import the Python module {module!r}, which was not named on the command "
        f"line (a saved run, sweep or config file never decides what code runs); if you trust that module, add "
        f"--trust-env-module (to train: or --env {env_id})")


def import_env_module(env_id: str) -> str:
    """Import the module of a 'module:Env-v0' id (its import registers the id) and return the bare id 'Env-v0'.

    Only a trusted module is imported (`trust_env_module`; one already imported runs no code): an
    ``UntrustedEnvModuleError`` otherwise. The current directory goes first on sys.path, as ``python -m`` puts it
    there, so that a module next to the user's shell works without PYTHONPATH. A module that is not found is a
    ValueError naming where it was looked for; an error raised inside the module (``SystemExit`` included) is a
    ``UserEnvironmentError`` that carries its traceback unchanged.
    """
    module = env_module_name(env_id)
    bare_id = env_id.partition(":")[2]
    _check_trusted(env_id, module)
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
    except (Exception, SystemExit) as error:  # SystemExit: a module that calls sys.exit() on import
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
        _check_argument_types(env_id, make, kwargs)
        return make(**kwargs)
    if _gymnasium_id_exists(gym_id):
        return None
    raise ValueError(_known_ids_message(env_id))


def _check_argument_types(env_id: str, make: Callable, kwargs: dict[str, Any]) -> None:
    """A number argument given text (`env_kwargs.goal_radius=abc`) named before the constructor compares it."""
    defaults = {p.name: p.default for p in inspect.signature(make).parameters.values()
                if p.default is not inspect.Parameter.empty}
    for name, value in kwargs.items():
        default = defaults.get(name)
        if isinstance(default, (int, float)) and not isinstance(default, bool):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"environment {env_id}: env_kwargs.{name} must be a number (default {default!r}), "
                                 f"got {value!r}")
            if isinstance(default, int) and isinstance(value, float) and not value.is_integer():
                raise ValueError(f"environment {env_id}: env_kwargs.{name} must be a whole number (default "
                                 f"{default!r}), got {value!r}")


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
    for name in _EPISODE_KWARGS:
        value = env_kwargs.get(name)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise ValueError(f"env_kwargs.{name} must be a whole number >= 1 (steps / sub-episodes), got {value!r}")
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
    _register_families()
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


def _register_families() -> None:
    """Register the ids of every family folder not registered yet."""
    for spec in family_specs():
        for env_id in spec.ids:
            if env_id.gym_id in _FAMILY_OF:
                continue
            if spec.make is not None:
                make = functools.partial(spec.make, **env_id.kwargs) if env_id.kwargs else spec.make
                register_functional(env_id.gym_id, env_id.alias, make)
            else:
                row = {**env_id.listing, "description": (env_id.description or spec.description) + spec.extra_note()}
                register_gymnasium_only(env_id.gym_id, env_id.alias, spec.entry_point, row, **env_id.kwargs)
            _FAMILY_OF[env_id.gym_id] = spec


def family_of(env_id: str) -> FamilySpec | None:
    """The record of the built-in family an id or alias belongs to ('Rooms-3' -> Rooms-N's); None for any other id
    (a user's Gymnasium env, 'module:Env-v0', or an unknown id). An id not registered yet makes `canonical_id`
    look for new family folders first."""
    return _FAMILY_OF.get(canonical_id(env_id))


_register_families()
