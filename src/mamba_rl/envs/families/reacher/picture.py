"""`mamba-rl envs --show` for Reacher-N (``mamba_rl/Reacher{N}-v0``) and the visual Reacher (``VisualReacher``).

``draw(env_id, seed, path)`` runs the scripted reference policy (``reacher_policy.ReacherReferencePolicy``) for
one meta-episode on the held-out task ``env.sample_task(np.random.default_rng(seed))`` and saves a top-down
picture of the arena: the fingertip's path in each sub-episode (1 red, 2 green, 3 blue; start ``o``, end ``x``;
earlier sub-episodes drawn wider, so a path retraced later leaves the earlier one visible), the goal disc of
radius 0.195 (dashed) and the arm's reach (dotted), the arm at its start pose, and the hidden goals in gold at
their goal radius (numbered in the order they pay when N >= 2). The visual Reacher's policy reads the state
that the env exposes (``info["state"]``), since it cannot read images; its picture also shows one 64 x 64
observation, as the agent sees it.

The inner env is stepped directly (with the meta-episode features [last reward, t / H] appended to the
state, as ``MetaEpisode`` would), so that the path keeps each sub-episode's last fingertip position.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from mamba_rl.envs.families.reacher.env import FOREARM_LENGTH, GOAL_DISC_RADIUS, START_JOINT_ANGLES, UPPER_ARM_LENGTH
from mamba_rl.envs.families.reacher.policy import ReacherReferencePolicy, forward_kinematics
from mamba_rl.viz.trajectories import TASK_COLOUR, draw_sub_episode_path

_VIEW_HALF_WIDTH = 0.27  # metres shown either side of the shoulder (the arm reaches 0.24)


def scripted_reacher_meta_episode(env_id: str, seed: int) -> dict[str, Any]:
    """One meta-episode of the scripted policy on ``env_id``'s held-out task ``seed``.

    Returns a dict: env (the unwrapped env), task f32[N, 2], paths (a list of K arrays f64[T + 1, 2]: the
    fingertip at the sub-episode's start and after each step), sub_episode_returns f64[K], return, and for an
    image env ``image`` (uint8[64, 64, 3], the observation halfway through the last sub-episode) and
    ``image_step`` (its step in the meta-episode).
    """
    import mamba_rl.envs  # noqa: F401  (registers the ids)

    env = gymnasium.make(env_id).unwrapped
    T, K = env.sub_episode_length, env.num_sub_episodes
    horizon = T * K
    policy = ReacherReferencePolicy(env.num_goals, T, env.goal_radius, env.control_cost_weight)
    task = env.sample_task(np.random.default_rng(seed))
    env.set_task(task)
    image_step = (K - 1) * T + T // 2
    paths, returns, image = [], np.zeros(K), None
    t, last_reward = 0, 0.0
    for k in range(K):
        obs, info = env.reset(seed=seed if k == 0 else None)
        state = info.get("state", obs)  # the visual Reacher's observation is an image: it exposes the state
        path = [state[:2].astype(np.float64)]
        for _ in range(T):
            action = policy.act(np.concatenate([state, [last_reward, t / horizon]]).astype(np.float32))
            obs, reward, _, _, info = env.step(action)
            state = info.get("state", obs)
            t += 1
            last_reward = float(reward)
            returns[k] += last_reward
            path.append(state[:2].astype(np.float64))
            if t == image_step and "state" in info:
                image = obs
        paths.append(np.array(path))
    env.close()
    episode = {"env": env, "task": np.asarray(task), "paths": paths, "sub_episode_returns": returns,
               "return": float(returns.sum())}
    if image is not None:
        episode.update(image=image, image_step=image_step)
    return episode


def draw(env_id: str, seed: int, path: Path, name: str | None = None) -> dict[str, Any]:
    """Run and draw ``env_id``'s scripted meta-episode on held-out task ``seed``; save a PNG at ``path``, titled
    ``name`` (the id's alias; default ``env_id``).

    Returns ``{"path", "seed", "return", "sub_episode_returns"}``.
    """
    episode = scripted_reacher_meta_episode(env_id, seed)
    path = draw_episode(episode, name or env_id, path)
    return {"path": path, "seed": seed, "return": episode["return"],
            "sub_episode_returns": [float(r) for r in episode["sub_episode_returns"]]}


def draw_episode(episode: dict[str, Any], env_id: str, path: Path, who: str = "scripted policy") -> Path:
    """Save the picture of a meta-episode in ``scripted_reacher_meta_episode``'s format (any policy's: ``who``
    names it in the title) at ``path``; returns the path."""
    with_image = "image" in episode
    figure = Figure(figsize=(7.4 if with_image else 4.4, 4.8))
    if with_image:
        grid = figure.add_gridspec(1, 2, width_ratios=(1.0, 0.7), wspace=0.1)
        axes = figure.add_subplot(grid[0])
        _draw_observation(figure.add_subplot(grid[1]), episode)
    else:
        axes = figure.add_subplot()
    _draw_arena(axes, episode)
    _draw_paths(axes, episode)
    axes.set_title(f"{env_id}, {who}: return {episode['return']:.1f}", fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=80, bbox_inches="tight", format="png")
    return path


def _draw_arena(axes, episode: dict[str, Any]) -> None:
    angles = np.linspace(0.0, 2 * np.pi, 400)
    reach = UPPER_ARM_LENGTH + FOREARM_LENGTH
    axes.plot(reach * np.cos(angles), reach * np.sin(angles), color="0.75", linestyle=":", linewidth=1,
              label=f"the arm's reach ({reach:g} m)")
    axes.plot(GOAL_DISC_RADIUS * np.cos(angles), GOAL_DISC_RADIUS * np.sin(angles), color="0.55",
              linestyle="--", linewidth=1, label=f"where goals are drawn (radius {GOAL_DISC_RADIUS:g} m)")
    env, goals = episode["env"], episode["task"]
    goal_label = "goal" if len(goals) == 1 else "goals (numbered: the order they pay)"
    for index, goal in enumerate(goals):
        axes.add_patch(Circle(tuple(goal), env.goal_radius, color=TASK_COLOUR, alpha=0.55, linewidth=0,
                              label=f"{goal_label}, radius {env.goal_radius:g} m" if index == 0 else None))
        if len(goals) > 1:
            axes.text(*goal, str(index + 1), ha="center", va="center", fontsize=9, color="saddlebrown",
                      fontweight="bold", zorder=5)  # above the paths, which often end on the goal
    shoulder, wrist = START_JOINT_ANGLES
    elbow = UPPER_ARM_LENGTH * np.array([np.cos(shoulder), np.sin(shoulder)])
    arm = np.stack([np.zeros(2), elbow, forward_kinematics(START_JOINT_ANGLES)])
    axes.plot(arm[:, 0], arm[:, 1], color="0.35", linewidth=2.5, solid_capstyle="round", alpha=0.6,
              label="arm at its start pose")
    axes.plot(0.0, 0.0, marker="s", markersize=5, color="black", linestyle="none", label="shoulder")
    axes.set_xlim(-_VIEW_HALF_WIDTH, _VIEW_HALF_WIDTH)
    axes.set_ylim(-_VIEW_HALF_WIDTH, _VIEW_HALF_WIDTH)
    axes.set_aspect("equal")
    axes.set_xlabel("x (m)", fontsize=8)
    axes.set_ylabel("y (m)", fontsize=8)
    axes.tick_params(labelsize=7)


def _draw_paths(axes, episode: dict[str, Any]) -> None:
    paths = episode["paths"]
    for k, trail in enumerate(paths):
        label = f"sub-episode {k + 1}: return {episode['sub_episode_returns'][k]:.1f}"
        draw_sub_episode_path(axes, trail, k, len(paths), label, base_width=1.0)
    axes.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, fontsize=7, frameon=False)


def _draw_observation(axes, episode: dict[str, Any]) -> None:
    image = episode["image"]
    axes.imshow(image, interpolation="nearest")
    T = episode["env"].sub_episode_length
    step = episode["image_step"]
    axes.set_title(f"the agent's view, {image.shape[0]}x{image.shape[1]}\n"
                   f"(sub-episode {step // T + 1}, step {step % T}): no goal drawn", fontsize=8)
    axes.set_xticks([])
    axes.set_yticks([])


# ----------------------------------------------------------------------------------------------
# A trained policy's meta-episode (`mamba-rl eval --show`, viz/policy_pictures.py)
# ----------------------------------------------------------------------------------------------


def fingertip(env: gymnasium.Env, obs: Any, info: dict) -> np.ndarray:
    """Where the agent is after an inner reset or step: the fingertip (the visual Reacher keeps its state in info)."""
    return np.asarray(info.get("state", obs), np.float64)[:2]


def draw_trained(episode: dict[str, Any], path: Path, who: str) -> Path:
    """The picture of a recorded meta-episode (``policy_meta_episode``), with the agent's view halfway through the
    last sub-episode for the visual Reacher."""
    drawn = {key: episode[key] for key in ("paths", "sub_episode_returns", "return")}
    drawn.update(env=episode["inner"], task=np.asarray(episode["task"]))
    if episode["frames"] is not None:
        T, K = episode["inner"].sub_episode_length, len(episode["paths"])
        drawn["image_step"] = min((K - 1) * T + T // 2, len(episode["frames"]) - 1)
        drawn["image"] = episode["frames"][drawn["image_step"]]
    return draw_episode(drawn, episode["env_id"], path, who=who)
