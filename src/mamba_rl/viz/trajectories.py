"""One meta-episode of a family's scripted reference policy, and its picture in the paper's Figure 1 style.

The rollout is a jitted scan over the H = K * T steps of the functional env. The policy's observation gets
the meta-episode features from ``augment_observation`` (reward of the last transition, then t / H), so it
sees what ``MetaEpisodeFn`` would show it. The env is stepped directly rather than through ``MetaEpisodeFn``
because the meta step replaces the position reached by a sub-episode's last step with the next sub-episode's
start, and the picture needs that position. The scripted families never terminate early, so sub-episode k
is steps k*T .. (k+1)*T - 1.

The picture: the task (each family draws its own: ``ScriptedPicture.draw_task`` in its ``picture.py``) and
the trajectory, sub-episode 1 in red, 2 in green, 3 in blue (further ones in further colours), each
sub-episode's return in the legend and the total in the title, titled by the env's alias (``Rooms-3``, never
``mamba_rl/Rooms3-v0``). The legend also names the task's marks (the goal, the start) and the axes say what the
coordinates are, so that a picture reads without the docs. Earlier sub-episodes are drawn with wider lines, a
path that retraces an earlier one is dashed (then dotted, dash-dotted), and Rooms paths are slightly offset from
each other (``ScriptedPicture.path_spread``), so that a path retraced in a later sub-episode leaves the earlier
one visible.

Every picture, scripted or trained, is drawn on the task ``sample_tasks(1, seed)[0]`` with ``seed`` defaulting
to ``PICTURE_TASK_SEED``: the first task of the held-out set that `mamba-rl eval` scores runs on. So the
scripted policy's picture and any trained run's picture of one env show the same goal, door or layout.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from mamba_rl.envs.core import FunctionalEnv, jax_key_from_rng, to_numpy_tree
from mamba_rl.envs.family import FamilySpec, ScriptedPicture, load_target
from mamba_rl.envs.families import family_specs
from mamba_rl.envs.meta import augment_observation
from mamba_rl.envs.registry import alias_of, canonical_id, family_of, make_functional
from mamba_rl.evaluate import HELD_OUT_SEED

SUB_EPISODE_COLOURS = (
    "tab:red", "tab:green", "tab:blue", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan",
    "tab:orange", "tab:gray",
)
TASK_COLOUR = "gold"  # goals and doors: not a sub-episode colour, so the task never reads as a trajectory
WALL_COLOUR = "0.3"
MARKER_COLOUR = "0.35"  # the legend's start / end markers: they stand for every sub-episode's colour
PATH_GID = "sub-episode path"  # tags the path lines, so that a later path can tell that it retraces one
# A retracing path's style, by how many earlier paths it retraces: the gaps show the wider path under it.
RETRACE_LINESTYLES = ((0, (5.0, 2.5)), (0, (1.0, 1.5)), (0, (6.0, 2.0, 1.0, 2.0)))
RETRACE_END_MARKERS = ("+", "1", "4")  # distinct from the first path's "x" where both end on the same spot
RETRACE_TOLERANCE = 0.03  # a point retraces a path within this fraction of the paths' extent
RETRACE_SHARE = 0.75  # a path retraces another when this share of its length does (a common end alone does not)
PICTURE_TASK_SEED = HELD_OUT_SEED  # scripted and trained pictures: the first task of `mamba-rl eval`'s set


def scripted_family(env: FunctionalEnv) -> FamilySpec | None:
    """The record of the built-in family whose functional env ``env`` is, if it has a scripted picture."""
    return next((spec for spec in family_specs() if spec.scripted is not None and type(env) is spec.make), None)


# ----------------------------------------------------------------------------------------------
# Rollout
# ----------------------------------------------------------------------------------------------


def _rollout(env: FunctionalEnv, family: ScriptedPicture, task: Any, key: jax.Array):
    """Pure: ``(positions f32[H, 2] after each step, start_positions f32[K, 2], rewards f32[H])``."""
    T, K = env.sub_episode_length, env.num_sub_episodes
    H = T * K
    extra = family.extra_kwargs(env)
    policy = functools.partial(family.policy, sub_episode_length=T, **extra)
    reset_key, steps_key = jax.random.split(key)
    reset_keys = jax.random.split(reset_key, K)

    def one_step(carry, inputs):
        env_state, last_reward, policy_state = carry
        t, step_key = inputs
        fresh_state = env.reset(reset_keys[t // T], task)
        env_state = jax.tree_util.tree_map(
            lambda fresh, kept: jnp.where(t % T == 0, fresh, kept), fresh_state, env_state
        )
        obs = augment_observation(env.observe(env_state), last_reward, t, H, True, True)
        action_key, env_key = jax.random.split(step_key)
        action, policy_state = policy(policy_state, obs, action_key)
        start_position = family.position(env_state)
        env_state, reward, _ = env.step(env_key, env_state, action, task)
        reward = jnp.asarray(reward, jnp.float32)
        return (env_state, reward, policy_state), (start_position, family.position(env_state), reward)

    carry = (env.reset(reset_keys[0], task), jnp.array(0.0, jnp.float32), family.policy_init(**extra))
    inputs = (jnp.arange(H, dtype=jnp.int32), jax.random.split(steps_key, H))
    _, (start_positions, positions, rewards) = jax.lax.scan(one_step, carry, inputs)
    return positions, start_positions[::T], rewards


def scripted_env_ids() -> list[str]:
    """The registered aliases and ids that have a scripted reference policy (e.g. 'PRN', 'mamba_rl/PRN-v0')."""
    return [name for spec in family_specs() if spec.scripted is not None
            for env_id in spec.ids for name in (env_id.alias, env_id.gym_id)]


def _resolve(env_id: str, env_kwargs: dict) -> tuple[FunctionalEnv, FamilySpec]:
    family = family_of(env_id)
    if family is None or family.scripted is None:
        ids = scripted_env_ids()
        pairs = ", ".join(f"{alias} ({gym_id})" for alias, gym_id in zip(ids[::2], ids[1::2]))
        raise ValueError(f"no scripted reference policy for environment id {env_id!r}; ids with one: {pairs}")
    return make_functional(env_id, **env_kwargs), family


def scripted_meta_episode(env_id: str, seed: int = PICTURE_TASK_SEED, **env_kwargs: Any) -> dict[str, Any]:
    """Run the family's scripted reference policy for one meta-episode of one held-out task.

    The task is ``FunctionalVectorEnv(...).sample_tasks(1, seed)[0]`` (by default the task a trained run's
    picture shows, ``policy_pictures.held_out_task``); the same seed also drives the env's
    randomness (wind, Escape Room starts). ``env_kwargs`` go to the env's constructor. Returns a dict:
    env_id, family, env (the FunctionalEnv), task (numpy), seed, sub_episode_length (T), num_sub_episodes (K),
    positions f32[H, 2] (after each step; Rooms: the cell), start_positions f32[K, 2], sub_episode int[H]
    (0..K-1), rewards f32[H], sub_episode_returns f64[K] and return (their sum).
    """
    env, family = _resolve(env_id, env_kwargs)
    rng = np.random.default_rng(seed)
    task = env.sample_task(jax_key_from_rng(rng))  # the same draw as sample_tasks(1, seed)
    episode_key = jax_key_from_rng(rng)
    rollout = jax.jit(functools.partial(_rollout, env, family.scripted))
    positions, start_positions, rewards = rollout(task, episode_key)
    T, K = env.sub_episode_length, env.num_sub_episodes
    rewards = np.asarray(rewards)
    sub_episode_returns = rewards.astype(np.float64).reshape(K, T).sum(axis=1)
    return {
        "env_id": env_id,
        "family": family.title,
        "env": env,
        "task": to_numpy_tree(task),
        "seed": seed,
        "sub_episode_length": T,
        "num_sub_episodes": K,
        "positions": np.asarray(positions),
        "start_positions": np.asarray(start_positions),
        "sub_episode": np.repeat(np.arange(K), T),
        "rewards": rewards,
        "sub_episode_returns": sub_episode_returns,
        "return": float(sub_episode_returns.sum()),
    }


# ----------------------------------------------------------------------------------------------
# Picture
# ----------------------------------------------------------------------------------------------


def _distances_to_path(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """The distance of each point f[n, 2] to the polyline ``path`` f[m, 2] (to its segments, not only its vertices,
    so that a path sampled at other steps along the same line still counts as on it)."""
    if len(path) == 1:
        return np.linalg.norm(points - path[0], axis=-1)
    starts, ends = path[:-1], path[1:]  # [m - 1, 2]
    along = ends - starts
    squared = np.maximum((along**2).sum(-1), 1e-24)
    fraction = np.clip(((points[:, None] - starts[None]) * along[None]).sum(-1) / squared, 0.0, 1.0)  # [n, m - 1]
    nearest = starts[None] + fraction[..., None] * along[None]
    return np.linalg.norm(points[:, None] - nearest, axis=-1).min(axis=1)


def _evenly_along(path: np.ndarray, count: int = 200) -> np.ndarray:
    """``count`` points spaced evenly by distance along ``path`` f[m, 2] (the path itself where it does not move):
    steps spent standing still (on a goal) would otherwise outweigh the way there."""
    lengths = np.linalg.norm(np.diff(path, axis=0), axis=-1)
    if len(path) < 2 or lengths.sum() <= 0:
        return path
    along = np.concatenate([[0.0], np.cumsum(lengths)])
    at = np.linspace(0.0, along[-1], count)
    return np.stack([np.interp(at, along, path[:, axis]) for axis in range(2)], axis=-1)


def retraced_paths(axes, trail: np.ndarray) -> int:
    """How many of the paths already drawn on ``axes`` (``draw_sub_episode_path``'s) ``trail`` mostly retraces:
    RETRACE_SHARE of its length or more within RETRACE_TOLERANCE of the paths' extent from that path."""
    earlier = [np.asarray(line.get_xydata(), np.float64) for line in axes.get_lines() if line.get_gid() == PATH_GID]
    if not earlier:
        return 0
    points = np.asarray(trail, np.float64)[:, :2]
    every = np.concatenate([points, *earlier])
    tolerance = RETRACE_TOLERANCE * max(float((every.max(0) - every.min(0)).max()), 1e-9)
    spread = _evenly_along(points)
    return sum(float(np.mean(_distances_to_path(spread, path) <= tolerance)) >= RETRACE_SHARE for path in earlier)


def path_marker_handles() -> list[Line2D]:
    """Legend entries for the ``o`` / ``x`` that every path starts and ends with."""
    return [Line2D([], [], marker="o", markersize=4, color=MARKER_COLOUR, linestyle="none", label="sub-episode start"),
            Line2D([], [], marker="x", markersize=6, color=MARKER_COLOUR, linestyle="none", label="sub-episode end")]


def draw_sub_episode_path(axes, trail, k: int, num_sub_episodes: int, label: str, base_width: float = 1.2) -> None:
    """Sub-episode ``k``'s path ``trail`` [steps, >= 2] (x, y first) in its colour, from ``o`` to ``x``.

    Earlier sub-episodes are drawn wider, and a path that retraces earlier ones (a policy that found the goal
    goes the same way each time) is dashed, then dotted, dash-dotted, with another end marker, so that neither it
    nor the path under it is hidden. The first path (k = 0) also puts the ``o`` / ``x`` markers in the legend of
    the axes, so that every picture drawing paths explains them."""
    colour = SUB_EPISODE_COLOURS[k % len(SUB_EPISODE_COLOURS)]
    linewidth = base_width + 1.3 * (num_sub_episodes - 1 - k)
    trail = np.asarray(trail)
    repeats = retraced_paths(axes, trail)
    linestyle = "-" if repeats == 0 else RETRACE_LINESTYLES[(repeats - 1) % len(RETRACE_LINESTYLES)]
    end_marker = "x" if repeats == 0 else RETRACE_END_MARKERS[(repeats - 1) % len(RETRACE_END_MARKERS)]
    if k == 0:
        for handle in path_marker_handles():  # artists without data: they show in the legend only
            axes.add_line(handle)
    axes.plot(trail[:, 0], trail[:, 1], color=colour, linewidth=linewidth, linestyle=linestyle, label=label,
              gid=PATH_GID)
    axes.plot(*trail[0, :2], marker="o", markersize=4, color=colour)
    axes.plot(*trail[-1, :2], marker=end_marker, markersize=6 if repeats == 0 else 8, color=colour)


def meta_episode_figure(episode: dict[str, Any], who: str = "scripted policy") -> Figure:
    """The picture of a ``scripted_meta_episode`` result (or any policy's meta-episode in its format: ``who``
    names the policy in the title) as a matplotlib Figure: the task, the paths, a legend naming the task's marks
    and the paths, labelled axes, and a title naming the env by its alias."""
    env, task = episode["env"], episode["task"]
    family = scripted_family(env).scripted
    num_sub_episodes = episode["num_sub_episodes"]
    figure = Figure(figsize=family.figure_size(env), layout="constrained")  # makes room for the legend below
    axes = figure.add_subplot()
    family.draw_task(axes, env, task)
    for k in range(num_sub_episodes):
        offset = (k - (num_sub_episodes - 1) / 2) * family.path_spread
        steps = episode["positions"][episode["sub_episode"] == k]
        trail = np.concatenate([episode["start_positions"][k : k + 1], steps]) + offset
        label = f"sub-episode {k + 1}: return {episode['sub_episode_returns'][k]:.1f}"
        draw_sub_episode_path(axes, trail, k, num_sub_episodes, label)
    axes.set_aspect("equal")
    # the family's draw_task names its axes and labels its marks (the goal, the start); plain x / y otherwise
    axes.set_xlabel(axes.get_xlabel() or "x", fontsize=8)
    axes.set_ylabel(axes.get_ylabel() or "y", fontsize=8)
    axes.tick_params(labelsize=7)
    axes.set_title(f"{alias_of(canonical_id(episode['env_id']))}, {who}: return {episode['return']:.1f}", fontsize=10)
    handles, _ = axes.get_legend_handles_labels()  # the task's marks, the path markers, then the paths
    figure.legend(handles=handles, loc="outside lower center", ncol=2, fontsize=7, frameon=False)
    return figure


def plot_meta_episode(episode: dict[str, Any], path: str | Path, dpi: int = 80, who: str = "scripted policy") -> Path:
    """Save ``meta_episode_figure(episode, who)`` as a PNG at ``path``; returns the path."""
    figure = meta_episode_figure(episode, who)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi, bbox_inches="tight", format="png")
    return path


def draw_scripted_meta_episode(env_id: str, seed: int | None, path: str | Path) -> dict[str, Any]:
    """`mamba-rl envs --show ID`: the scripted policy's meta-episode on held-out task ``seed`` (None:
    PICTURE_TASK_SEED, the task `mamba-rl eval --show` draws a trained run on), drawn at ``path`` by the family's
    own picture (a physics family's ``FamilySpec.picture``) or by ``plot_meta_episode``. Returns
    ``{"path", "seed", "return", "sub_episode_returns"}``; ValueError for an id without a scripted policy."""
    seed = PICTURE_TASK_SEED if seed is None else seed
    family = family_of(env_id)
    if family is None or (family.picture is None and family.scripted is None):
        aliases = [env.alias for spec in family_specs() if spec.picture or spec.scripted for env in spec.ids]
        raise ValueError(f"no scripted reference policy for environment id {env_id!r}; ids with one (and their "
                         f"mamba_rl/...-v0 ids, see `mamba-rl envs`): {', '.join(aliases)}")
    if family.picture is not None:
        gym_id = canonical_id(env_id)
        return load_target(family.picture)(gym_id, seed, Path(path), name=alias_of(gym_id))
    episode = scripted_meta_episode(env_id, seed=seed)
    return {"path": plot_meta_episode(episode, path), "seed": seed, "return": episode["return"],
            "sub_episode_returns": episode["sub_episode_returns"]}
