"""`mamba-rl envs --show HumanoidDir`: one meta-episode of the scripted humanoid policy, seen from above.

The picture: the humanoid's centre of mass (COM) in the floor plane, step by step, sub-episode 1 in red and
2 in green (``o`` its start, ``x`` its end), and the hidden direction as a gold arrow (a direction only: it is
drawn across the view, which is zoomed on the COM paths). An inset
shows the humanoid rendered at the end of the meta-episode (left out where there is no headless OpenGL). The
scripted policy only stands (``mamba_rl.envs.families.humanoid_dir.policy``), so the COM paths are short sways.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from matplotlib.figure import Figure

from mamba_rl.envs.families.humanoid_dir.env import HumanoidDir
from mamba_rl.envs.families.humanoid_dir.policy import HumanoidReferencePolicy
from mamba_rl.envs.meta import MetaEpisode
from mamba_rl.viz.trajectories import TASK_COLOUR, draw_sub_episode_path

_INSET_SIZE = 128  # pixels of the rendered frame


class _RecordCentreOfMass(gymnasium.Wrapper):
    """Keeps the COM after every reset and step of the inner env (``MetaEpisode`` resets it inside a step)."""

    def __init__(self, env: gymnasium.Env):
        super().__init__(env)
        self.paths: list[list[np.ndarray]] = []  # one list of f64[2] per sub-episode, its start first

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.paths.append([info["com_xy"].copy()])
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.paths[-1].append(info["com_xy"].copy())
        return obs, reward, terminated, truncated, info


def run_meta_episode(seed: int) -> dict[str, Any]:
    """The scripted policy's meta-episode on the held-out task drawn from ``np.random.default_rng(seed)``."""
    humanoid = HumanoidDir(render_size=_INSET_SIZE)
    recorder = _RecordCentreOfMass(humanoid)
    env = MetaEpisode(recorder)
    policy = HumanoidReferencePolicy()
    task = env.sample_task(np.random.default_rng(seed))
    obs, info = env.reset(seed=seed, options={"task": task})
    sub_episode_returns = np.zeros(env.num_sub_episodes)
    done = False
    while not done:
        sub_episode = info["sub_episode"]
        obs, reward, _, done, info = env.step(policy.act(obs))
        sub_episode_returns[sub_episode] += reward
    try:
        frame = humanoid.render()  # uint8[128, 128, 3]
    except RuntimeError:
        frame = None
    env.close()
    return {
        "task": float(task),
        "paths": [np.stack(path) for path in recorder.paths],  # f64[steps + 1, 2] per sub-episode
        "sub_episode_returns": sub_episode_returns,
        "frame": frame,
    }


def draw(env_id: str, seed: int, path: Path, name: str | None = None) -> dict[str, Any]:
    """Run and draw the scripted meta-episode of held-out task ``seed``; save the PNG at ``path``, titled ``name``
    (the id's alias; default ``env_id``)."""
    episode = run_meta_episode(seed)
    path = draw_episode(episode, name or env_id, path, who="scripted policy (stands)")
    return {"path": path, "seed": seed, "return": float(episode["sub_episode_returns"].sum()),
            "sub_episode_returns": episode["sub_episode_returns"].tolist()}


def draw_episode(episode: dict[str, Any], env_id: str, path: Path, who: str) -> Path:
    """Save the picture of a meta-episode in ``run_meta_episode``'s format (any policy's: ``who`` names it in
    the title) at ``path``; returns the path."""
    total = float(episode["sub_episode_returns"].sum())
    figure = Figure(figsize=(4.6, 4.4))
    axes = figure.add_subplot()
    trails = episode["paths"]
    extent = np.concatenate(trails)
    centre = (extent.max(0) + extent.min(0)) / 2
    half_span = max(0.05, 0.6 * float((extent.max(0) - extent.min(0)).max()))  # zoomed on the COM paths
    direction = np.array([np.cos(episode["task"]), np.sin(episode["task"])])
    tail = centre - 0.55 * half_span * direction  # the arrow shows a direction only: drawn across the view
    axes.annotate(
        "", xy=tuple(centre + 0.75 * half_span * direction), xytext=tuple(tail),
        arrowprops={"arrowstyle": "-|>", "color": TASK_COLOUR, "linewidth": 2.5, "alpha": 0.8},
    )
    axes.plot([], [], color=TASK_COLOUR, linewidth=2.5, label=f"hidden direction {np.degrees(episode['task']):.0f} deg")
    for k, trail in enumerate(trails):
        label = f"sub-episode {k + 1}: return {episode['sub_episode_returns'][k]:.1f} ({len(trail) - 1} steps)"
        draw_sub_episode_path(axes, trail, k, len(trails), label)
    axes.set_xlim(centre[0] - half_span, centre[0] + half_span)
    axes.set_ylim(centre[1] - half_span, centre[1] + half_span)
    axes.set_aspect("equal")
    axes.set_xlabel("x (m)", fontsize=8)
    axes.set_ylabel("y (m)", fontsize=8)
    axes.tick_params(labelsize=7)
    axes.set_title(f"{env_id}, {who}: return {total:.1f}\ncentre of mass seen from above",
                   fontsize=9)
    axes.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=1, fontsize=7, frameon=False)
    if episode["frame"] is not None:
        corner = (0.0 if direction[0] > 0 else 0.7, 0.0 if direction[1] > 0 else 0.7)  # away from the arrowhead
        inset = axes.inset_axes((*corner, 0.3, 0.3))
        inset.imshow(episode["frame"])
        inset.set_xticks([])
        inset.set_yticks([])
        inset.set_xlabel("last step", fontsize=6, labelpad=1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=80, bbox_inches="tight", format="png")
    return path


# ----------------------------------------------------------------------------------------------
# A trained policy's meta-episode (`mamba-rl eval --show`, viz/policy_pictures.py)
# ----------------------------------------------------------------------------------------------


def centre_of_mass(env: gymnasium.Env, obs: Any, info: dict) -> np.ndarray:
    """Where the agent is after an inner reset or step: its centre of mass (x, y)."""
    return np.asarray(info["com_xy"], np.float64)


def draw_trained(episode: dict[str, Any], path: Path, who: str) -> Path:
    """The picture of a recorded meta-episode (``policy_meta_episode``)."""
    drawn = {"task": float(episode["task"]), "paths": episode["paths"], "frame": episode["rendered"],
             "sub_episode_returns": np.asarray(episode["sub_episode_returns"])}
    return draw_episode(drawn, episode["env_id"], path, who=who)
