"""Observations as they flow from the envs to the replay and the agent.

A meta-environment's observation is either
* a flat vector ``f32[D]`` (the inner env's vector observation plus the meta-episode features), or
* for an image env (its inner observation space is ``Box(0, 255, (H, W, C), uint8)``), a dict
  ``{"vector": f32[D], "image": uint8[H, W, C]}``, where the vector holds the meta-episode features
  (last reward, t / H).

Batched, the same structure gains a leading axis: ``f32[N, D]`` or
``{"vector": f32[N, D], "image": uint8[N, H, W, C]}``.
The replay stores the vector under ``obs`` and the image under ``image``, so a vector env's episodes are unchanged.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

VECTOR_KEY = "vector"
IMAGE_KEY = "image"
Observation = Any  # np.ndarray | dict[str, np.ndarray] (see the module docstring)


def is_image_space(space: gymnasium.Space) -> bool:
    """Whether ``space`` is an RGB-like image: ``Box(uint8, (H, W, C))``."""
    return isinstance(space, gymnasium.spaces.Box) and space.dtype == np.uint8 and len(space.shape) == 3


def image_observation_space(image_space: gymnasium.spaces.Box, vector_space: gymnasium.spaces.Box):
    return gymnasium.spaces.Dict({VECTOR_KEY: vector_space, IMAGE_KEY: image_space})


def vector_part(obs: Observation) -> np.ndarray:
    """The vector part of an observation (the whole observation for a vector env)."""
    return obs[VECTOR_KEY] if isinstance(obs, dict) else obs


def take(obs: Observation, index) -> Observation:
    """Row(s) ``index`` of a batched observation."""
    if isinstance(obs, dict):
        return {key: value[index] for key, value in obs.items()}
    return obs[index]


def stack(observations: list[Observation]) -> Observation:
    """A list of observations -> one batched observation (vector part as float32)."""
    if observations and isinstance(observations[0], dict):
        return {VECTOR_KEY: np.stack([o[VECTOR_KEY] for o in observations]).astype(np.float32),
                IMAGE_KEY: np.stack([o[IMAGE_KEY] for o in observations]).astype(np.uint8)}
    return np.stack(observations).astype(np.float32)


def to_replay_fields(obs: Observation) -> dict[str, np.ndarray]:
    """The replay's fields for one (or a stack of) observation(s): ``obs`` and, for an image env, ``image``."""
    if isinstance(obs, dict):
        return {"obs": obs[VECTOR_KEY], "image": obs[IMAGE_KEY]}
    return {"obs": obs}


def from_replay_fields(data: dict[str, np.ndarray]) -> Observation:
    """The inverse of ``to_replay_fields`` on sampled replay data."""
    if "image" in data:
        return {VECTOR_KEY: data["obs"], IMAGE_KEY: data["image"]}
    return data["obs"]
