"""`mamba-rl envs --show ID` for the physics families: which module draws which id's meta-episode picture.

Each physics family (Reacher-N and the visual Reacher, Humanoid-Dir, Panda Reacher) draws its own picture in
its own module, through a function ``draw(env_id: str, seed: int, path: Path) -> dict`` that runs the family's
scripted reference policy for one meta-episode of one held-out task, saves a PNG at ``path`` with the
sub-episodes in red, green and blue, and returns ``{"path", "seed", "return", "sub_episode_returns"}``.
The modules are imported only when asked for, so the table needs none of the physics extras.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

# Gymnasium id prefix -> "module:function"
_PICTURES = {
    "mamba_rl/Reacher": "mamba_rl.viz.reacher_picture:draw",
    "mamba_rl/VisualReacher": "mamba_rl.viz.reacher_picture:draw",
    "mamba_rl/HumanoidDir": "mamba_rl.viz.humanoid_picture:draw",
    "mamba_rl/PandaReacher": "mamba_rl.viz.panda_picture:draw",
}


def physics_picture_ids() -> list[str]:
    """The id prefixes that have a physics picture."""
    return sorted(_PICTURES)


def has_physics_picture(gym_id: str) -> bool:
    return any(gym_id.startswith(prefix) for prefix in _PICTURES)


def draw_physics_meta_episode(gym_id: str, seed: int, path: str | Path) -> dict[str, Any]:
    """Draw ``gym_id``'s scripted meta-episode at ``path`` (see the module docstring); ValueError if none."""
    for prefix, target in _PICTURES.items():
        if gym_id.startswith(prefix):
            module_name, _, function_name = target.partition(":")
            draw = getattr(importlib.import_module(module_name), function_name)
            return draw(gym_id, seed, Path(path))
    raise ValueError(f"no meta-episode picture for {gym_id!r}; physics ids with one start with {physics_picture_ids()}")
