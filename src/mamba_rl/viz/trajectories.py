"""One meta-episode of a family's scripted reference policy, and its picture in the paper's Figure 1 style.

The rollout is a jitted scan over the H = K * T steps of the functional env. The policy's observation gets
the meta-episode features from ``augment_observation`` (reward of the last transition, then t / H), so it
sees what ``MetaEpisodeFn`` would show it. The env is stepped directly rather than through ``MetaEpisodeFn``
because the meta step replaces the position reached by a sub-episode's last step with the next sub-episode's
start, and the picture needs that position. The scripted families never terminate early, so sub-episode k
is steps k*T .. (k+1)*T - 1.

The picture: the task (each family draws its own: ``ScriptedPicture.draw_task`` in its ``picture.py``) and
the trajectory, sub-episode 1 in red, 2 in green, 3 in blue (further ones in further colours), each
sub-episode's return in the legend and the total in the title. Earlier sub-episodes are drawn with wider
lines, and Rooms paths slightly offset from each other (``ScriptedPicture.path_spread``), so that a path
retraced in a later sub-episode leaves the earlier one visible.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from mamba_rl.envs.core import FunctionalEnv, jax_key_from_rng, to_numpy_tree
from mamba_rl.envs.family import FamilySpec, ScriptedPicture, load_target
from mamba_rl.envs.families import family_specs
from mamba_rl.envs.meta import augment_observation
from mamba_rl.envs.registry import alias_of, canonical_id, family_of, make_functional

SUB_EPISODE_COLOURS = (
    "tab:red", "tab:green", "tab:blue", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan",
    "tab:orange", "tab:gray",
)
TASK_COLOUR = "gold"  # goals and doors: not a sub-episode colour, so the task never reads as a trajectory
WALL_COLOUR = "0.3"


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


def scripted_meta_episode(env_id: str, seed: int = 0, **env_kwargs: Any) -> dict[str, Any]:
    """Run the family's scripted reference policy for one meta-episode of one held-out task.

    The task is ``FunctionalVectorEnv(...).sample_tasks(1, seed)[0]``; the same seed also drives the env's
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


def draw_sub_episode_path(axes, trail, k: int, num_sub_episodes: int, label: str, base_width: float = 1.2) -> None:
    """Sub-episode ``k``'s path ``trail`` [steps, >= 2] (x, y first) in its colour, from ``o`` to ``x``; earlier
    sub-episodes are drawn wider, so a path retraced later leaves the earlier one visible."""
    colour = SUB_EPISODE_COLOURS[k % len(SUB_EPISODE_COLOURS)]
    linewidth = base_width + 1.3 * (num_sub_episodes - 1 - k)
    axes.plot(trail[:, 0], trail[:, 1], color=colour, linewidth=linewidth, label=label)
    axes.plot(*trail[0, :2], marker="o", markersize=4, color=colour)
    axes.plot(*trail[-1, :2], marker="x", markersize=6, color=colour)


def plot_meta_episode(episode: dict[str, Any], path: str | Path, dpi: int = 80, who: str = "scripted policy") -> Path:
    """Save the picture of a ``scripted_meta_episode`` result (or any policy's meta-episode in its format: ``who``
    names the policy in the title) as a PNG at ``path``; returns the path."""
    env, task = episode["env"], episode["task"]
    family = scripted_family(env).scripted
    num_sub_episodes = episode["num_sub_episodes"]
    figure = Figure(figsize=family.figure_size(env))
    axes = figure.add_subplot()
    family.draw_task(axes, env, task)
    for k in range(num_sub_episodes):
        offset = (k - (num_sub_episodes - 1) / 2) * family.path_spread
        steps = episode["positions"][episode["sub_episode"] == k]
        trail = np.concatenate([episode["start_positions"][k : k + 1], steps]) + offset
        label = f"sub-episode {k + 1}: return {episode['sub_episode_returns'][k]:.1f}"
        draw_sub_episode_path(axes, trail, k, num_sub_episodes, label)
    axes.set_aspect("equal")
    axes.set_title(f"{alias_of(canonical_id(episode['env_id']))}, {who}: return {episode['return']:.1f}", fontsize=10)
    axes.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=min(num_sub_episodes, 3), fontsize=8,
                frameon=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi, bbox_inches="tight", format="png")
    return path


def draw_scripted_meta_episode(env_id: str, seed: int, path: str | Path) -> dict[str, Any]:
    """`mamba-rl envs --show ID`: the scripted policy's meta-episode on held-out task ``seed``, drawn at ``path``
    by the family's own picture (a physics family's ``FamilySpec.picture``) or by ``plot_meta_episode``. Returns
    ``{"path", "seed", "return", "sub_episode_returns"}``; ValueError for an id without a scripted policy."""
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
