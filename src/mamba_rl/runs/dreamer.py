"""The MAMBA / Dreamer learner: collect -> store -> update, with exact-resume state, driven by `loop.RunLoop`.

Step counting: `env_steps` counts real environment transitions (the auto-reset steps that only return a first
observation are not counted). Updates follow the reference `train_ratio` r: after S real steps the agent has
done r * S / K updates (K sub-episodes), on top of `pretrain_updates` after the random prefill.

What a `latest` checkpoint holds of it: the agent state (parameters, optimisers, return normalisation, slow
critic), the replay's position and file manifest, the random streams (the policy's key, the replay-sampling
generator, the envs' task stream), the logging window and, with the functional (pure-JAX) envs, whose state is
saved whole, the meta-episodes under way and the policy's recurrent state: a resumed run then gives the same
metrics, bit for bit on CPU, as the run never stopped. Gymnasium envs cannot be saved whole: there the
meta-episodes under way at the checkpoint are dropped, the episodes finished after it are kept, and the envs
start new meta-episodes from reseeded streams.
"""

from __future__ import annotations

import ctypes
import math
import os
import sys
import time
from collections import defaultdict, deque
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.checkpoint import Checkpointer
from mamba_rl.config import Config, ConfigError
from mamba_rl.dreamer.world_model import Batch
from mamba_rl.evaluate import (HELD_OUT_SEED, EvalResult, NonFiniteEnvironmentOutput, Policy, evaluate_policy,
                               non_finite_output)
from mamba_rl.replay import MetaEpisodeReplay
from mamba_rl.run_setup import build_agent, make_env
from mamba_rl.runs.display import Display
from mamba_rl.runs.learner import Diverged, Every, Rows

RECENT_EPISODES = 20  # training meta-episodes behind `recent_return`


def replay_bytes_per_step(env) -> int:
    """Bytes one stored step takes in the in-memory replay: float32 vector observation, action and reward, three
    flags, and the uint8 image of an image env."""
    image = math.prod(env.image_shape) if env.image_shape is not None else 0
    return 4 * (env.obs_dim + env.action_dim + 1) + 3 + image


def replay_memory_note(env, capacity_steps: int) -> str | None:
    """A warning when a full replay would hold more than 1 GB (image envs), naming the field that bounds it."""
    per_step = replay_bytes_per_step(env)
    total_gb = capacity_steps * per_step / 1e9
    if total_gb <= 1.0:
        return None
    try:
        ram_gb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 1e9
    except (ValueError, OSError, AttributeError):
        ram_gb = float("nan")
    note = (f"note: a full replay holds {capacity_steps:,} steps x {per_step / 1e3:.1f} kB = {total_gb:.1f} GB in "
            f"memory (this machine has {ram_gb:.0f} GB); --set replay_capacity=N bounds it")
    return note + (": lower it, or the run will run out of memory" if total_gb > 0.7 * ram_gb else "")


def wm_horizon(config: Config, env_steps: int, full_length: int) -> int:
    """World-model horizon H' (MAMBA change 3): linear from initial_wm_horizon to the full meta-episode over
    wm_horizon_steps env steps, rounded up to a multiple of horizon_bucket (so each length compiles once)."""
    if config.wm_horizon_steps == 0:
        return full_length
    fraction = min(1.0, env_steps / config.wm_horizon_steps)
    length = config.initial_wm_horizon + fraction * (full_length - config.initial_wm_horizon)
    length = int(math.ceil(length / config.horizon_bucket) * config.horizon_bucket)
    return int(min(max(length, 2), full_length))


def updates_due(config: Config, env_steps: int, num_sub_episodes: int) -> int:
    """Total updates owed after `env_steps` real steps (pretraining excluded)."""
    return int(config.train_ratio * env_steps / num_sub_episodes)


def prefill_steps(config: Config, num_envs: int, meta_episode_length: int) -> int:
    """Env steps the random prefill takes: the N envs finish their meta-episodes together, so the prefill of P
    meta-episodes ends after ceil(P / N) rounds of N x H steps (fewer if an env terminates early)."""
    return math.ceil(config.prefill_episodes / num_envs) * num_envs * meta_episode_length


def planned_updates(config: Config, num_envs: int, meta_episode_length: int, num_sub_episodes: int) -> int:
    """Updates a fresh run of `config` will have done when it stops (it steps N envs at a time, so it stops at the
    first multiple of N at or past config.steps); 0 when the budget ends inside the random prefill."""
    final_steps = math.ceil(config.steps / num_envs) * num_envs
    if final_steps < prefill_steps(config, num_envs, meta_episode_length):
        return 0
    return config.pretrain_updates + updates_due(config, final_steps, num_sub_episodes)


def check_budget(config: Config, num_envs: int, meta_episode_length: int, num_sub_episodes: int) -> None:
    """Refuse a budget under which no update would run, naming the prefill and a budget that trains."""
    if planned_updates(config, num_envs, meta_episode_length, num_sub_episodes) > 0:
        return
    prefill = prefill_steps(config, num_envs, meta_episode_length)
    if config.train_ratio == 0 and config.pretrain_updates == 0:
        raise ConfigError("train_ratio=0 and pretrain_updates=0: no update would ever run; raise train_ratio")
    if config.train_ratio > 0:
        per_update = num_sub_episodes / config.train_ratio
        after = f"then one update follows every {per_update:,.0f} steps"
    else:
        per_update, after = 0.0, f"then {config.pretrain_updates} pretraining updates follow"
    enough = max(prefill + meta_episode_length * num_envs, 10 * per_update)
    enough = int(math.ceil(enough / 1000) * 1000)
    raise ConfigError(
        f"--steps {config.steps:,} ends inside the random prefill, so no update would run: the prefill takes "
        f"{prefill:,} steps ({config.prefill_episodes} meta-episodes of {meta_episode_length} steps, "
        f"{num_envs} envs at a time), {after}. Use --steps {enough:,} or more, lower prefill_episodes "
        f"(--set prefill_episodes=N), or start with --preset mamba-tiny")


def compile_ahead(fn, args: tuple, compiled: set, display: Display) -> None:
    """Compile the jitted update `fn` for these argument shapes before its first call, then hand the compiler's
    freed memory back to the OS: glibc keeps the heap XLA's compiler frees, and the update's temporaries would come
    on top of it (the peak it saves: docs/results.md, "Memory"). The jitted call that follows finds the executable
    in JAX's compilation cache."""
    signature = (id(fn), tuple((np.shape(x), str(getattr(x, "dtype", ""))) for x in jax.tree_util.tree_leaves(args)))
    if signature in compiled or not hasattr(fn, "lower"):  # a plain function (tests) has nothing to compile
        return
    batch_length = np.shape(args[1].reward)[-1] if hasattr(args[1], "reward") else None
    display.compiling(first=not compiled, batch_length=batch_length)  # once per batch length
    start = time.monotonic()
    fn.lower(*args).compile()
    display.compiled(time.monotonic() - start)
    compiled.add(signature)
    release_freed_memory()


def release_freed_memory() -> None:
    """Return freed heap pages to the OS (glibc's malloc_trim); a no-op where there is no glibc."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def load_checkpoint(config: Config, run_dir: str | Path, checkpoint: str, seed: int = 0) -> tuple[Policy, dict]:
    """A MAMBA / Dreamer run's checkpoint as a `Policy` (deterministic actions: the actor's mode), with its
    metadata."""
    agent = build_agent(config)
    with Checkpointer(Path(run_dir) / "checkpoints") as checkpointer:
        state, metadata = checkpointer.restore(checkpoint, agent.init_state())
    return Policy(agent, state, seed=seed), metadata


class DreamerLearner:
    """One run's env, replay, agent and agent state; its own single member."""

    evaluates_at_start = False  # the first evaluation follows the random prefill

    def __init__(self, config: Config, run_dir: Path, resuming: bool):
        self.config, self.run_dir = config, Path(run_dir)
        self.member_index = 0  # which member of the loop's this is (seeds trained together number theirs)
        self.env = make_env(config, config.num_envs, config.seed)
        self.full_length = self.env.meta_episode_length + 1  # H actions, H + 1 observations
        if not resuming:
            try:
                check_budget(config, self.env.num_envs, self.env.meta_episode_length, self.env.num_sub_episodes)
                if config.replay_capacity < self.full_length:  # the replay would hold nothing to sample from
                    raise ConfigError(f"replay_capacity={config.replay_capacity:,} steps is less than one meta-episode "
                                      f"of {config.env_id} ({self.full_length:,} steps): no update could sample a "
                                      f"batch; give at least {self.full_length:,} (the reference keeps 1,000,000)")
            except ConfigError:
                self.env.close()
                raise
        self.run_dir.mkdir(parents=True, exist_ok=True)
        note = replay_memory_note(self.env, config.replay_capacity)
        if note:
            print(note, file=sys.stderr)
        self.agent = build_agent(config, self.env)
        self.env_steps = 0
        self.updates = 0
        self.recent_returns: deque[float] = deque(maxlen=RECENT_EPISODES)
        self._compiled: set = set()  # (function, argument shapes) already compiled by `compile_ahead`
        self._resumed: tuple[dict, dict | None] | None = None  # (metadata, extras) that `start` continues from
        if resuming:  # `restore` loads them from the checkpoint and the replay files
            self.replay, self.state = None, None
        else:
            self.replay = MetaEpisodeReplay(self.run_dir / "replay", config.replay_capacity)
            self.replay.defer_deletes = self.env.can_snapshot  # an exact resume needs the files evicted after it
            self.state = self.agent.init_state()
        self._seed_streams(None, None)
        self.members = [self]

    def _seed_streams(self, meta: dict | None, extras: dict | None) -> None:
        """Keys and numpy generators derive from (seed, how far the run got); a resumed run continues the saved ones
        (a checkpoint from before they were saved is seeded anew from its counters)."""
        self.key = jax.random.fold_in(jax.random.PRNGKey(self.config.seed), self.updates)
        self.rng = np.random.default_rng([self.config.seed, self.updates, self.env_steps])
        if extras is not None:
            self.key = jnp.asarray(extras["key"], jnp.uint32)
        if meta is not None and meta.get("rng") is not None:
            self.rng.bit_generator.state = meta["rng"]

    # ----- what the loop reads -----
    @property
    def planned_steps(self) -> int:
        return self.config.steps  # the N envs step together: it ends less than N steps past it

    @property
    def finished(self) -> bool:
        return self.env_steps >= self.config.steps

    @property
    def can_evaluate(self) -> bool:
        return self.prefilled

    @property
    def recent_return(self) -> float | None:
        """Mean return of the last (up to 20) finished training meta-episodes (exploring policy or prefill)."""
        return float(np.mean(self.recent_returns)) if self.recent_returns else None

    def evaluate(self, check_stop: Callable | None = None) -> EvalResult:
        policy = Policy(self.agent, self.state, seed=self.config.seed)
        try:
            return evaluate_policy(policy, self.config.eval_tasks, HELD_OUT_SEED, on_progress=check_stop)
        except NonFiniteEnvironmentOutput as error:  # the environment's fault, reported as training's NaN stop
            raise Diverged(f"{error} (the evaluation at env step {self.env_steps:,} of {self.config.env_id})",
                           member=self.member_index) from None

    # ----- checkpoints -----
    def state_template(self) -> Any:
        return self.agent.init_state()

    def saved_state(self, name: str) -> tuple[Any, dict[str, Any], dict[str, Any] | None]:
        meta = {"replay_next_index": self.replay.next_index, "env_rng": self.env.rng_state(),
                "rng": self.rng.bit_generator.state, "replay_files": self.replay.file_manifest(),
                "collection": {"prefilled": self.prefilled, "log_clock": self._log_clock.next,
                               "metric_sums": dict(self.metric_sums), "finished_returns": self.finished_returns,
                               "recent_returns": list(self.recent_returns)}}
        return self.state, meta, self._collection_extras() if name == "latest" else None

    def _collection_extras(self) -> dict[str, Any]:
        """The arrays a resumed run continues from: the policy's key and, where the envs can be saved whole, their
        state, the meta-episodes under way, the last observations and the policy's recurrent state."""
        extras: dict[str, Any] = {"key": np.asarray(self.key)}
        snapshot = self.env.snapshot() if self.env.can_snapshot else None
        if snapshot is not None:
            extras.update(env=snapshot, episodes=self.replay.under_way_snapshot(self.obs, self.full_length),
                          obs=jax.tree_util.tree_map(np.asarray, self.obs), is_first=np.asarray(self.is_first),
                          carry={str(i): np.asarray(leaf) for i, leaf in enumerate(jax.tree_util.tree_leaves(
                              self.carry))})
        return extras

    def saved(self, name: str) -> None:
        if name == "latest":
            self.replay.delete_evicted_files()
        release_freed_memory()  # what the evaluation and the checkpoint writer freed, before the next update

    def restore(self, state: Any, meta: dict[str, Any], extras: dict[str, Any] | None) -> list[str]:
        """The checkpoint `latest`. Where the training envs were saved whole (the functional envs), the run continues
        exactly: the replay is cut back to the checkpoint's episodes (the envs collect the later ones again), and
        `start` restores the meta-episodes under way, the policy state and the logging window. Otherwise
        (Gymnasium envs) the episodes finished after the checkpoint are kept and counted, and the meta-episodes
        under way are dropped (the envs start new ones). Returns where the run's files no longer match it."""
        # Uncommitted arrays, as a fresh run's: the update lowers to the same program (one a cache may hold)
        self.state = jax.tree_util.tree_map(
            lambda x: x if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else jnp.asarray(np.asarray(x)), state)
        replay_dir, capacity = self.run_dir / "replay", self.config.replay_capacity
        if extras is not None and "env" in extras and self.env.can_snapshot:
            self.replay = MetaEpisodeReplay.load(replay_dir, capacity, resume_at=int(meta["replay_next_index"]))
            self.env_steps = int(meta["env_steps"])
        else:
            self.replay = MetaEpisodeReplay.load(replay_dir, capacity)
            later = [self.replay[i] for i, index in enumerate(self.replay.episode_indices)
                     if index >= meta["replay_next_index"]]
            self.env_steps = int(meta["env_steps"]) + sum(len(ep["reward"]) - 1 for ep in later)
        self.replay.defer_deletes = self.env.can_snapshot
        self.updates = int(meta["updates"])
        if meta.get("env_rng") is not None:  # the training envs' task stream continues where it was
            self.env.set_rng_state(meta["env_rng"])
        self._seed_streams(meta, extras)
        self._resumed = (meta, extras)
        problems = []
        if "replay_files" in meta:  # checkpoints from before the manifest was saved are not checked
            # the files from replay_next_index on were finished after the checkpoint (collected again, or kept)
            differences = self.replay.manifest_differences(meta["replay_files"], int(meta["replay_next_index"]))
            problems += [f"replay files {difference}" for difference in differences]
        if extras is None:
            problems.append("the checkpoint's extras/ (the policy's key and the envs under way) is missing")
        return problems

    # ----- training -----
    def start(self, display: Display, check_stop: Callable[[], None]) -> None:
        """Reset the training envs and the logging window; a resumed run restores what its checkpoint saved of them
        (all of it where the envs can be saved whole, see `restore`)."""
        self.display, self.check_stop = display, check_stop
        c, env = self.config, self.env
        self.obs = env.reset()
        self.replay.begin(self.obs, env.action_dim)
        self.is_first = np.ones(env.num_envs, bool)
        self.carry = self.agent.init_carry(env.num_envs)
        self.metric_sums: dict[str, list[float]] = defaultdict(list)
        self.finished_returns: list[float] = []  # training meta-episodes finished since the last metrics row
        self.prefilled = self.replay.num_episodes >= c.prefill_episodes
        self._log_clock = Every(c.log_every, self.env_steps)
        self._start_time, self._start_steps = time.time(), self.env_steps
        if self._resumed is not None:
            self._restore_collection(*self._resumed)
            self._resumed = None

    def _restore_collection(self, meta: dict[str, Any], extras: dict[str, Any] | None) -> None:
        saved = meta.get("collection")
        if saved is not None:  # a checkpoint from before these were saved starts them anew
            self.metric_sums.update({key: list(values) for key, values in saved["metric_sums"].items()})
            self.finished_returns = list(saved["finished_returns"])
            self.recent_returns.extend(saved["recent_returns"])
            self.prefilled = self.prefilled or bool(saved["prefilled"])
            # the log clock: its own entry, or the first of the three clocks of an older checkpoint
            self._log_clock.next = int(saved["log_clock"] if "log_clock" in saved else saved["clocks"][0])
        if extras is None or "env" not in extras or not self.env.can_snapshot:
            return
        self.env.restore_snapshot(extras["env"])
        self.obs = extras["obs"]
        self.replay.restore_under_way(extras["episodes"], self.obs)
        self.is_first = np.asarray(extras["is_first"], bool)
        leaves, treedef = jax.tree_util.tree_flatten(self.carry)
        self.carry = jax.tree_util.tree_unflatten(
            treedef, [jnp.asarray(extras["carry"][str(i)], leaf.dtype) for i, leaf in enumerate(leaves)])

    def catch_up(self) -> Rows:
        """The updates a run stopped between a step and its updates still owes, and its metrics row if one is due."""
        self.train_owed()
        return self.log_if_due()

    def advance(self, until: list[int]) -> Rows:
        """Steps, each followed by the updates it makes due, until env step until[0], a metrics row, or the
        budget."""
        while True:
            self.collect(self.policy_actions())
            self.check_stop()
            self.train_owed()
            rows = self.log_if_due()
            self.display.refresh()
            if rows or self.finished or self.env_steps >= until[0]:
                return rows

    def next_key(self) -> jax.Array:
        self.key, key = jax.random.split(self.key)
        return key

    def batch_length(self) -> int:
        """Time steps of the next training batch (the world-model horizon, or the chunk length)."""
        c = self.config
        return wm_horizon(c, self.env_steps, self.full_length) if c.sampling == "full" else c.chunk_length

    def sample_batch(self) -> Batch:
        return self.replay.sample_batch(self.rng, self.config.batch_size, self.batch_length(), self.config.sampling)

    def train_owed(self) -> None:
        while self.updates_owed() > 0:
            batch, key = self.sample_batch(), self.next_key()
            compile_ahead(self.agent.train_step, (self.state, batch, key), self._compiled, self.display)
            self.display.status(self.update_phase())
            self.state, metrics = self.agent.train_step(self.state, batch, key)
            self.record_update(jax.device_get(metrics))
            self.display.refresh()
            self.check_stop()

    def policy_actions(self) -> np.ndarray:
        """Actions [N, A] for the current observations: uniform random during the prefill, then the actor's."""
        if not self.prefilled:
            return self._random_actions()
        actions, self.carry = self.agent.act(self.state.world_model, self.state.actor, self.carry,
                                             jax.tree_util.tree_map(jnp.asarray, self.obs),
                                             jnp.asarray(self.is_first), self.next_key())
        return np.asarray(actions)

    def collect(self, actions: np.ndarray) -> None:
        """One step of the N training envs; finished meta-episodes go to the replay."""
        step = self.env.step(self.agent.env_actions(actions))
        problem = non_finite_output(step)
        if problem is not None:
            raise Diverged(f"the environment {self.config.env_id} returned a non-finite {problem[0]} at env step "
                           f"{self.env_steps:,} ({problem[1]})", "check the environment's step()",
                           member=self.member_index, stopping="stopping, nothing saved from it")
        is_terminal = step.is_terminal | (step.is_last & self.config.meta_episode_end_terminal)  # bool[N]
        returns = self.replay.add_steps(step, actions.astype(np.float32), is_terminal)
        self.finished_returns += returns
        self.recent_returns.extend(returns)
        self.env_steps += int((~step.is_first).sum())
        self.obs, self.is_first = step.obs, step.is_first
        if not self.prefilled and self.replay.num_episodes >= self.config.prefill_episodes:
            self.prefilled = True
            self.carry = self.agent.init_carry(self.env.num_envs)
            self.is_first = np.ones(self.env.num_envs, bool)  # the policy starts its own latent mid-episode

    def updates_owed(self) -> int:
        """Updates still owed: pretrain_updates right after the prefill, then train_ratio * steps / K in total."""
        if not self.prefilled:
            return 0
        c = self.config
        return c.pretrain_updates + updates_due(c, self.env_steps, self.env.num_sub_episodes) - self.updates

    def update_phase(self) -> str:
        return "pretraining" if self.updates < self.config.pretrain_updates else "training"

    def record_update(self, metrics: dict[str, np.ndarray]) -> None:
        """Count an update that has been applied to `state`; stop the run if one of its losses is not finite."""
        bad = [k for k, v in metrics.items() if not np.isfinite(v)]
        if bad:
            raise Diverged(f"non-finite loss at update {self.updates + 1} ({', '.join(bad)})",
                           "try a lower learning rate (model_lr / actor_lr / critic_lr)", member=self.member_index)
        self.updates += 1
        for k, v in metrics.items():
            self.metric_sums[k].append(float(v))

    def log_if_due(self) -> Rows:
        """The training metrics row (means since the last one) when log_every steps have passed."""
        if not self._log_clock.fire(self.env_steps):
            return []
        elapsed = max(time.time() - self._start_time, 1e-9)
        row = {k: float(np.mean(v)) for k, v in self.metric_sums.items()}
        if self.finished_returns:  # the training meta-episodes' returns, as SB3's ep_rew_mean
            row["train/episode_return"] = float(np.mean(self.finished_returns))
            row["train/episodes"] = len(self.finished_returns)
        row.update({"train/updates": self.updates, "train/replay_episodes": self.replay.num_episodes,
                    "train/steps_per_second": (self.env_steps - self._start_steps) / elapsed,
                    "train/wm_horizon": wm_horizon(self.config, self.env_steps, self.full_length)})
        self.metric_sums.clear()
        self.finished_returns.clear()
        return [(self.member_index, self.env_steps, row)]

    def _random_actions(self) -> np.ndarray:
        n, a = self.env.num_envs, self.env.action_dim
        if self.env.discrete:
            return np.eye(a, dtype=np.float32)[self.rng.integers(0, a, n)]
        return self.rng.uniform(-1.0, 1.0, (n, a)).astype(np.float32)

    def close(self) -> None:
        self.env.close()


__all__ = ["DreamerLearner", "check_budget", "compile_ahead", "load_checkpoint", "planned_updates", "prefill_steps",
           "release_freed_memory", "replay_bytes_per_step", "replay_memory_note", "updates_due", "wm_horizon"]
