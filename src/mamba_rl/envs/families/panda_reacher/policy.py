"""A scripted reference policy for Panda Reacher: sweep the goal half circle until the reward is 1, then go there.

PRIVILEGED STATE: the policy reads the end-effector position from the env (``PandaReacher.end_effector_position``)
instead of the image, plus the reward. It never reads the goal. What it knows of the task is only the prior
(the goal lies on the half circle of ``panda_reacher``) and the rewards it has seen.

* Belief: the candidate goal angles on a fine grid over (-pi/2, pi/2). After each step, a reward of 0 removes
  every candidate within 0.05 of the end-effector, a reward of 1 keeps only those within 0.05 of it (with a
  1 mm tolerance both ways for the grid). The candidates left are the goals consistent with everything seen
  in this meta-episode, across sub-episodes; under the uniform prior they are equally likely.
* Search (no reward seen yet): the target point on the circle leads the lowest surviving angle by
  ``SWEEP_LEAD`` (a little less than the reward ball's half width seen from the centre), so the end-effector
  sweeps the half circle at the goal height from a = -pi/2 upwards, and a stretch it skipped (because it lagged)
  is swept before it moves on.
* Found (a reward of 1 seen): the target is the point of the circle at the mean surviving angle; the arm goes
  there and stays, in this sub-episode and straight from the start in the later ones.
* Control: action = clip(gain * (target - p) / 0.05 - damping * (p - p_previous) / 0.05, -1, 1), a PD law in
  units of panda-gym's 0.05 m displacement per unit action (the velocity from the last two positions), with
  less damping while sweeping (to follow the moving target) than when heading for the goal (to overshoot less).
* The reward at a sub-episode's start belongs to nothing (the arm was just reset) and is not used.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mamba_rl.envs.families.panda_reacher.env import (
    GOAL_CENTRE,
    GOAL_CIRCLE_RADIUS,
    GOAL_RADIUS,
    PandaReacher,
    goal_at_angle,
    sample_goal,
)

ACTION_SCALE = 0.05  # metres of end-effector displacement per unit action (panda-gym's)
GAIN = 1.0
SEARCH_DAMPING = 0.5  # tracks the moving sweep target closely
HOLD_DAMPING = 1.2  # arrives at a fixed target with less overshoot (tuned on 7 goals: 3.9 steps outside vs 5.1)
SWEEP_LEAD = 0.3  # radians; the reward ball spans +-2 asin(0.05 / 0.3) = +-0.335 rad of the circle
GRID_SIZE = 2001
BELIEF_TOLERANCE = 1e-3  # metres


class PandaReferencePolicy:
    """Call ``reset()`` at each new meta-episode (new task), ``begin_sub_episode()`` after each env reset,
    then ``act(end_effector_position, reward)`` every step (``reward``: that of the step just taken)."""

    def __init__(self, goal_radius: float = GOAL_RADIUS, gain: float = GAIN, search_damping: float = SEARCH_DAMPING,
                 hold_damping: float = HOLD_DAMPING, sweep_lead: float = SWEEP_LEAD):
        self.goal_radius = goal_radius
        self.gain = gain
        self.search_damping = search_damping
        self.hold_damping = hold_damping
        self.sweep_lead = sweep_lead
        self.angles = np.linspace(-0.5 * np.pi, 0.5 * np.pi, GRID_SIZE)  # f64[G]: candidate goal angles
        centre = np.asarray(GOAL_CENTRE)
        self.candidates = centre + GOAL_CIRCLE_RADIUS * np.stack(  # f64[G, 3]: the candidate goals
            [np.cos(self.angles), np.sin(self.angles), np.zeros(GRID_SIZE)], axis=-1
        )
        self.reset()

    def reset(self) -> None:
        self.alive = np.ones(GRID_SIZE, dtype=bool)  # candidates consistent with every reward seen
        self.found = False
        self.begin_sub_episode()

    def begin_sub_episode(self) -> None:
        self.previous_position: np.ndarray | None = None

    def act(self, end_effector_position, reward: float) -> np.ndarray:
        position = np.asarray(end_effector_position, dtype=np.float64)
        if self.previous_position is not None:  # the first step's reward belongs to no transition
            self._observe(position, float(reward))
        velocity = np.zeros(3) if self.previous_position is None else position - self.previous_position
        self.previous_position = position
        damping = self.hold_damping if self.found else self.search_damping
        action = (self.gain * (self.target() - position) - damping * velocity) / ACTION_SCALE
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def _observe(self, position: np.ndarray, reward: float) -> None:
        distance = np.linalg.norm(self.candidates - position, axis=-1)
        if reward >= 1.0:
            self.alive &= distance <= self.goal_radius + BELIEF_TOLERANCE
            self.found = True
        else:
            self.alive &= distance > self.goal_radius - BELIEF_TOLERANCE
        if not self.alive.any():  # cannot happen for a goal on the circle; start over rather than fail
            self.alive[:] = True
            self.found = False

    def target(self) -> np.ndarray:
        """f64[3]: where the end-effector is sent now."""
        surviving = self.angles[self.alive]
        if self.found:
            angle = float(surviving.mean())
        else:
            angle = min(float(surviving[0]) + self.sweep_lead, 0.5 * math.pi)
        return goal_at_angle(angle).astype(np.float64)


def run_meta_episode(env: PandaReacher, policy: PandaReferencePolicy, task, seed: int | None = None) -> dict[str, np.ndarray]:
    """One meta-episode of ``policy`` on ``env`` (a ``PandaReacher``) in ``task``: K resets, T steps each.

    Returns ``positions`` f64[K, T + 1, 3] (end-effector, from each reset on), ``rewards`` f64[K, T] and
    ``final_observation`` (the env's observation after the last step).
    """
    num_sub, length = env.num_sub_episodes, env.sub_episode_length
    positions = np.zeros((num_sub, length + 1, 3))
    rewards = np.zeros((num_sub, length))
    policy.reset()
    env.set_task(task)
    observation = None
    for sub_episode in range(num_sub):
        env.reset(seed=seed if sub_episode == 0 else None)
        policy.begin_sub_episode()
        reward = 0.0
        positions[sub_episode, 0] = env.end_effector_position()
        for t in range(length):
            action = policy.act(positions[sub_episode, t], reward)
            observation, reward, terminated, truncated, _ = env.step(action)
            rewards[sub_episode, t] = reward
            positions[sub_episode, t + 1] = env.end_effector_position()
            if terminated:
                raise RuntimeError("PandaReacher never terminates early")
    return {"positions": positions, "rewards": rewards, "final_observation": observation}


def held_out_goals(num_tasks: int, seed: int) -> list[np.ndarray]:
    """``num_tasks`` goals drawn in order from ``np.random.default_rng(seed)`` (the held-out tasks)."""
    rng = np.random.default_rng(seed)
    return [sample_goal(rng) for _ in range(num_tasks)]


def reference_policy_returns(num_tasks: int = 20, seed: int = 12345, observation_type: str = "state",
                             **policy_kwargs: Any) -> np.ndarray:
    """f64[num_tasks, K]: per-sub-episode returns of the policy on held-out goals drawn from ``seed``.

    ``observation_type="state"`` skips the rendering; the policy never looks at the image, so the returns are
    the same as with images, only faster to compute.
    """
    env = PandaReacher(observation_type=observation_type)
    policy = PandaReferencePolicy(**policy_kwargs)
    try:
        return np.stack([run_meta_episode(env, policy, goal)["rewards"].sum(-1)
                         for goal in held_out_goals(num_tasks, seed)])
    finally:
        env.close()
