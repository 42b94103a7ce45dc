"""The task families, one folder each: ``env.py``, ``policy.py`` (the scripted reference policy), ``picture.py`` and
``spec.py``, whose ``SPEC`` (``envs/family.py``) is the family's one record.

``family_specs()`` imports the ``spec`` module of every sub-package and returns the records, the functional
families first, then by ``order``. A folder added to this package (or a directory added to its ``__path__``) is
found on the next call; the registry calls it before every lookup.
"""

from __future__ import annotations

import importlib
import pkgutil

from mamba_rl.envs.family import FamilySpec

_LOADED: dict[str, FamilySpec] = {}  # package name -> its SPEC


def family_specs() -> list[FamilySpec]:
    """Every family's record, functional families first, then by ``order`` and name."""
    for module in pkgutil.iter_modules(__path__):
        if module.ispkg and module.name not in _LOADED:
            _LOADED[module.name] = _load_spec(module.name)
    return sorted(_LOADED.values(), key=lambda spec: (spec.make is None, spec.order, spec.name))


def _load_spec(package: str) -> FamilySpec:
    try:
        spec_module = importlib.import_module(f"{__name__}.{package}.spec")
    except ModuleNotFoundError as error:
        if error.name != f"{__name__}.{package}.spec":
            raise
        raise ImportError(f"family folder envs/families/{package} has no spec.py: every family declares itself in "
                          f"spec.py as SPEC = FamilySpec(...) (see mamba_rl/envs/family.py)") from None
    spec = getattr(spec_module, "SPEC", None)
    if not isinstance(spec, FamilySpec):
        raise ImportError(f"envs/families/{package}/spec.py must define SPEC = FamilySpec(...), found {spec!r}")
    taken = {other.name: name for name, other in _LOADED.items()}
    if spec.name in taken:
        raise ImportError(f"families {taken[spec.name]!r} and {package!r} both declare the family name {spec.name!r}")
    return spec
