"""A task family of your own, as mamba-rl takes it: a plain Gymnasium env plus `sample_task` and `set_task`.

Goal corridor: the agent starts at 0 on a line from -1 to 1, and one of the two ends is the goal (the task). Each
step pays 1 - |position - goal|: from +1 near the goal down to -1 at the other end. The observation is the position
only, so the agent must tell the goal from the rewards it gets (one step towards an end says whether it is the
goal) and then go there: a task-ignoring policy scores 0 on average, one that infers the task ~17 per sub-episode.

    cd examples/own_env
    ../../.venv/bin/mamba-rl train --env corridor:GoalCorridor-v0 --preset mamba-tiny \\
        --set env_kwargs.num_sub_episodes=3 --logdir runs/corridor
"""

from __future__ import annotations

import gymnasium
import numpy as np

SUB_EPISODE_LENGTH = 20  # steps per sub-episode (Gymnasium's TimeLimit, below, tells mamba-rl)


class GoalCorridor(gymnasium.Env):
    observation_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)  # the position
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)  # the velocity, scaled by `speed`

    def __init__(self, speed: float = 0.15):
        self.speed = speed
        self.goal = 1.0  # the task: the paying end, -1 or +1
        self.position = 0.0

    # --- the two methods mamba-rl needs beyond Gymnasium's ---
    def sample_task(self, rng: np.random.Generator) -> float:
        """A task of the family, drawn from `rng` (mamba-rl seeds it; held-out tasks come from a fixed seed)."""
        return float(rng.choice([-1.0, 1.0]))

    def set_task(self, task: float) -> None:
        """The task of the next sub-episodes (mamba-rl calls it once per meta-episode, before the first reset)."""
        self.goal = float(task)

    # --- plain Gymnasium ---
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.position = 0.0
        return np.array([self.position], np.float32), {}

    def step(self, action):
        move = float(np.clip(np.asarray(action, np.float32).reshape(-1)[0], -1.0, 1.0))
        self.position = float(np.clip(self.position + self.speed * move, -1.0, 1.0))
        reward = 1.0 - abs(self.position - self.goal)
        return np.array([self.position], np.float32), reward, False, False, {}


gymnasium.register(id="GoalCorridor-v0", entry_point=GoalCorridor, max_episode_steps=SUB_EPISODE_LENGTH)
