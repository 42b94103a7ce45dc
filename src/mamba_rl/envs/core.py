"""The two shapes a task family can take in mamba-rl, and the glue between them.

* ``FunctionalEnv``: a task family written as pure JAX functions over ONE sub-episode
  (``sample_task``, ``reset``, ``step``, ``observe``). These can be jitted and vmapped, so thousands of
  environments run in one compiled call (see ``vector.FunctionalVectorEnv``).
* ``MetaEnv``: the Gymnasium-side protocol for user environments: a ``gymnasium.Env`` that also has
  ``sample_task(rng)`` and ``set_task(task)``. ``check_meta_env`` says clearly what is missing.
* ``GymnasiumAdapter``: shows any ``FunctionalEnv`` as an ordinary single-sub-episode ``gymnasium.Env``
  that is also a ``MetaEnv``.

Conventions: continuous actions live in [-1, 1]^A and are clipped inside ``step``; discrete actions are
integers in [0, action_dim). A task is any pytree (arrays or NamedTuples of arrays).
"""

from __future__ import annotations

import abc
from typing import Any, Protocol, runtime_checkable

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np

Task = Any  # a pytree of arrays describing one task of a family
State = Any  # a pytree of arrays: the inner environment's state within one sub-episode


class FunctionalEnv(abc.ABC):
    """A task family as pure JAX functions over one sub-episode.

    Subclasses set the attributes below (in ``__init__`` or as class attributes) and implement the four
    abstract methods. Every method must be pure (no Python side effects, no host RNG), so that
    ``jax.jit`` and ``jax.vmap`` apply.
    """

    obs_dim: int  # length of the flat observation vector
    action_dim: int  # continuous: dimension of the action; discrete: number of actions
    discrete: bool
    sub_episode_length: int  # T: steps in one sub-episode (unless the env terminates earlier)
    num_sub_episodes: int  # K: sub-episodes per meta-episode, all in the same task
    description: str = ""  # one line shown by `mamba-rl envs`

    @abc.abstractmethod
    def sample_task(self, key: jax.Array) -> Task:
        """Draw one task of the family."""

    @abc.abstractmethod
    def reset(self, key: jax.Array, task: Task) -> State:
        """Return the first state of a sub-episode in ``task``."""

    @abc.abstractmethod
    def step(self, key: jax.Array, state: State, action: jax.Array, task: Task) -> tuple[State, jax.Array, jax.Array]:
        """Advance one step: ``(next_state, reward f32[], terminated bool[])``."""

    @abc.abstractmethod
    def observe(self, state: State) -> jax.Array:
        """The observation of a state: f32[obs_dim]."""

    def render(self, state: State, task: Task) -> np.ndarray:
        """An RGB picture of a state, uint8[height, width, 3]. Optional; host-side (not jitted)."""
        raise NotImplementedError(f"{type(self).__name__} has no render(state, task); implement it to render.")


def set_task_on_reset(env: gymnasium.Env, options: dict | None, has_task: bool) -> None:
    """The MetaEnv rule for ``reset``: ``options={'task': task}`` sets the task; otherwise a first reset (no task
    set yet) samples one from ``env.np_random``, and later resets keep the task. Call after ``super().reset``."""
    if options and "task" in options:
        env.set_task(options["task"])
    elif not has_task:
        env.set_task(env.sample_task(env.np_random))


def check_episode_lengths(sub_episode_length: int, num_sub_episodes: int) -> None:
    """ValueError unless T >= 1 and K >= 1 (shared by every family's constructor)."""
    if sub_episode_length < 1 or num_sub_episodes < 1:
        raise ValueError(
            f"sub_episode_length and num_sub_episodes must be >= 1, got {sub_episode_length}, {num_sub_episodes}"
        )


def observation_space_of(env: FunctionalEnv) -> gymnasium.spaces.Box:
    """The Gymnasium observation space of a functional env (unbounded flat float32 vector)."""
    return gymnasium.spaces.Box(-np.inf, np.inf, shape=(env.obs_dim,), dtype=np.float32)


def action_space_of(env: FunctionalEnv) -> gymnasium.spaces.Space:
    """The Gymnasium action space of a functional env: Discrete(n) or Box([-1, 1]^A)."""
    if env.discrete:
        return gymnasium.spaces.Discrete(env.action_dim)
    return gymnasium.spaces.Box(-1.0, 1.0, shape=(env.action_dim,), dtype=np.float32)


def jax_key_from_rng(rng: np.random.Generator) -> jax.Array:
    """A full 64-bit jax key drawn from a numpy Generator (used wherever numpy seeding meets JAX)."""
    return jax.random.wrap_key_data(rng.integers(0, 2**32, size=2, dtype=np.uint32))


def jax_keys_from_rng(rng: np.random.Generator, n: int) -> jax.Array:
    """``n`` keys, identical to ``n`` successive ``jax_key_from_rng`` calls on the same Generator."""
    return jax.random.wrap_key_data(rng.integers(0, 2**32, size=(n, 2), dtype=np.uint32))


def to_numpy_tree(tree: Any) -> Any:
    """Copy a pytree of jax arrays to numpy (tasks handed to Python code are numpy pytrees)."""
    return jax.tree_util.tree_map(np.asarray, jax.device_get(tree))


# ----------------------------------------------------------------------------------------------
# Gymnasium-side protocol
# ----------------------------------------------------------------------------------------------

_META_METHOD_HELP = {
    "sample_task": "sample_task(self, rng: numpy.random.Generator) -> task  (draw a task; use only `rng`)",
    "set_task": "set_task(self, task) -> None  (make the following reset() calls use `task`)",
}


@runtime_checkable
class MetaEnv(Protocol):
    """A ``gymnasium.Env`` whose task can be sampled and fixed from outside.

    ``set_task`` fixes the task for every following ``reset()`` until the next ``set_task``: the
    meta-episode wrapper resets the env K times in the same task.
    """

    observation_space: gymnasium.spaces.Space
    action_space: gymnasium.spaces.Space

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]: ...

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]: ...

    def sample_task(self, rng: np.random.Generator) -> Task: ...

    def set_task(self, task: Task) -> None: ...


def find_env_method(env: gymnasium.Env, name: str) -> Any | None:
    """``env.<name>``, looked up through Gymnasium wrappers (which do not forward attributes); None if absent."""
    method = getattr(env, name, None)
    if method is None:
        try:
            method = env.get_wrapper_attr(name)
        except AttributeError:
            method = None
    return method if callable(method) else None


def check_meta_env(env: Any) -> None:
    """Raise a TypeError that names what is missing if ``env`` is not a usable ``MetaEnv``."""
    if not isinstance(env, gymnasium.Env):
        raise TypeError(
            f"expected a gymnasium.Env implementing the MetaEnv protocol, got {type(env).__name__}; "
            "subclass gymnasium.Env and add sample_task / set_task."
        )
    missing = [name for name in _META_METHOD_HELP if find_env_method(env, name) is None]
    if missing:
        how = "\n".join(f"  def {_META_METHOD_HELP[name]}" for name in missing)
        raise TypeError(
            f"{type(env.unwrapped).__name__} is not a MetaEnv: it lacks {', '.join(missing)}. "
            f"Implement on the environment class:\n{how}"
        )


# ----------------------------------------------------------------------------------------------
# Gymnasium face of a functional env
# ----------------------------------------------------------------------------------------------


def validate_action(action: Any, env: FunctionalEnv) -> np.ndarray:
    """Check one action against a functional env; return it as numpy (f32[A] or int32 scalar)."""
    if env.discrete:
        array = np.asarray(action)
        if array.shape != () or not np.issubdtype(array.dtype, np.integer):
            raise ValueError(
                f"expected a discrete action: one integer in [0, {env.action_dim}), got {action!r} "
                f"(shape {array.shape}, dtype {array.dtype})"
            )
        if not 0 <= int(array) < env.action_dim:
            raise ValueError(f"discrete action {int(array)} out of range [0, {env.action_dim})")
        return array.astype(np.int32)
    array = np.asarray(action, dtype=np.float32)
    if array.shape != (env.action_dim,):
        raise ValueError(
            f"expected an action of shape ({env.action_dim},), got shape {array.shape}; "
            f"pass one f32 vector in [-1, 1]^{env.action_dim}"
        )
    if np.isnan(array).any():
        raise ValueError(f"action contains NaN: {array}; check the policy output")
    return array


class GymnasiumAdapter(gymnasium.Env):
    """A ``FunctionalEnv`` as a single-sub-episode ``gymnasium.Env`` that also is a ``MetaEnv``.

    One Gymnasium episode is one sub-episode: ``truncated=True`` after ``sub_episode_length`` steps.
    The task stays fixed across resets until ``set_task``; if none was set, the first ``reset`` samples
    one from ``self.np_random`` (``reset(options={'task': task})`` also sets it). ``render()`` always
    returns an RGB uint8 array.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, functional_env: FunctionalEnv, render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.functional_env = functional_env
        self.render_mode = render_mode
        self.observation_space = observation_space_of(functional_env)
        self.action_space = action_space_of(functional_env)
        self.sub_episode_length = functional_env.sub_episode_length
        self.num_sub_episodes = functional_env.num_sub_episodes
        self._reset_fn = jax.jit(functional_env.reset)
        self._step_fn = jax.jit(self._step_and_observe)
        self._observe_fn = jax.jit(functional_env.observe)
        self._task: Task | None = None
        self._state: State | None = None
        self._key: jax.Array | None = None
        self._steps = 0

    def _step_and_observe(self, key, state, action, task):
        state, reward, terminated = self.functional_env.step(key, state, action, task)
        return state, self.functional_env.observe(state), reward, terminated

    def sample_task(self, rng: np.random.Generator) -> Task:
        return to_numpy_tree(self.functional_env.sample_task(jax_key_from_rng(rng)))

    def set_task(self, task: Task) -> None:
        self._task = jax.tree_util.tree_map(jnp.asarray, task)

    @property
    def task(self) -> Task | None:
        return None if self._task is None else to_numpy_tree(self._task)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        set_task_on_reset(self, options, has_task=self._task is not None)
        if seed is not None or self._key is None:
            self._key = jax_key_from_rng(self.np_random)
        self._key, reset_key = jax.random.split(self._key)
        self._state = self._reset_fn(reset_key, self._task)
        self._steps = 0
        return np.asarray(self._observe_fn(self._state), dtype=np.float32), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = validate_action(action, self.functional_env)
        self._key, step_key = jax.random.split(self._key)
        self._state, obs, reward, terminated = self._step_fn(step_key, self._state, action, self._task)
        self._steps += 1
        truncated = self._steps >= self.sub_episode_length
        return np.asarray(obs, dtype=np.float32), float(reward), bool(terminated), truncated, {}

    def render(self) -> np.ndarray:
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        return self.functional_env.render(to_numpy_tree(self._state), to_numpy_tree(self._task))
