"""`mamba-rl envs --show PandaReacher`: the scripted policy's meta-episode seen from above.

The picture: the end-effector's (x, y) path in each sub-episode (1 red, 2 green, 3 blue; earlier ones wider,
each from ``o`` to ``x``), the goal half circle (dashed) and the hidden goal with its reward ball (0.05) in
gold; beside it the last 64x64 observation (the status bar at its bottom is green: that step paid).
The paths are the end-effector's real positions, read from the simulator after each step.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from mamba_rl.envs.families.panda_reacher.policy import PandaReferencePolicy, run_meta_episode
from mamba_rl.envs.families.panda_reacher.env import GOAL_CENTRE, GOAL_CIRCLE_RADIUS, PandaReacher, sample_goal
from mamba_rl.viz.trajectories import TASK_COLOUR, draw_sub_episode_path


def draw(env_id: str, seed: int, path: Path, dpi: int = 80, name: str | None = None) -> dict[str, Any]:
    """Run the reference policy for one meta-episode on the goal drawn from ``np.random.default_rng(seed)``
    and save its picture at ``path``, titled ``name`` (the id's alias; default ``env_id``); returns ``{"path",
    "seed", "return", "sub_episode_returns"}``."""
    env = PandaReacher()
    try:
        goal = sample_goal(np.random.default_rng(seed))
        episode = run_meta_episode(env, PandaReferencePolicy(), goal)
    finally:
        env.close()
    sub_episode_returns = [float(r) for r in episode["rewards"].sum(-1)]
    path = draw_episode(name or env_id, goal, env.goal_radius, list(episode["positions"]), sub_episode_returns,
                        episode["final_observation"], path, dpi=dpi)
    return {"path": path, "seed": seed, "return": float(sum(sub_episode_returns)),
            "sub_episode_returns": sub_episode_returns}


def draw_episode(env_id: str, goal: np.ndarray, goal_radius: float, positions: list[np.ndarray],
                 sub_episode_returns: list[float], final_observation: np.ndarray, path: Path,
                 who: str = "scripted policy", dpi: int = 80) -> Path:
    """Save the picture of one meta-episode (any policy's: ``who`` names it in the title): ``positions`` one
    f64[steps + 1, 3] end-effector path per sub-episode, ``final_observation`` the last 64x64 image."""
    total = float(sum(sub_episode_returns))
    figure = Figure(figsize=(6.6, 4.1))
    axes, image_axes = figure.subplots(1, 2, gridspec_kw={"width_ratios": (1.45, 1.0)})
    angles = np.linspace(-0.5 * np.pi, 0.5 * np.pi, 200)
    centre_x, centre_y, _ = GOAL_CENTRE
    axes.plot(centre_x + GOAL_CIRCLE_RADIUS * np.cos(angles), centre_y + GOAL_CIRCLE_RADIUS * np.sin(angles),
              color="0.6", linestyle="--", linewidth=1)
    axes.add_patch(Circle((float(goal[0]), float(goal[1])), goal_radius, color=TASK_COLOUR, alpha=0.5))
    axes.plot(goal[0], goal[1], marker="*", markersize=9, color="darkgoldenrod", linestyle="none")
    num_sub = len(sub_episode_returns)
    for k in range(num_sub):
        trail = positions[k]  # f64[T + 1, 3]
        draw_sub_episode_path(axes, trail, k, num_sub, f"sub-episode {k + 1}: return {sub_episode_returns[k]:.0f}")
    axes.annotate("robot base (x = -0.6)", xy=(-0.048, -0.185), xytext=(0.05, -0.185), fontsize=7, color="0.35",
                  va="center", arrowprops={"arrowstyle": "->", "color": "0.5"})
    axes.set_xlim(-0.05, 0.26)
    axes.set_ylim(-0.21, 0.21)
    axes.set_aspect("equal")
    axes.set_xlabel("x (m)", fontsize=8)
    axes.set_ylabel("y (m)", fontsize=8)
    axes.tick_params(labelsize=7)
    axes.set_title("end-effector from above", fontsize=8)
    figure.legend(loc="upper center", bbox_to_anchor=(0.5, 0.03), ncol=min(num_sub, 3), fontsize=7, frameon=False)
    image_axes.imshow(final_observation, interpolation="nearest")
    image_axes.set_xticks([])
    image_axes.set_yticks([])
    image_axes.set_title("last observation, 64x64\n(green bar: reward 1)", fontsize=8)
    figure.suptitle(f"{env_id}, {who}: return {total:.0f}", fontsize=10)

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi, bbox_inches="tight", format="png")
    return path


# ----------------------------------------------------------------------------------------------
# A trained policy's meta-episode (`mamba-rl eval --show`, viz/policy_pictures.py)
# ----------------------------------------------------------------------------------------------


def end_effector(env, obs: Any, info: dict) -> np.ndarray:
    """Where the agent is after an inner reset or step: the end-effector."""
    return np.asarray(env.unwrapped.end_effector_position(), np.float64)


def draw_trained(episode: dict[str, Any], path: Path, who: str) -> Path:
    """The picture of a recorded meta-episode (``policy_meta_episode``), with the agent's last view."""
    return draw_episode(episode["env_id"], np.asarray(episode["task"]), episode["inner"].goal_radius,
                        episode["paths"], list(episode["sub_episode_returns"]), episode["frames"][-1], path, who=who)
