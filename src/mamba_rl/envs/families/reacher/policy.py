"""A scripted reference policy for Reacher-N: sweep a spiral until a goal pays, then go to it (and stay on the last).

It reads the augmented observation of ``MetaEpisode`` (fingertip x, y, joint velocities, last reward, t / H)
and keeps a memory across the sub-episodes of one meta-episode:

* Joint angles are not observed, but the arm starts every sub-episode at rest at ``START_JOINT_ANGLES`` and
  MuJoCo's Euler step updates the angles with the NEW velocity (q' = q + dt * v'), so integrating the
  observed velocities gives them exactly (up to float32 rounding).
* Control: a target fingertip point -> inverse kinematics (keeping the elbow on its current side) -> a PD law
  on the joint angles, clipped to [-1, 1].
* Search: the target runs along a closed path, a turn on the outer ring and then an Archimedean spiral inwards
  (and back the same way), whose turns lie closer than twice the goal radius, so every goal of the disc is
  passed within its radius; the target waits whenever the fingertip lags behind it.
* The goal reward is the reward plus the control cost of the action just taken (the policy knows both).
  Goals 1..N-1 pay once, so the policy remembers the point where each first paid (it lies inside the goal)
  and heads there in later sub-episodes. The last goal pays every step with 1 - d / radius, which gives the
  distance d: a few distances from non-collinear points locate the centre by least squares (while too few,
  the target circles the best point so far), and the arm holds there, in this and later sub-episodes.
* The reward on a sub-episode's first observation belongs to the previous sub-episode and is ignored.
"""

from __future__ import annotations

import math

import numpy as np

from mamba_rl.envs.families.reacher.env import (
    CONTROL_COST_WEIGHT,
    FOREARM_LENGTH,
    GOAL_DISC_RADIUS,
    GOAL_RADIUS,
    START_JOINT_ANGLES,
    UPPER_ARM_LENGTH,
    ReacherN,
)
from mamba_rl.envs.meta import MetaEpisode
from mamba_rl.envs.scripted import scripted_returns

TIMESTEP = 0.02  # seconds per env step (reacher.xml)
MIN_REACH = 0.045  # just beyond the fingertip's closest approach to the shoulder (wrist limit 160 degrees)
MAX_REACH = UPPER_ARM_LENGTH + FOREARM_LENGTH - 0.002
SPIRAL_OUTER, SPIRAL_INNER, SPIRAL_TURNS = 0.155, 0.05, 1.5  # turns 0.07 apart: every goal within 0.035
SEARCH_SPEED = 0.6  # m/s of the search target along the path
MAX_LAG = 0.03  # the target waits while the fingertip is farther than this from it
PROPORTIONAL_GAIN = np.array([6.0, 3.0])  # shoulder, wrist
DERIVATIVE_GAIN = np.array([0.5, 0.12])
GOAL_REWARD_SEEN = 1e-6
PROBE_RADIUS = 0.012
MIN_SPREAD = 2e-3  # metres: the samples must spread this much in both directions to locate a centre


def forward_kinematics(joint_angles) -> np.ndarray:
    shoulder, wrist = joint_angles
    return np.array(
        (
            UPPER_ARM_LENGTH * math.cos(shoulder) + FOREARM_LENGTH * math.cos(shoulder + wrist),
            UPPER_ARM_LENGTH * math.sin(shoulder) + FOREARM_LENGTH * math.sin(shoulder + wrist),
        )
    )


def inverse_kinematics(target, joint_angles) -> np.ndarray:
    """Joint angles putting the fingertip at ``target`` (clipped into reach), elbow on the current side."""
    reach = min(MAX_REACH, max(MIN_REACH, math.hypot(target[0], target[1])))
    cos_wrist = (reach**2 - UPPER_ARM_LENGTH**2 - FOREARM_LENGTH**2) / (2 * UPPER_ARM_LENGTH * FOREARM_LENGTH)
    wrist = math.copysign(math.acos(min(1.0, max(-1.0, cos_wrist))), joint_angles[1] or 1.0)
    shoulder = math.atan2(target[1], target[0]) - math.atan2(
        FOREARM_LENGTH * math.sin(wrist), UPPER_ARM_LENGTH + FOREARM_LENGTH * math.cos(wrist)
    )
    shoulder = joint_angles[0] + (shoulder - joint_angles[0] + math.pi) % (2 * math.pi) - math.pi  # nearest turn
    return np.array((shoulder, wrist))


def search_path(start_angle: float, spacing: float = 0.002) -> np.ndarray:
    """f64[M, 2]: the closed search path, points ``spacing`` apart: one turn on the outer ring (the rim of the
    disc holds the most goals), an inward spiral to the inner ring, then the same way back."""
    angles = np.linspace(0.0, 2 * np.pi * (1.0 + SPIRAL_TURNS), 6000)
    inward = np.clip((angles - 2 * np.pi) / (2 * np.pi * SPIRAL_TURNS), 0.0, 1.0)
    radius = SPIRAL_OUTER + (SPIRAL_INNER - SPIRAL_OUTER) * inward
    points = np.stack([radius * np.cos(start_angle + angles), radius * np.sin(start_angle + angles)], -1)
    points = np.concatenate([points, points[::-1]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=-1))])
    stations = np.arange(0.0, arc[-1], spacing)
    return np.stack([np.interp(stations, arc, points[:, i]) for i in range(2)], -1)


def locate_centre(samples: list[tuple[float, float, float]]) -> np.ndarray | None:
    """The point at distance d from each (x, y, d) by least squares; None while the points are nearly collinear."""
    if len(samples) < 3:
        return None
    points = np.array([s[:2] for s in samples])
    distances = np.array([s[2] for s in samples])
    mean = points.mean(0)
    centred = points - mean
    if np.linalg.svd(centred, compute_uv=False)[-1] < MIN_SPREAD:
        return None
    # |p - c|^2 = d^2 is linear in (c, |c|^2): 2 p.c - |c|^2 = |p|^2 - d^2 (centred for conditioning)
    matrix = np.concatenate([2 * centred, -np.ones((len(samples), 1))], -1)
    rhs = np.sum(centred**2, -1) - distances**2
    solution = np.linalg.lstsq(matrix, rhs, rcond=None)[0]
    return mean + solution[:2]


class ReacherReferencePolicy:
    """Call ``reset()`` at each new meta-episode (new task), then ``act(obs)`` every step."""

    def __init__(
        self,
        num_goals: int,
        sub_episode_length: int,
        goal_radius: float = GOAL_RADIUS,
        control_cost_weight: float = CONTROL_COST_WEIGHT,
    ):
        self.num_goals = num_goals
        self.sub_episode_length = sub_episode_length
        self.goal_radius = goal_radius
        self.control_cost_weight = control_cost_weight
        start = forward_kinematics(START_JOINT_ANGLES)
        self.path = search_path(math.atan2(start[1], start[0]))
        assert GOAL_DISC_RADIUS < SPIRAL_OUTER + GOAL_RADIUS  # the outer turn reaches the disc's rim
        self.reset()

    def reset(self) -> None:
        self.entry_points: list[np.ndarray | None] = [None] * (self.num_goals - 1)
        self.last_goal_samples: list[tuple[float, float, float]] = []
        self.last_goal_centre: np.ndarray | None = None
        self.path_index = 0
        self.steps = 0
        self._start_sub_episode()

    def _start_sub_episode(self) -> None:
        self.joint_angles = np.array(START_JOINT_ANGLES, dtype=np.float64)
        self.goals_reached = 0
        self.previous_action = np.zeros(2)
        self.probe_phase = 0.0

    def act(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        fingertip, joint_velocities, reward = obs[:2], obs[2:4], float(obs[4])
        if self.steps % self.sub_episode_length == 0:
            self._start_sub_episode()
        else:
            self.joint_angles = self.joint_angles + TIMESTEP * joint_velocities
            goal_reward = reward + self.control_cost_weight * float(self.previous_action @ self.previous_action)
            if goal_reward > GOAL_REWARD_SEEN:
                self._goal_paid(fingertip, goal_reward)
        self.steps += 1
        target = self._target(fingertip)
        desired = inverse_kinematics(target, self.joint_angles)
        torque = PROPORTIONAL_GAIN * (desired - self.joint_angles) - DERIVATIVE_GAIN * joint_velocities
        self.previous_action = np.clip(torque, -1.0, 1.0).astype(np.float32).astype(np.float64)
        return self.previous_action.astype(np.float32)

    def _goal_paid(self, fingertip: np.ndarray, goal_reward: float) -> None:
        if self.goals_reached < self.num_goals - 1:
            if self.entry_points[self.goals_reached] is None:
                self.entry_points[self.goals_reached] = fingertip.copy()
            self.goals_reached += 1
            return
        distance = self.goal_radius * (1.0 - goal_reward)
        if self.last_goal_centre is None:
            self.last_goal_samples.append((float(fingertip[0]), float(fingertip[1]), distance))
            self.last_goal_centre = locate_centre(self.last_goal_samples)

    def _target(self, fingertip: np.ndarray) -> np.ndarray:
        if self.goals_reached < self.num_goals - 1:
            known = self.entry_points[self.goals_reached]
            return known if known is not None else self._search_target(fingertip)
        if self.last_goal_centre is not None:
            return self.last_goal_centre
        if self.last_goal_samples:  # inside the last goal: circle the best point until the centre is located
            best = min(self.last_goal_samples, key=lambda sample: sample[2])
            self.probe_phase += 1.0
            return np.array(best[:2]) + PROBE_RADIUS * np.array((math.cos(self.probe_phase), math.sin(self.probe_phase)))
        return self._search_target(fingertip)

    def _search_target(self, fingertip: np.ndarray) -> np.ndarray:
        target = self.path[self.path_index]
        if np.linalg.norm(fingertip - target) < MAX_LAG:
            stride = max(1, round(SEARCH_SPEED * TIMESTEP / 0.002))
            self.path_index = (self.path_index + stride) % len(self.path)
        return self.path[self.path_index]


def reference_policy_returns(num_goals: int, num_tasks: int = 20, seed: int = 12345) -> np.ndarray:
    """f64[num_tasks, K]: per-sub-episode returns of the policy on held-out tasks drawn from ``seed``."""
    env = MetaEpisode(ReacherN(num_goals))
    returns, _ = scripted_returns(env, ReacherReferencePolicy(num_goals, env.sub_episode_length), num_tasks, seed)
    return returns
