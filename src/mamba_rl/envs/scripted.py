"""Held-out returns of a scripted reference policy on a Gymnasium meta-environment (the physics families)."""

from __future__ import annotations

from typing import Any, Callable, Protocol

import numpy as np

from mamba_rl.envs.meta import MetaEpisode


class ScriptedPolicy(Protocol):
    def reset(self) -> None:
        """Forget everything: a new meta-episode (a new task) starts."""

    def act(self, obs: Any) -> np.ndarray:
        """The action for the meta-episode observation ``obs`` (as ``MetaEpisode`` gives it, or as adapted)."""


def scripted_returns(env: MetaEpisode, policy: ScriptedPolicy, num_tasks: int, seed: int,
                     policy_input: Callable[[Any], Any] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(returns f64[num_tasks, K], steps f64[num_tasks, K]) of one meta-episode per held-out task.

    The tasks are drawn in order from ``np.random.default_rng(seed)``; meta-episode i is reset with seed
    ``seed + i``. ``policy_input(obs)`` turns the observation into what the policy reads (default: itself).
    ``steps`` counts each sub-episode's steps (T unless the env ended it early).
    """
    tasks_rng = np.random.default_rng(seed)
    returns = np.zeros((num_tasks, env.num_sub_episodes))
    steps = np.zeros((num_tasks, env.num_sub_episodes))
    for task_index in range(num_tasks):
        obs, info = env.reset(seed=seed + task_index, options={"task": env.sample_task(tasks_rng)})
        policy.reset()
        done = False
        while not done:
            sub_episode = info["sub_episode"]
            obs, reward, _, done, info = env.step(policy.act(obs if policy_input is None else policy_input(obs)))
            returns[task_index, sub_episode] += reward
            steps[task_index, sub_episode] += 1
    return returns, steps
