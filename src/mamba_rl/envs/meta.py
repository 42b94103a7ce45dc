"""Meta-episodes: K sub-episodes of (at most) T steps in one task, H = K * T steps in all.

Two versions of the same logic:

* ``MetaEpisodeFn``: pure JAX over a ``FunctionalEnv`` (jit / vmap-able).
* ``MetaEpisode``: a ``gymnasium.Wrapper`` over any ``MetaEnv``.

Both add features to the observation: ``obs_aug = concat(obs, [last_reward], [t / H])`` (each switchable),
where ``last_reward`` is the reward of the transition that produced the observation (0 at the start) and
``t`` the number of steps taken in the meta-episode. A sub-episode ends after T steps or when the inner env
terminates; the inner env is then reset in the same task within the same step, and the step returns the
first observation of the next sub-episode (with ``sub_episode_start=True``) together with the reward of
the transition that ended the previous one. The step that ends the K-th sub-episode returns the last
observation and ``is_last=True``: a meta-episode has H + 1 observations and H actions (fewer when the inner
env terminates early). The recurrent agent is not reset between sub-episodes: that is the point.

``MetaEpisode`` also takes an inner env whose observation is an image (``Box(0, 255, (H, W, C), uint8)``); its
observation is then ``{"vector": [last_reward, t / H], "image": the inner image}`` (see ``observations.py``).
"""

from __future__ import annotations

import traceback
from typing import Any, Callable, NamedTuple

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.envs.core import FunctionalEnv, Task, check_meta_env, find_env_method
from mamba_rl.envs.observations import IMAGE_KEY, VECTOR_KEY, Observation, image_observation_space, is_image_space


class MetaState(NamedTuple):
    env_state: Any  # the inner env's state (pytree)
    task: Task
    t: jax.Array  # int32: steps taken in the meta-episode
    sub_episode: jax.Array  # int32: index of the current sub-episode, 0..K-1
    step_in_sub: jax.Array  # int32: steps taken in the current sub-episode
    last_reward: jax.Array  # f32: reward of the last transition (0 at the start)


class MetaTransition(NamedTuple):
    """Everything one meta step produces (``MetaEpisodeFn.transition``)."""

    meta_state: MetaState
    obs: jax.Array  # f32[obs_dim_aug]
    reward: jax.Array  # f32
    is_last: jax.Array  # bool: this step ended the K-th sub-episode
    sub_episode_start: jax.Array  # bool: obs is the first observation of a new sub-episode
    terminated: jax.Array  # bool: the inner env terminated on this step


def augment_observation(obs, last_reward, t, horizon: int, reward_in_obs: bool, time_in_obs: bool, xp=jnp):
    """concat(obs, [last_reward]?, [t / H]?) as f32 (``xp`` is jnp or np)."""
    parts = [xp.asarray(obs, dtype=xp.float32).reshape(-1)]
    if reward_in_obs:
        parts.append(xp.asarray(last_reward, dtype=xp.float32).reshape(1))
    if time_in_obs:
        parts.append((xp.asarray(t, dtype=xp.float32) / xp.float32(horizon)).reshape(1))
    return xp.concatenate(parts)


class MetaEpisodeFn:
    """Pure meta-episode functions over a ``FunctionalEnv``."""

    def __init__(self, env: FunctionalEnv, reward_in_obs: bool = True, time_in_obs: bool = True):
        self.env = env
        self.reward_in_obs = reward_in_obs
        self.time_in_obs = time_in_obs
        self.sub_episode_length = int(env.sub_episode_length)
        self.num_sub_episodes = int(env.num_sub_episodes)

    @property
    def meta_episode_length(self) -> int:
        """H = K * T (the most steps a meta-episode can have)."""
        return self.sub_episode_length * self.num_sub_episodes

    @property
    def obs_dim_aug(self) -> int:
        return self.env.obs_dim + int(self.reward_in_obs) + int(self.time_in_obs)

    def _augment(self, env_state, last_reward, t):
        obs = self.env.observe(env_state)
        return augment_observation(
            obs, last_reward, t, self.meta_episode_length, self.reward_in_obs, self.time_in_obs
        )

    def reset(self, key: jax.Array, task: Task) -> tuple[MetaState, jax.Array]:
        """Start a meta-episode in ``task``: ``(meta_state, obs_aug f32[D])``."""
        env_state = self.env.reset(key, task)
        zero = jnp.array(0, jnp.int32)
        meta_state = MetaState(env_state, task, zero, zero, zero, jnp.array(0.0, jnp.float32))
        return meta_state, self._augment(env_state, meta_state.last_reward, zero)

    def transition(self, key: jax.Array, meta_state: MetaState, action: jax.Array) -> MetaTransition:
        """One meta step with every output, including whether the inner env terminated."""
        step_key, reset_key = jax.random.split(key)
        env_state, reward, terminated = self.env.step(step_key, meta_state.env_state, action, meta_state.task)
        reward = jnp.asarray(reward, jnp.float32)
        terminated = jnp.asarray(terminated, bool)
        t = meta_state.t + 1
        step_in_sub = meta_state.step_in_sub + 1
        sub_episode_ends = terminated | (step_in_sub >= self.sub_episode_length)
        is_last = sub_episode_ends & (meta_state.sub_episode >= self.num_sub_episodes - 1)
        sub_episode_start = sub_episode_ends & ~is_last

        fresh_state = self.env.reset(reset_key, meta_state.task)
        env_state = jax.tree_util.tree_map(
            lambda fresh, kept: jnp.where(sub_episode_start, fresh, kept), fresh_state, env_state
        )
        new_meta_state = MetaState(
            env_state=env_state,
            task=meta_state.task,
            t=t,
            sub_episode=meta_state.sub_episode + sub_episode_start.astype(jnp.int32),
            step_in_sub=jnp.where(sub_episode_start, 0, step_in_sub).astype(jnp.int32),
            last_reward=reward,
        )
        obs = self._augment(env_state, reward, t)
        return MetaTransition(new_meta_state, obs, reward, is_last, sub_episode_start, terminated)

    def step(self, key: jax.Array, meta_state: MetaState, action: jax.Array):
        """``(meta_state, obs_aug f32[D], reward f32, is_last bool, sub_episode_start bool)``."""
        out = self.transition(key, meta_state, action)
        return out.meta_state, out.obs, out.reward, out.is_last, out.sub_episode_start


# ----------------------------------------------------------------------------------------------
# Gymnasium wrapper
# ----------------------------------------------------------------------------------------------


def resolve_episode_lengths(env: gymnasium.Env, sub_episode_length: int | None, num_sub_episodes: int | None):
    """(T, K) from explicit values, else from the env's attributes of those names, else (T only) from the
    `max_episode_steps` it was registered with (its TimeLimit); a clear error if absent."""
    resolved = {}
    for name, given in (("sub_episode_length", sub_episode_length), ("num_sub_episodes", num_sub_episodes)):
        if given is None:
            try:
                given = env.get_wrapper_attr(name)
            except AttributeError:
                given = None
        if given is None and name == "sub_episode_length" and env.spec is not None:
            given = env.spec.max_episode_steps
        if given is None:
            registered = " or register the env with max_episode_steps=N" if name == "sub_episode_length" else ""
            raise ValueError(
                f"{type(env.unwrapped).__name__} does not say its {name}: give it with --set env_kwargs.{name}=N "
                f"({name}=N to make_vector / MetaEpisode){registered}, or give the environment an attribute "
                f"`{name}`"
            )
        if int(given) < 1:
            raise ValueError(f"{name} must be >= 1, got {given}")
        resolved[name] = int(given)
    return resolved["sub_episode_length"], resolved["num_sub_episodes"]


class EnvironmentFault(RuntimeError):
    """The user's environment raised, or returned something its spaces do not allow: names the env and the call."""

    def __init__(self, env_name: str, call: str, error: BaseException):
        frame = traceback.extract_tb(error.__traceback__)[-1] if error.__traceback__ else None
        where = f" (at {frame.filename}:{frame.lineno})" if frame else ""
        super().__init__(f"the environment {env_name}: {call} failed: {type(error).__name__}: {error}{where}; "
                         f"fix the environment (the run's files saved so far are kept)")


class MetaEpisode(gymnasium.Wrapper):
    """Turns a ``MetaEnv`` into meta-episodes of K sub-episodes in one task, with reward / time features.

    ``reset()`` samples a new task with the wrapper's own Generator (seeded by ``reset(seed=...)``) unless
    ``options={'task': task}`` is given. ``info`` carries ``is_first`` (True only from reset),
    ``sub_episode``, ``sub_episode_start``, ``task``, ``inner_terminated``, and, on a step that ended a
    sub-episode other than the last, ``final_sub_episode_obs`` (the augmented last observation of that
    sub-episode, with the same features as the returned observation). ``truncated=True`` ends the
    meta-episode; ``terminated`` is always False (a terminated inner env only ends its sub-episode).
    """

    def __init__(
        self,
        env: gymnasium.Env,
        sub_episode_length: int | None = None,
        num_sub_episodes: int | None = None,
        reward_in_obs: bool = True,
        time_in_obs: bool = True,
    ):
        check_meta_env(env)
        super().__init__(env)
        space = env.observation_space
        self.image_shape = tuple(space.shape) if is_image_space(space) else None
        if self.image_shape is None and (not isinstance(space, gymnasium.spaces.Box) or len(space.shape) != 1):
            raise TypeError(
                f"MetaEpisode needs a flat Box observation space (1-D) or an image Box(0, 255, (H, W, C), uint8), "
                f"got {space}; flatten the observation (e.g. gymnasium.wrappers.FlattenObservation) first"
            )
        self.sub_episode_length, self.num_sub_episodes = resolve_episode_lengths(
            env, sub_episode_length, num_sub_episodes
        )
        self.reward_in_obs = reward_in_obs
        self.time_in_obs = time_in_obs
        extra_low = np.asarray([-np.inf] * reward_in_obs + [0.0] * time_in_obs, np.float32)
        extra_high = np.asarray([np.inf] * reward_in_obs + [1.0] * time_in_obs, np.float32)
        if self.image_shape is not None:  # {"vector": the meta-episode features, "image": the inner observation}
            vector_space = gymnasium.spaces.Box(extra_low, extra_high, dtype=np.float32)
            self.observation_space = image_observation_space(space, vector_space)
        else:
            self.observation_space = gymnasium.spaces.Box(
                low=np.concatenate([space.low.astype(np.float32), extra_low]),
                high=np.concatenate([space.high.astype(np.float32), extra_high]),
                dtype=np.float32,
            )
        self._sample_task = find_env_method(env, "sample_task")
        self._set_task = find_env_method(env, "set_task")
        self._task_rng = np.random.default_rng()
        self._task: Task | None = None
        self._t = 0
        self._sub_episode = 0
        self._step_in_sub = 0
        self._done = True

    @property
    def meta_episode_length(self) -> int:
        return self.sub_episode_length * self.num_sub_episodes

    def sample_task(self, rng: np.random.Generator) -> Task:
        return self._sample_task(rng)

    def _augment(self, obs, last_reward: float) -> Observation:
        if self.image_shape is not None:
            image = np.asarray(obs)
            if image.shape != self.image_shape or image.dtype != np.uint8:
                raise ValueError(f"{type(self.env.unwrapped).__name__} returned an image of shape {image.shape} "
                                 f"dtype {image.dtype}; its observation space says {self.image_shape} uint8")
            features = augment_observation(np.zeros(0, np.float32), last_reward, self._t, self.meta_episode_length,
                                           self.reward_in_obs, self.time_in_obs, xp=np)
            return {VECTOR_KEY: features, IMAGE_KEY: image}
        expected = self.env.observation_space.shape
        try:
            obs = np.asarray(obs, dtype=np.float32)
        except (TypeError, ValueError):
            obs = np.asarray(None)
        if obs.shape != expected:
            raise EnvironmentFault(type(self.env.unwrapped).__name__, "reset() / step()", ValueError(
                f"it returned an observation of shape {obs.shape} (or not numbers); its observation space says "
                f"{expected}"))
        # NaN / inf pass through: training stops on them naming the env step and the last good checkpoint (exit 3),
        # an evaluation names the environment (train.check_finite_step, evaluate.check_finite_outputs)
        return augment_observation(
            obs, last_reward, self._t, self.meta_episode_length, self.reward_in_obs, self.time_in_obs, xp=np
        )

    def _info(self, is_first: bool, sub_episode_start: bool) -> dict:
        return {
            "is_first": is_first,
            "sub_episode": self._sub_episode,
            "sub_episode_start": sub_episode_start,
            "task": self._task,
        }

    def _call(self, call: str, fn: Callable, *args, **kwargs):
        """fn(*args, **kwargs), an exception from the user's env re-raised as EnvironmentFault naming the call."""
        try:
            return fn(*args, **kwargs)
        except Exception as error:
            raise EnvironmentFault(type(self.env.unwrapped).__name__, call, error) from error

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        inner_seed = None
        if seed is not None:
            task_seed, env_seed = np.random.SeedSequence(seed).spawn(2)
            self._task_rng = np.random.default_rng(task_seed)
            inner_seed = int(env_seed.generate_state(1)[0])
        if options and "task" in options:
            self._task = options["task"]
        else:
            self._task = self._call("sample_task(rng)", self._sample_task, self._task_rng)
        self._call("set_task(task)", self._set_task, self._task)
        obs, _ = self._call("reset()", self.env.reset, seed=inner_seed)
        self._t = self._sub_episode = self._step_in_sub = 0
        self._done = False
        info = self._info(is_first=True, sub_episode_start=False)
        info["inner_terminated"] = False
        return self._augment(obs, 0.0), info

    def step(self, action):
        if self._done:
            raise RuntimeError("the meta-episode is over (or never started): call reset()")
        obs, reward, terminated, truncated, _ = self._call(f"step({action!r})", self.env.step, action)
        try:
            reward = float(reward)
        except (TypeError, ValueError):
            raise EnvironmentFault(type(self.env.unwrapped).__name__, f"step({action!r})", TypeError(
                f"its reward {reward!r} is not a number")) from None
        self._t += 1
        self._step_in_sub += 1
        sub_episode_ends = terminated or truncated or self._step_in_sub >= self.sub_episode_length
        is_last = sub_episode_ends and self._sub_episode >= self.num_sub_episodes - 1
        sub_episode_start = sub_episode_ends and not is_last
        final_obs = None
        if sub_episode_start:
            final_obs = self._augment(obs, reward)
            obs, _ = self._call("reset()", self.env.reset)  # the task set at reset() is kept
            self._sub_episode += 1
            self._step_in_sub = 0
        self._done = is_last
        info = self._info(is_first=False, sub_episode_start=sub_episode_start)
        info["inner_terminated"] = bool(terminated)
        if final_obs is not None:
            info["final_sub_episode_obs"] = final_obs
        return self._augment(obs, reward), reward, False, is_last, info
