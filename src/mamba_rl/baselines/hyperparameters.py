"""A baseline config's hyperparameters by name, through its nested groups (``ppo``, ``belief``): the names
``--set baseline.NAME=VALUE`` takes, and a copy with some of them changed."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

C = TypeVar("C")


def field_names(config: Any) -> dict[str, Any]:
    """Every hyperparameter name of a (nested) config dataclass with its value, the groups flattened; a name used
    twice is an error (``replace_by_name`` could not tell them apart)."""
    names: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        inner = field_names(value) if dataclasses.is_dataclass(value) else {f.name: value}
        if set(inner) & set(names):
            raise AssertionError(f"{type(config).__name__}: {sorted(set(inner) & set(names))} named twice")
        names.update(inner)
    return names


def replace_by_name(config: C, **changes: Any) -> C:
    """A copy of ``config`` with hyperparameters changed by name, wherever their group is (``lr=3e-4`` changes
    ``config.ppo.lr``); an unknown name is dataclasses' TypeError."""
    groups = {}
    for f in dataclasses.fields(config):
        group = getattr(config, f.name)
        if dataclasses.is_dataclass(group):
            names = field_names(group)
            groups[f.name] = replace_by_name(group, **{k: changes.pop(k) for k in list(changes) if k in names})
    return dataclasses.replace(config, **groups, **changes)
