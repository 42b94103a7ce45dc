"""The paper's numbers (Table 1 and the appendix), transcribed into ``paper_numbers.json``, and their lookup by
this project's preset and env names."""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from importlib import resources
from typing import Any


@dataclass(frozen=True)
class PaperNumber:
    """One reported result: mean +- std over the paper's seeds, and its steps (as the paper counts them)."""

    env: str  # this project's env name, e.g. 'Rooms-3'
    method: str  # the paper's method name, e.g. 'Dreamer-Tune'
    preset: str  # this project's preset name for the method, e.g. 'dreamer-tune'
    mean: float
    std: float
    steps: int | None  # the paper's steps to convergence (None where it gives none)
    steps_counted_twice: bool | None  # whether `steps` counts every env step twice (None: not known)
    source: str  # where in the paper
    note: str = ""
    steps_are_training_length: bool = False  # `steps` is how long the paper trained, not steps to convergence

    @property
    def text(self) -> str:
        return f"{self.mean:.1f} ± {self.std:.1f}"


@functools.cache
def raw_paper_numbers() -> dict[str, Any]:
    """The parsed ``paper_numbers.json`` (package data)."""
    return json.loads(resources.files("mamba_rl.report").joinpath("paper_numbers.json").read_text(encoding="utf-8"))


@functools.cache
def paper_numbers() -> tuple[PaperNumber, ...]:
    """Every transcribed result."""
    data = raw_paper_numbers()
    numbers = []
    for entry in data["entries"]:
        method = data["methods"][entry["method"]]
        numbers.append(PaperNumber(
            env=entry["env"], method=entry["method"], preset=method["preset"], mean=float(entry["mean"]),
            std=float(entry["std"]), steps=entry["steps"], steps_counted_twice=method["steps_counted_twice"],
            source=data["sources"][entry["source"]], note=entry.get("note", ""),
            steps_are_training_length=bool(entry.get("steps_are_training_length", False)),
        ))
    return tuple(numbers)


def preset_to_method() -> dict[str, str]:
    """This project's preset name -> the paper's method name (including presets not implemented yet)."""
    return {spec["preset"]: method for method, spec in raw_paper_numbers()["methods"].items()}


def compared_method() -> dict[str, str]:
    """Preset -> the paper's method its results are compared with: `preset_to_method`, and the presets built on a
    paper method for smaller budgets (its ``variants`` in paper_numbers.json, e.g. mamba-lean -> MAMBA)."""
    variants = {variant: method for method, spec in raw_paper_numbers()["methods"].items()
                for variant in spec.get("variants", [])}
    return {**variants, **preset_to_method()}


def paper_env_name(env: str, env_id: str | None = None) -> str | None:
    """The paper-numbers env name for a sweep's env name ('PRN') or Gymnasium id ('mamba_rl/PRN-v0'); None when
    the paper has no row for it."""
    envs = raw_paper_numbers()["envs"]
    if env in envs:
        return env
    for name, spec in envs.items():
        if env_id is not None and spec["env_id"] == env_id:
            return name
    return None


def paper_number(env: str, preset: str, env_id: str | None = None) -> PaperNumber | None:
    """The paper's result on ``env`` for the method of this project's ``preset`` (`compared_method`: a variant
    such as mamba-lean gets MAMBA's); None when the paper reports none."""
    name, method = paper_env_name(env, env_id), compared_method().get(preset)
    for number in paper_numbers():
        if number.env == name and number.method == method:
            return number
    return None


def step_note() -> str:
    return raw_paper_numbers()["step_note"]


def transcription_notes() -> list[str]:
    return list(raw_paper_numbers()["notes"])


def env_order() -> list[str]:
    """The paper's env rows in its order (Table 1, then the appendix's)."""
    return list(raw_paper_numbers()["envs"])


def method_order() -> list[str]:
    """Presets in the paper's column order (model-free baselines, Dreamer, MAMBA, then the ablations)."""
    order = ["varibad", "varibad-local", "hyperx", "rl2", "dreamer-vanilla", "dreamer-tune", "mamba"]
    return order + [preset for preset in preset_to_method() if preset not in order]
