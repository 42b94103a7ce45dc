"""A trained policy's meta-episode, drawn with the pictures `mamba-rl envs --show` draws for the scripted policies.

``policy_meta_episode(policy, task_seed)`` runs a loaded ``Policy`` (deterministic: the actor's mode) for one
meta-episode on the first held-out task drawn from ``task_seed`` (by default ``PICTURE_TASK_SEED``, the task the
scripted policy's `mamba-rl envs --show` picture is drawn on, so that the two pictures compare) and records where
the agent went;
``draw_policy_meta_episode(policy, out_dir, ...)`` saves that picture as a PNG (and, for an image env, the
agent's view step by step as a GIF) and returns the paths and returns. `mamba-rl eval RUN_DIR --show` calls it.

The 2D families (PRN, PRN-Wind, Escape Room, Rooms-N) run their functional env step by step in Python with
the observation ``MetaEpisodeFn`` gives the agent in training (the last reward and t / H appended, the sub-episode
start's observation right after a sub-episode's last step), keeping the position a sub-episode ends at, which the
meta step would replace by the next sub-episode's start. The physics families run through the same
``MetaEpisode`` wrapper as in training, with a recorder inside it that keeps the agent's position after every
inner reset and step (Reacher's fingertip, Humanoid-Dir's centre of mass, Panda's end-effector).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import gymnasium
import imageio.v3 as iio
import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.envs.core import to_numpy_tree
from mamba_rl.envs.meta import augment_observation
from mamba_rl.envs.observations import IMAGE_KEY
from mamba_rl.envs.families import family_specs
from mamba_rl.envs.family import FamilySpec, load_target
from mamba_rl.envs.registry import alias_of, canonical_id, family_of, make_functional, make_vector
from mamba_rl.evaluate import Policy
from mamba_rl.run_setup import make_env
from mamba_rl.viz.trajectories import PICTURE_TASK_SEED, plot_meta_episode, scripted_family

WHO = "trained policy"
GIF_FRAMES_PER_SECOND = 20


class _RecordPositions(gymnasium.Wrapper):
    """Keeps the agent's position after every reset (a new path) and step of the inner env."""

    def __init__(self, env: gymnasium.Env, position: Callable[[gymnasium.Env, Any, dict], np.ndarray]):
        super().__init__(env)
        self.position = position
        self.paths: list[list[np.ndarray]] = []  # one list of positions per sub-episode, its start first

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.paths.append([self.position(self.env, obs, info)])
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.paths[-1].append(self.position(self.env, obs, info))
        return obs, reward, terminated, truncated, info


# ----------------------------------------------------------------------------------------------
# Rollouts
# ----------------------------------------------------------------------------------------------


def held_out_task(policy: Policy, task_seed: int = PICTURE_TASK_SEED) -> Any:
    """The first task of the held-out set drawn from ``task_seed`` (`mamba-rl eval`'s tasks for its seed); the
    scripted picture's task for the same seed (``trajectories.scripted_meta_episode``)."""
    env = make_env(policy.config, 1, task_seed)
    try:
        return env.sample_tasks(1, task_seed)[0]
    finally:
        env.close()


def policy_meta_episode(policy: Policy, task_seed: int = PICTURE_TASK_SEED) -> dict[str, Any]:
    """One meta-episode of ``policy`` on the first held-out task of ``task_seed``.

    Returns a dict with ``kind`` ("2d" or "physics"), ``env_id``, ``task``, ``sub_episode_returns`` f64[K],
    ``return``, ``frames`` (uint8[steps + 1, H, W, C]: what an image env's agent saw, else None) and the
    positions: for "2d" the fields of ``scripted_meta_episode`` (``positions``, ``start_positions``,
    ``sub_episode``, ``env``), for "physics" ``paths`` (one f64[steps + 1, dim] per sub-episode) and ``inner`` (the
    unwrapped inner env).
    """
    config = policy.config
    family = family_of(config.env_id)
    if family is not None and family.trained_position is not None:
        return _physics_meta_episode(policy, canonical_id(config.env_id), family, task_seed)
    env = make_functional(config.env_id, **config.env_kwargs)
    if scripted_family(env) is None:
        known = ", ".join(spec.title for spec in family_specs() if spec.scripted or spec.trained_position)
        raise ValueError(f"no meta-episode picture for {config.env_id!r}: pictures exist for {known}")
    return _functional_meta_episode(policy, env, task_seed)


def _functional_meta_episode(policy: Policy, env, task_seed: int) -> dict[str, Any]:
    config, family = policy.config, scripted_family(env).scripted
    task = jax.tree_util.tree_map(jnp.asarray, held_out_task(policy, task_seed))
    T, K = env.sub_episode_length, env.num_sub_episodes
    horizon = T * K
    reset, step, observe = jax.jit(env.reset), jax.jit(env.step), jax.jit(env.observe)
    keys = iter(jax.random.split(jax.random.PRNGKey(task_seed), horizon + K))
    policy.reset(1)
    positions, start_positions, sub_episode, rewards = [], [], [], []
    last_reward, t = 0.0, 0
    for k in range(K):
        state = reset(next(keys), task)
        start_positions.append(np.asarray(family.position(state)))
        for _ in range(T):
            obs = augment_observation(np.asarray(observe(state)), last_reward, t, horizon, config.reward_in_obs,
                                      config.time_in_obs, xp=np)  # f32[D]
            action = policy.act(obs[None], np.array([t == 0]))[0]
            state, reward, terminated = step(next(keys), state, jnp.asarray(action), task)
            t, last_reward = t + 1, float(reward)
            positions.append(np.asarray(family.position(state)))
            sub_episode.append(k)
            rewards.append(last_reward)
            if bool(terminated):
                break
    sub_episode = np.asarray(sub_episode)
    rewards = np.asarray(rewards, np.float64)
    sub_returns = np.array([rewards[sub_episode == k].sum() for k in range(K)])
    return {"kind": "2d", "env_id": config.env_id, "env": env, "task": to_numpy_tree(task),
            "num_sub_episodes": K, "sub_episode_length": T, "positions": np.stack(positions),  # [steps, 2]
            "start_positions": np.stack(start_positions), "sub_episode": sub_episode, "rewards": rewards,
            "sub_episode_returns": sub_returns, "return": float(sub_returns.sum()), "frames": None}


def _physics_meta_episode(policy: Policy, gym_id: str, family: FamilySpec, task_seed: int) -> dict[str, Any]:
    config = policy.config
    task = held_out_task(policy, task_seed)
    recorders: list[_RecordPositions] = []
    position = load_target(family.trained_position)

    def record(inner: gymnasium.Env) -> gymnasium.Env:
        recorders.append(_RecordPositions(inner, position))
        return recorders[-1]

    env = make_vector(config.env_id, 1, task_seed, reward_in_obs=config.reward_in_obs,
                      time_in_obs=config.time_in_obs, inner_wrapper=record, **config.env_kwargs)
    try:
        recorder = recorders[0]
        recorder.paths.clear()  # only the meta-episode below
        obs = env.reset(tasks=[task])
        is_first = np.ones(1, bool)
        frames = [obs[IMAGE_KEY][0]] if env.image_shape is not None else None
        sub_returns = np.zeros(env.num_sub_episodes)
        policy.reset(1)
        current = 0  # the sub-episode the last observation belongs to: a step's reward is its
        while True:
            step = env.step(policy.act(obs, is_first))
            sub_returns[current] += float(step.reward[0])
            current = int(step.sub_episode[0])
            obs, is_first = step.obs, step.is_first
            if frames is not None:
                frames.append(step.obs[IMAGE_KEY][0])
            if step.is_last[0]:
                break
        inner = recorder.unwrapped
        paths = [np.stack(path) for path in recorder.paths]
        rendered = _render(inner) if family.trained_render else None
    finally:
        env.close()
    return {"kind": "physics", "env_id": alias_of(gym_id), "gym_id": gym_id, "inner": inner, "task": task,
            "paths": paths, "sub_episode_returns": sub_returns, "return": float(sub_returns.sum()),
            "frames": None if frames is None else np.stack(frames), "rendered": rendered}


def _render(env: gymnasium.Env) -> np.ndarray | None:
    """The env's own rendering of its last state (Humanoid-Dir's inset), None where it cannot render."""
    try:
        frame = env.render()
    except Exception:  # no headless OpenGL, or an env built without a render mode
        return None
    return None if frame is None else np.asarray(frame)


# ----------------------------------------------------------------------------------------------
# Pictures
# ----------------------------------------------------------------------------------------------


def draw_episode_picture(episode: dict[str, Any], path: str | Path) -> Path:
    """Save the picture of a ``policy_meta_episode`` result at ``path`` with the family's `envs --show` picture."""
    path = Path(path)
    if episode["kind"] == "2d":
        return plot_meta_episode(episode, path, who=WHO)
    return load_target(family_of(episode["gym_id"]).trained_picture)(episode, path, WHO)


def write_gif(frames: np.ndarray, path: str | Path, max_frames: int = 300, scale: int = 2) -> Path:
    """Save frames uint8[n, H, W, C] as a looping GIF at ``path``, GIF_FRAMES_PER_SECOND frames a second: every
    k-th frame so that at most ``max_frames`` remain, each pixel drawn ``scale`` x ``scale``."""
    frames = np.asarray(frames, np.uint8)
    stride = max(1, int(np.ceil(len(frames) / max_frames)))
    frames = frames[::stride].repeat(scale, axis=1).repeat(scale, axis=2)  # [n', H * scale, W * scale, C]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, frames, extension=".gif", duration=1000 * stride / GIF_FRAMES_PER_SECOND, loop=0)
    return path


def draw_policy_meta_episode(policy: Policy, out_dir: str | Path, task_seed: int = PICTURE_TASK_SEED,
                             name: str = "policy_meta_episode", gif: bool = True) -> dict[str, Any]:
    """Run ``policy`` for one meta-episode on the first held-out task of ``task_seed`` and save its picture as
    ``out_dir/NAME.png`` and, for an image env (when ``gif``), the agent's view as ``out_dir/NAME.gif``.

    Returns ``{"picture": Path, "gif": Path | None, "return": float, "sub_episode_returns": [K floats]}``.
    """
    episode = policy_meta_episode(policy, task_seed)
    out_dir = Path(out_dir)
    picture = draw_episode_picture(episode, out_dir / f"{name}.png")
    animation = None
    if gif and episode["frames"] is not None:
        animation = write_gif(episode["frames"], out_dir / f"{name}.gif")
    return {"picture": picture, "gif": animation, "return": episode["return"],
            "sub_episode_returns": [float(r) for r in episode["sub_episode_returns"]]}

