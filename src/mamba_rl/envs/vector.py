"""Vectorised meta-environments: the interface the trainer collects from.

``VectorMetaEnv`` runs N meta-environments side by side. ``step`` returns a ``StepBatch``; the auto-reset
follows DreamerV3 / Gymnasium NEXT_STEP: the call AFTER an env reported ``is_last`` resets that env (new task
from the task queue if one is pending, else from the env's own seeded sampler), ignores its action and returns
its first observation with ``is_first=True`` and reward 0.

``reset(tasks=...)`` starts the N envs on the first N given tasks; any further tasks form a queue that the
following auto-resets consume in order (lowest env index first among envs resetting on the same step), after
which the sampler takes over again. ``reset()`` without tasks clears the queue.

Two implementations: ``FunctionalVectorEnv`` (one jitted, vmapped step over N copies of a ``MetaEpisodeFn``;
everything stays inside XLA) and ``GymnasiumVectorEnv`` (a Python list of ``MetaEpisode``-wrapped Gymnasium
envs, for user environments). Given the same tasks and actions they produce the same data.

Arrays in a ``StepBatch`` are numpy arrays.
"""

from __future__ import annotations

import abc
from typing import Any, Callable, NamedTuple, Sequence

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.envs.core import Task, jax_keys_from_rng, to_numpy_tree
from mamba_rl.envs.meta import MetaEpisode, MetaEpisodeFn, MetaState
from mamba_rl.envs.observations import IMAGE_KEY, VECTOR_KEY, Observation, stack


class StepBatch(NamedTuple):
    obs: Observation  # f32[N, D] augmented observations; image envs: {"vector": f32[N, D], "image": u8[N, H, W, C]}
    reward: np.ndarray  # f32[N]
    is_first: np.ndarray  # bool[N]: obs is the first of a meta-episode
    is_last: np.ndarray  # bool[N]: obs is the last of a meta-episode (next step resets this env)
    is_terminal: np.ndarray  # bool[N]: is_last and the inner env terminated (no bootstrapping past it)
    sub_episode: np.ndarray  # int32[N]: sub-episode index the obs belongs to


class VectorMetaEnv(abc.ABC):
    """N meta-environments stepped together (see the module docstring for the conventions)."""

    num_envs: int
    obs_dim: int  # augmented observation size D (of the vector part, for an image env)
    image_shape: tuple[int, int, int] | None = None  # (H, W, C) of an image env's observations, else None
    action_dim: int  # continuous: action size; discrete: number of actions
    discrete: bool
    meta_episode_length: int  # H = K * T
    sub_episode_length: int  # T
    num_sub_episodes: int  # K
    can_snapshot: bool = False  # `snapshot` / `restore_snapshot` save and restore the envs whole

    @abc.abstractmethod
    def reset(self, tasks: Sequence[Task] | None = None) -> Observation:
        """Start new meta-episodes in all envs; returns the first observations f32[N, D] (or the image dict)."""

    @abc.abstractmethod
    def step(self, actions: Any) -> StepBatch:
        """Step all envs (continuous f32[N, A]; discrete int[N] or one-hot f32[N, A])."""

    @abc.abstractmethod
    def sample_tasks(self, n: int, seed: int) -> list[Task]:
        """``n`` tasks drawn from ``seed`` alone (a held-out set: the same seed gives the same tasks)."""

    @abc.abstractmethod
    def current_tasks(self) -> list[Task]:
        """The task each env is running now."""

    @abc.abstractmethod
    def rng_state(self) -> dict[str, Any]:
        """Where the task and transition streams stand, as JSON-able data (saved with a checkpoint)."""

    @abc.abstractmethod
    def set_rng_state(self, state: dict[str, Any]) -> None:
        """Continue the streams from a `rng_state()`; takes effect at the next `reset()`, which a resumed run
        calls first, so that it draws new tasks instead of repeating the ones from the start of the run."""

    def snapshot(self) -> dict[str, np.ndarray] | None:
        """The whole state of the running meta-episodes as numpy arrays, for `restore_snapshot` to continue them
        exactly; None where it cannot be read back (a Gymnasium env's internals) or before the first reset."""
        return None

    def restore_snapshot(self, snapshot: dict[str, np.ndarray]) -> None:
        """Continue from a `snapshot()`: the next `step` is the one that would have followed it."""
        raise NotImplementedError(f"{type(self).__name__} cannot restore a snapshot")

    def close(self) -> None:
        """Release resources (no-op unless an implementation holds any)."""

    def _check_actions(self, actions: Any) -> np.ndarray:
        """Validate an action batch; return discrete int32[N] or continuous f32[N, A] as numpy."""
        array = np.asarray(actions)
        n, a = self.num_envs, self.action_dim
        if self.discrete:
            if array.shape == (n, a) and np.issubdtype(array.dtype, np.floating):
                if np.isnan(array).any():
                    raise ValueError("one-hot action batch contains NaN; check the policy output")
                return np.argmax(array, axis=-1).astype(np.int32)
            if array.shape != (n,) or not np.issubdtype(array.dtype, np.integer):
                raise ValueError(
                    f"expected discrete actions as int[{n}] or one-hot f32[{n}, {a}], "
                    f"got shape {array.shape} dtype {array.dtype}"
                )
            if ((array < 0) | (array >= a)).any():
                raise ValueError(f"discrete actions must be in [0, {a}), got {array}")
            return array.astype(np.int32)
        if array.shape != (n, a):
            raise ValueError(f"expected actions of shape ({n}, {a}) (num_envs, action_dim), got {array.shape}")
        array = array.astype(np.float32, copy=False)
        if np.isnan(array).any():
            bad_envs = np.flatnonzero(np.isnan(array).any(-1))
            raise ValueError(f"action batch contains NaN (envs {bad_envs.tolist()}); check the policy output")
        return array


def _stack_tasks(tasks: Sequence[Task]) -> Task:
    return jax.tree_util.tree_map(lambda *leaves: np.stack([np.asarray(x) for x in leaves]), *tasks)


def _unstack_tasks(stacked: Task, n: int) -> list[Task]:
    stacked = to_numpy_tree(stacked)
    return [jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], stacked) for i in range(n)]


def _select(mask: jax.Array, on_true: Any, on_false: Any) -> Any:
    """Per-env choice between two batched pytrees (mask bool[N])."""

    def pick(a, b):
        return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)

    return jax.tree_util.tree_map(pick, on_true, on_false)


class _TreePacker:
    """Packs a pytree of 32-bit-or-narrower arrays into one uint32 buffer and back (exactly).

    A jitted call pays a few microseconds per argument and result leaf; packing the carried state into a
    single buffer is what keeps the N=10 step near 10 microseconds instead of ~100.
    """

    def __init__(self, example: Any):
        leaves, self.treedef = jax.tree_util.tree_flatten(example)
        self.shapes = [tuple(leaf.shape) for leaf in leaves]
        self.dtypes = [jnp.dtype(leaf.dtype) for leaf in leaves]
        for dtype in self.dtypes:
            if dtype.itemsize > 4:
                raise TypeError(f"environment state leaves must be 32-bit or narrower, got {dtype}")
        self.sizes = [int(np.prod(shape, dtype=np.int64)) for shape in self.shapes]

    @staticmethod
    def _widened(dtype):
        if dtype == jnp.bool_ or jnp.issubdtype(dtype, jnp.unsignedinteger):
            return jnp.uint32
        return jnp.float32 if jnp.issubdtype(dtype, jnp.floating) else jnp.int32

    def pack(self, tree: Any) -> jax.Array:
        words = []
        for leaf, dtype in zip(jax.tree_util.tree_leaves(tree), self.dtypes):
            wide = jnp.asarray(leaf).astype(self._widened(dtype)).reshape(-1)
            words.append(jax.lax.bitcast_convert_type(wide, jnp.uint32))
        return jnp.concatenate(words)  # uint32[total]

    def unpack(self, buffer: jax.Array) -> Any:
        leaves, start = [], 0
        for shape, dtype, size in zip(self.shapes, self.dtypes, self.sizes):
            wide = jax.lax.bitcast_convert_type(buffer[start : start + size], self._widened(dtype))
            leaves.append(wide.astype(dtype).reshape(shape))
            start += size
        return jax.tree_util.tree_unflatten(self.treedef, leaves)


class _Carry(NamedTuple):
    """Everything FunctionalVectorEnv keeps between calls (batched over N envs unless noted)."""

    key_data: jax.Array  # uint32[N, 2]: raw per-env keys (MUST stay the first field: reset reads it by slicing)
    meta_state: MetaState
    needs_reset: jax.Array  # bool[N]: the last step was is_last
    queue: Task  # tasks [Q, ...] waiting for auto-resets (Q >= 1; only the first queue_len count)
    queue_len: jax.Array  # int32 scalar
    queue_pos: jax.Array  # int32 scalar: next queue entry to hand out


class FunctionalVectorEnv(VectorMetaEnv):
    """N copies of a ``MetaEpisodeFn`` in one jitted, vmapped step; auto-reset tasks sampled inside jit.

    The carried state lives in ONE packed uint32 buffer and each step returns ONE f32[N, D + 5] array
    (obs, reward, is_first, is_last, is_terminal, sub_episode), split into a ``StepBatch`` on the host:
    per-leaf dispatch costs would otherwise dominate at small N.
    """

    can_snapshot = True

    def __init__(self, meta_fn: MetaEpisodeFn, num_envs: int, seed: int):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.meta_fn = meta_fn
        self.num_envs = int(num_envs)
        self.obs_dim = meta_fn.obs_dim_aug
        self.action_dim = meta_fn.env.action_dim
        self.discrete = bool(meta_fn.env.discrete)
        self.meta_episode_length = meta_fn.meta_episode_length
        self.sub_episode_length = meta_fn.sub_episode_length
        self.num_sub_episodes = meta_fn.num_sub_episodes
        keys = jax_keys_from_rng(np.random.default_rng(seed), self.num_envs)
        self._initial_key_data = np.asarray(jax.random.key_data(keys))  # uint32[N, 2]
        self._sample_many = jax.jit(jax.vmap(meta_fn.env.sample_task))
        self._task_shapes = jax.eval_shape(self._sample_many, keys)  # leaves [N, ...]
        self._compiled: dict[int, tuple[_TreePacker, Callable, Callable]] = {}  # queue size -> functions
        self._packer: _TreePacker | None = None
        self._step_fn: Callable | None = None
        self._buffer: jax.Array | None = None  # uint32[total]: the packed _Carry
        self._queue_size = 1  # task-queue entries of the compiled functions in use

    # -- pure parts ---------------------------------------------------------------------------

    # Randomness: each env carries an "episode key" fixed for its meta-episode. The transition at meta time t
    # uses fold_in(episode_key, t) (dead code, so free, for deterministic envs such as PRN); a reset uses
    # split(fold_in(episode_key, H), 3) = (next episode key, task key, reset key). t < H, so the two never
    # collide. Splitting every key on every step would cost more than the whole PRN step at small N.

    def _fresh_episodes(self, episode_keys, tasks, use_given):
        """New meta-episodes for all envs: (next key_data, meta_state, obs f32[N, D], tasks).

        ``use_given`` (bool, scalar or [N]) picks ``tasks`` over freshly sampled ones.
        """
        horizon = jnp.full(self.num_envs, self.meta_episode_length, jnp.uint32)
        reset_base = jax.vmap(jax.random.fold_in)(episode_keys, horizon)
        next_keys, task_keys, reset_keys = _split_each(reset_base, 3)
        sampled = jax.vmap(self.meta_fn.env.sample_task)(task_keys)
        tasks = _select(jnp.broadcast_to(use_given, (self.num_envs,)), tasks, sampled)
        meta_state, obs = jax.vmap(self.meta_fn.reset)(reset_keys, tasks)
        return jax.random.key_data(next_keys), meta_state, obs

    def _reset_impl(self, key_data, tasks, use_given_tasks, queue, queue_len) -> tuple[_Carry, jax.Array]:
        key_data, meta_state, obs = self._fresh_episodes(jax.random.wrap_key_data(key_data), tasks, use_given_tasks)
        needs_reset = jnp.zeros(self.num_envs, bool)
        return _Carry(key_data, meta_state, needs_reset, queue, queue_len, jnp.array(0, jnp.int32)), obs

    def _step_impl(self, carry: _Carry, actions) -> tuple[_Carry, StepBatch]:
        episode_keys = jax.random.wrap_key_data(carry.key_data)
        needs = carry.needs_reset  # bool[N]
        step_keys = jax.vmap(jax.random.fold_in)(episode_keys, carry.meta_state.t.astype(jnp.uint32))
        moved = jax.vmap(self.meta_fn.transition)(step_keys, carry.meta_state, actions)

        def with_resets(_):
            # tasks for the envs that reset now: queue first (in env order), then the sampler
            rank = jnp.cumsum(needs) - 1  # int[N]: order among resetting envs
            queue_index = carry.queue_pos + rank
            from_queue = needs & (queue_index < carry.queue_len)
            queue_size = jax.tree_util.tree_leaves(carry.queue)[0].shape[0]
            queued = jax.tree_util.tree_map(lambda q: q[jnp.clip(queue_index, 0, queue_size - 1)], carry.queue)
            key_data, reset_state, reset_obs = self._fresh_episodes(episode_keys, queued, from_queue)
            return (
                _select(needs, key_data, carry.key_data),
                _select(needs, reset_state, moved.meta_state),
                jnp.where(needs[:, None], reset_obs, moved.obs),
                carry.queue_pos + jnp.sum(from_queue, dtype=jnp.int32),
            )

        def without_resets(_):
            return carry.key_data, moved.meta_state, moved.obs, carry.queue_pos

        # a real branch (not vmapped): task sampling and resets run only on the rare steps that need them
        key_data, meta_state, obs, queue_pos = jax.lax.cond(jnp.any(needs), with_resets, without_resets, None)
        batch = StepBatch(
            obs=obs,
            reward=jnp.where(needs, 0.0, moved.reward).astype(jnp.float32),
            is_first=needs,
            is_last=~needs & moved.is_last,
            is_terminal=~needs & moved.is_last & moved.terminated,
            sub_episode=meta_state.sub_episode,
        )
        carry = _Carry(key_data, meta_state, batch.is_last, carry.queue, carry.queue_len, queue_pos)
        return carry, batch

    def _functions(self, queue_size: int) -> tuple[_TreePacker, Callable, Callable]:
        """(packer, jitted reset, jitted step) for a queue of ``queue_size`` entries (compiled once each)."""
        if queue_size not in self._compiled:
            queue = jax.tree_util.tree_map(
                lambda s: jax.ShapeDtypeStruct((queue_size,) + s.shape[1:], s.dtype), self._task_shapes
            )
            example_carry, _ = jax.eval_shape(
                self._reset_impl, self._initial_key_data, self._task_shapes, jnp.array(True), queue, jnp.array(0)
            )
            packer = _TreePacker(example_carry)

            def reset_packed(key_data, tasks, use_given_tasks, queue, queue_len):
                carry, obs = self._reset_impl(key_data, tasks, use_given_tasks, queue, queue_len)
                return packer.pack(carry), obs

            def step_packed(buffer, actions):
                carry, batch = self._step_impl(packer.unpack(buffer), actions)
                flags = [batch.reward, batch.is_first, batch.is_last, batch.is_terminal, batch.sub_episode]
                flags = jnp.stack(flags, -1)  # f32[N, 5]
                return packer.pack(carry), jnp.concatenate([batch.obs, flags.astype(jnp.float32)], -1)  # f32[N, D+5]

            self._compiled[queue_size] = (packer, jax.jit(reset_packed), jax.jit(step_packed, donate_argnums=0))
        return self._compiled[queue_size]

    def _current_key_data(self) -> np.ndarray:
        if self._buffer is None:
            return self._initial_key_data
        return np.asarray(self._buffer[: 2 * self.num_envs]).reshape(self.num_envs, 2)  # key_data is leaf 0

    # -- public interface ---------------------------------------------------------------------

    def reset(self, tasks: Sequence[Task] | None = None) -> np.ndarray:
        key_data = self._current_key_data()
        if tasks is None:
            given = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), self._task_shapes)  # unused
            queue, queue_len, use_given = _head(given), 0, False
        else:
            tasks = list(tasks)
            if len(tasks) < self.num_envs:
                raise ValueError(f"reset(tasks=...) needs at least num_envs={self.num_envs} tasks, got {len(tasks)}")
            given = _stack_tasks(tasks[: self.num_envs])
            rest = tasks[self.num_envs :]
            queue, queue_len, use_given = (_stack_tasks(rest) if rest else _head(given)), len(rest), True
        queue_size = jax.tree_util.tree_leaves(queue)[0].shape[0]
        self._packer, reset_fn, self._step_fn = self._functions(queue_size)
        self._queue_size = queue_size
        self._buffer, obs = reset_fn(key_data, given, jnp.array(use_given), queue, jnp.array(queue_len, jnp.int32))
        return np.asarray(obs)

    def step(self, actions: Any) -> StepBatch:
        if self._buffer is None:
            raise RuntimeError("call reset() before step()")
        actions = self._check_actions(actions)
        self._buffer, packed = self._step_fn(self._buffer, actions)
        packed = np.asarray(packed)  # f32[N, D+5]
        d = self.obs_dim
        return StepBatch(
            obs=packed[:, :d],
            reward=packed[:, d],
            is_first=packed[:, d + 1] > 0,
            is_last=packed[:, d + 2] > 0,
            is_terminal=packed[:, d + 3] > 0,
            sub_episode=packed[:, d + 4].astype(np.int32),
        )

    def sample_tasks(self, n: int, seed: int) -> list[Task]:
        keys = jax_keys_from_rng(np.random.default_rng(seed), n)
        return _unstack_tasks(self._sample_many(keys), n)

    def rng_state(self) -> dict[str, Any]:
        """The per-env episode keys; the next reset derives the following meta-episodes' keys from them, as the
        auto-reset at the end of the running meta-episodes would have."""
        return {"key_data": self._current_key_data().tolist()}

    def set_rng_state(self, state: dict[str, Any]) -> None:
        key_data = np.asarray(state["key_data"], np.uint32)
        if key_data.shape != self._initial_key_data.shape:
            raise ValueError(f"saved env keys have shape {key_data.shape}, this vector env needs "
                             f"{self._initial_key_data.shape} (was num_envs changed?)")
        self._initial_key_data, self._buffer = key_data, None

    def current_tasks(self) -> list[Task]:
        if self._buffer is None:
            raise RuntimeError("call reset() first")
        return _unstack_tasks(self._packer.unpack(self._buffer).meta_state.task, self.num_envs)

    def snapshot(self) -> dict[str, np.ndarray] | None:
        """The packed carry (keys, meta-episode states, task queue) and the queue size it was compiled for."""
        if self._buffer is None:
            return None
        # a copy: the next step donates the device buffer a view would point into
        return {"buffer": np.array(self._buffer, copy=True), "queue_size": np.asarray(self._queue_size, np.int64)}

    def restore_snapshot(self, snapshot: dict[str, np.ndarray]) -> None:
        queue_size = int(snapshot["queue_size"])
        packer, _, step_fn = self._functions(queue_size)
        buffer = np.asarray(snapshot["buffer"], np.uint32)
        if buffer.shape != (sum(packer.sizes),):
            raise ValueError(f"saved env state has {buffer.size} words, this vector env needs {sum(packer.sizes)} "
                             f"(was num_envs or the env changed?)")
        self._packer, self._step_fn, self._queue_size = packer, step_fn, queue_size
        self._buffer = jnp.asarray(buffer)


def _spawn_seeds(entropy, n: int) -> list[int]:
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(entropy).spawn(n)]


def _split_each(keys: jax.Array, num: int) -> tuple[jax.Array, ...]:
    """Split every key of key[N] into ``num`` keys; returns ``num`` arrays key[N]."""
    split = jax.vmap(lambda key: jax.random.split(key, num))(keys)  # key[N, num]
    return tuple(split[:, i] for i in range(num))


def _head(stacked: Task) -> Task:
    """The first entry of a stacked task pytree, kept stacked ([1, ...]): an empty queue's placeholder."""
    return jax.tree_util.tree_map(lambda leaf: leaf[:1], stacked)


class GymnasiumVectorEnv(VectorMetaEnv):
    """A Python list of ``MetaEpisode``-wrapped Gymnasium envs with the same conventions.

    Seeding: ``seed`` is split into one seed per env, used at that env's first reset; its task sampler and
    the inner env then continue their own streams, so the same seed gives the same tasks and trajectories.
    There is no `snapshot`: a Gymnasium env's state cannot be read back in general, so a resumed run starts new
    meta-episodes from reseeded envs (`set_rng_state`) instead of continuing the ones under way.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gymnasium.Env]],
        seed: int,
        reward_in_obs: bool = True,
        time_in_obs: bool = True,
        sub_episode_length: int | None = None,
        num_sub_episodes: int | None = None,
    ):
        if len(env_fns) < 1:
            raise ValueError("GymnasiumVectorEnv needs at least one env constructor")
        self.envs = [
            MetaEpisode(fn(), sub_episode_length, num_sub_episodes, reward_in_obs, time_in_obs) for fn in env_fns
        ]
        first = self.envs[0]
        self.num_envs = len(self.envs)
        self.image_shape = first.image_shape
        vector_space = first.observation_space[VECTOR_KEY] if self.image_shape else first.observation_space
        self.obs_dim = int(vector_space.shape[0])
        space = first.action_space
        self.discrete = isinstance(space, gymnasium.spaces.Discrete)
        if not self.discrete and not (isinstance(space, gymnasium.spaces.Box) and len(space.shape) == 1):
            raise TypeError(f"action space must be Discrete or a 1-D Box, got {space}")
        self.action_dim = int(space.n) if self.discrete else int(space.shape[0])
        self.sub_episode_length = first.sub_episode_length
        self.num_sub_episodes = first.num_sub_episodes
        self.meta_episode_length = first.meta_episode_length
        self._seed, self._resets = int(seed), 0
        self._env_seeds = _spawn_seeds(seed, self.num_envs)
        self._seeded = False
        self._needs_reset = np.zeros(self.num_envs, bool)
        self._queue: list[Task] = []
        self._tasks: list[Task | None] = [None] * self.num_envs
        self._started = False

    def _reset_one(self, i: int, task: Task | None) -> Observation:
        options = None if task is None else {"task": task}
        seed = None if self._seeded else self._env_seeds[i]
        obs, info = self.envs[i].reset(seed=seed, options=options)
        self._tasks[i] = info["task"]
        self._resets += 1
        return obs

    def reset(self, tasks: Sequence[Task] | None = None) -> Observation:
        if tasks is not None:
            tasks = list(tasks)
            if len(tasks) < self.num_envs:
                raise ValueError(f"reset(tasks=...) needs at least num_envs={self.num_envs} tasks, got {len(tasks)}")
            self._queue = tasks[self.num_envs :]
        else:
            self._queue = []
        obs = [self._reset_one(i, None if tasks is None else tasks[i]) for i in range(self.num_envs)]
        self._seeded = True
        self._started = True
        self._needs_reset[:] = False
        return stack(obs)

    def step(self, actions: Any) -> StepBatch:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        actions = self._check_actions(actions)
        n = self.num_envs
        vector = np.zeros((n, self.obs_dim), np.float32)
        image = None if self.image_shape is None else np.zeros((n, *self.image_shape), np.uint8)
        reward = np.zeros(n, np.float32)
        is_first = self._needs_reset.copy()
        is_last = np.zeros(n, bool)
        is_terminal = np.zeros(n, bool)
        sub_episode = np.zeros(n, np.int32)
        for i, env in enumerate(self.envs):
            if self._needs_reset[i]:
                obs_i = self._reset_one(i, self._queue.pop(0) if self._queue else None)
            else:
                action = int(actions[i]) if self.discrete else actions[i]
                obs_i, reward[i], _, is_last[i], info = env.step(action)
                is_terminal[i] = is_last[i] and info["inner_terminated"]
                sub_episode[i] = info["sub_episode"]
            if image is None:
                vector[i] = obs_i
            else:
                vector[i], image[i] = obs_i[VECTOR_KEY], obs_i[IMAGE_KEY]
        self._needs_reset = is_last.copy()
        obs = vector if image is None else {VECTOR_KEY: vector, IMAGE_KEY: image}
        return StepBatch(obs, reward, is_first, is_last, is_terminal, sub_episode)

    def sample_tasks(self, n: int, seed: int) -> list[Task]:
        rng = np.random.default_rng(seed)
        return [self.envs[0].sample_task(rng) for _ in range(n)]

    def rng_state(self) -> dict[str, Any]:
        """The seed and the number of meta-episodes started: a Gymnasium env's generators cannot be read back in
        general, so a restored env is reseeded from (seed, resets so far), a fresh stream no earlier reset used."""
        return {"seed": self._seed, "resets": self._resets}

    def set_rng_state(self, state: dict[str, Any]) -> None:
        self._seed, self._resets = int(state["seed"]), int(state["resets"])
        self._env_seeds = _spawn_seeds([self._seed, self._resets], self.num_envs)
        self._seeded = False

    def current_tasks(self) -> list[Task]:
        if not self._started:
            raise RuntimeError("call reset() first")
        return list(self._tasks)

    def close(self) -> None:
        for env in self.envs:
            env.close()
