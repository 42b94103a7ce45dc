"""One record per environment family: what the library needs to know about it, declared next to its code.

Each folder under ``envs/families/`` is one family: its env, its scripted reference policy, its pictures and a
``spec.py`` whose ``SPEC`` is a ``FamilySpec``. The registry (ids, aliases, Gymnasium registration, ``mamba-rl
envs``), the run config (per-family training defaults), ``mamba-rl envs --show`` and ``mamba-rl eval --show`` read
these records, so that adding a family is adding a folder (docs/architecture.md, "Where to add").

Functional families (``make``: a pure-JAX ``FunctionalEnv``) are drawn by the shared 2D picture code
(``viz/trajectories.py``) from their ``ScriptedPicture``. Gymnasium-only families (``entry_point``: the physics
simulators, behind extras) name their own picture functions as "module:function" strings, imported only when a
picture is asked for, so that listing them needs none of the extras.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, NamedTuple


@dataclass(frozen=True)
class EnvId:
    """One registered id of a family, e.g. ``mamba_rl/Rooms3-v0`` alias ``Rooms-3``.

    ``kwargs`` go to the family's constructor before the user's ``env_kwargs``. ``listing`` is what ``mamba-rl
    envs`` shows for a Gymnasium-only id without building it (observation_space, action_space, T, K);
    ``description`` replaces the family's where it is given."""

    gym_id: str
    alias: str
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    listing: Mapping[str, Any] | None = None


class ScriptedPicture(NamedTuple):
    """How the 2D picture code runs and draws a functional family's scripted reference policy."""

    policy: Callable  # (policy_state, obs, key, *, sub_episode_length, **extra) -> (action, policy_state)
    policy_init: Callable  # (**extra) -> policy_state
    extra_kwargs: Callable  # FunctionalEnv -> dict: family-specific keywords of policy and policy_init
    position: Callable  # env_state -> f32[2]: where the agent is (a cell for Rooms)
    draw_task: Callable  # (axes, env, task) -> None: the task under the paths
    figure_size: Callable  # FunctionalEnv -> (width, height) in inches
    path_spread: float = 0.0  # offset between sub-episode paths, so that paths on a grid do not hide each other


@dataclass(frozen=True)
class FamilySpec:
    """A task family. Exactly one of ``make`` (functional) and ``entry_point`` (Gymnasium-only) is given.

    name: the key of the per-family settings of presets and baselines (``config.PRESET_ENV_DEFAULTS``,
        ``baselines.run.BASELINE_ENV_DEFAULTS``), e.g. "Rooms" for every Rooms-N.
    title: how pictures and messages name the family, e.g. "Rooms-N".
    training_defaults: the run config's settings for this family, applied over the defaults and under the preset
        (the reference implementation's per-environment config, docs/mamba.md, "Presets").
    scripted: functional families: the scripted reference policy and how to draw it.
    picture: Gymnasium-only families: "module:function" ``draw(env_id, seed, path) -> dict`` of the scripted policy's
        meta-episode (``{"path", "seed", "return", "sub_episode_returns"}``).
    trained_position: "module:function" ``(inner_env, obs, info) -> f64[d]``: where the agent is after an inner
        reset or step, recorded for ``mamba-rl eval --show``.
    trained_picture: "module:function" ``(episode, path, who) -> Path`` drawing such a recorded meta-episode.
    trained_render: whether that picture wants the inner env's own rendering of its last state (``"rendered"``).
    extra: the pip extra the family needs (``pip install "mamba-rl[EXTRA]"``); ``extra_available`` says whether
        it is installed.
    order: position in ``mamba-rl envs`` (the functional families first, then by order).
    """

    name: str
    title: str
    description: str
    ids: tuple[EnvId, ...]
    make: Callable | None = None
    entry_point: str | None = None
    training_defaults: Mapping[str, Any] = field(default_factory=dict)
    scripted: ScriptedPicture | None = None
    picture: str | None = None
    trained_position: str | None = None
    trained_picture: str | None = None
    trained_render: bool = False
    extra: str | None = None
    extra_available: Callable[[], bool] | None = None
    order: int = 100

    def __post_init__(self):
        if (self.make is None) == (self.entry_point is None):
            raise ValueError(f"family {self.name!r}: give exactly one of make (functional) and entry_point (Gymnasium)")
        if not self.ids:
            raise ValueError(f"family {self.name!r} declares no ids")
        if self.entry_point is not None and any(env_id.listing is None for env_id in self.ids):
            raise ValueError(f"family {self.name!r}: a Gymnasium-only family lists each id's spaces, T and K "
                             f"(EnvId.listing), since listing it must not need its extra")
        object.__setattr__(self, "ids", tuple(self.ids))

    @property
    def install_hint(self) -> str:
        return f'pip install "mamba-rl[{self.extra}]"' if self.extra else ""

    def extra_note(self) -> str:
        """What ``mamba-rl envs`` appends to the description when the family's extra is missing."""
        if self.extra_available is None or self.extra_available():
            return ""
        return f" [needs {self.install_hint}]"


def load_target(target: str) -> Any:
    """The object a "module:attribute" string names."""
    module_name, _, attribute = target.partition(":")
    return getattr(importlib.import_module(module_name), attribute)
