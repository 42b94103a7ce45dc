"""Rooms-N's task in the meta-episode pictures: the floor plan, the numbered goal corners and the start cell."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.envs.families.rooms.env import ROOM_SIZE, START_CELL, Rooms, goal_cells, is_floor

PATH_SPREAD = 0.12  # cells between the sub-episodes' paths, so that a path retraced later leaves the earlier visible


def draw_task(axes, env: Rooms, task) -> None:
    from matplotlib.patches import Rectangle  # matplotlib only when a task is drawn (the registry loads this module)

    # a cycle: viz.trajectories imports envs, whose registry loads spec.py, which imports this module
    from mamba_rl.viz.trajectories import TASK_COLOUR

    floor = np.array([[bool(is_floor(np.array([x, y]), env.num_rooms)) for x in range(env.width)]
                      for y in range(ROOM_SIZE)])  # [y, x]
    shade = np.where(floor, 1.0, 0.3)[..., None].repeat(3, axis=-1)
    axes.imshow(shade, origin="lower", extent=(-0.5, env.width - 0.5, -0.5, ROOM_SIZE - 0.5), interpolation="nearest")
    for index, (x, y) in enumerate(np.asarray(goal_cells(jnp.asarray(task.goal_corners)))):
        axes.add_patch(Rectangle((x - 0.5, y - 0.5), 1.0, 1.0, color=TASK_COLOUR, alpha=0.6,
                                 label="goal cells (numbered: the order they pay)" if index == 0 else None))
        axes.text(x, y, str(index + 1), ha="center", va="center", fontsize=9, color="saddlebrown")
    axes.text(*START_CELL, "S", ha="center", va="center", fontsize=9, color="black")
    # legend entries for what the image and the text draw (artists without data: the legend only)
    axes.plot([], [], marker="$S$", markersize=7, color="black", linestyle="none", label="start cell")
    axes.add_patch(Rectangle((0, 0), 0, 0, color=str(0.3), label="wall"))
    axes.set_xlim(-0.5, env.width - 0.5)
    axes.set_ylim(-0.5, ROOM_SIZE - 0.5)
    axes.set_xticks([])
    axes.set_yticks([])
    axes.set_xlabel("x (cell)")
    axes.set_ylabel("y (cell)")


def position(env_state) -> jax.Array:
    return env_state.cell.astype(jnp.float32)


def figure_size(env: Rooms) -> tuple[float, float]:
    return (0.45 * env.width + 0.8, 2.6)


def policy_kwargs(env: Rooms) -> dict:
    return {"num_rooms": env.num_rooms}
