"""Escape Room's task in the meta-episode pictures: the round wall and the door in it."""

from __future__ import annotations

import numpy as np

from mamba_rl.envs.families.escape_room.env import DOOR_WIDTH, ROOM_RADIUS, EscapeRoom


def draw_task(axes, env: EscapeRoom, task) -> None:
    # a cycle: viz.trajectories imports envs, whose registry loads spec.py, which imports this module
    from mamba_rl.viz.trajectories import TASK_COLOUR, WALL_COLOUR

    angles = np.linspace(-np.pi, np.pi, 400)
    axes.plot(ROOM_RADIUS * np.cos(angles), ROOM_RADIUS * np.sin(angles), color=WALL_COLOUR, linewidth=2.5,
              label=f"wall (radius {ROOM_RADIUS:g})")
    half_width = float(DOOR_WIDTH) / 2
    door = np.linspace(float(task.door_angle) - half_width, float(task.door_angle) + half_width, 50)
    axes.plot(np.cos(door), np.sin(door), color=TASK_COLOUR, linewidth=5, solid_capstyle="butt",
              label="goal: the door (reward 1 outside)")
    axes.set_xlim(-1.5, 1.5)
    axes.set_ylim(-1.5, 1.5)
    axes.set_xlabel("x")
    axes.set_ylabel("y")


def figure_size(env) -> tuple[float, float]:
    return (4.2, 4.2)
