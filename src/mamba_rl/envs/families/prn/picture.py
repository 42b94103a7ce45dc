"""PRN's task in the meta-episode pictures: the goal half circle, the goal disc and the start (PRN-Wind's too)."""

from __future__ import annotations

import jax
import numpy as np

from mamba_rl.envs.families.prn.env import PointRobotNavigation


def draw_task(axes, env: PointRobotNavigation, task) -> None:
    from matplotlib.patches import Circle  # matplotlib only when a task is drawn (the registry loads this module)

    # a cycle: viz.trajectories imports envs, whose registry loads spec.py, which imports this module
    from mamba_rl.viz.trajectories import TASK_COLOUR

    angles = np.linspace(0.0, np.pi, 200)
    axes.plot(np.cos(angles), np.sin(angles), color="0.6", linestyle="--", linewidth=1,
              label="where goals are drawn (the half circle)")
    axes.add_patch(Circle(tuple(task.goal), env.goal_radius, color=TASK_COLOUR, alpha=0.5,
                          label=f"goal (radius {env.goal_radius:g})"))
    axes.plot(*task.goal, marker="*", markersize=8, color="darkgoldenrod", linestyle="none")
    axes.plot(0.0, 0.0, marker="s", markersize=4, color="black", linestyle="none", label="start (the origin)")
    axes.set_xlim(-1.4, 1.4)
    axes.set_ylim(-0.4, 1.4)
    axes.set_xlabel("x")
    axes.set_ylabel("y")


def position(env_state) -> jax.Array:
    return env_state.position


def figure_size(env) -> tuple[float, float]:
    return (4.2, 3.4)


def no_extra_kwargs(env) -> dict:
    return {}
