"""``train_rl2`` / ``train_varibad`` / ``train_hyperx`` / ``train_agent``: the in-memory Python API, an agent
instance on any functional env, trained by the one run loop (``runs.loop.RunLoop.in_memory``) without a run
directory.

Iterations run in compiled chunks (one ``jax.lax.scan`` of several collection + update iterations per call); after
each chunk the per-iteration metrics come to the host, go to ``log_fn`` and the history, and the policy is scored on
the fixed held-out tasks when an evaluation is due (and always at the end).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from mamba_rl.baselines.held_out import HeldOutEvaluator
from mamba_rl.baselines.hyperx import HyperX, HyperXConfig
from mamba_rl.baselines.learner import BaselineLearner
from mamba_rl.baselines.rl2 import RL2, RL2Config
from mamba_rl.baselines.varibad import VariBAD, VariBADConfig
from mamba_rl.envs.core import FunctionalEnv
from mamba_rl.envs.registry import make_functional
from mamba_rl.evaluate import HELD_OUT_SEED
from mamba_rl.runs.loop import RunLoop


@dataclass
class TrainResult:
    agent: Any  # RL2, VariBAD or HyperX
    state: Any  # the agent's state (RL2State, VariBADState or HyperXState)
    history: list[dict[str, float]] = field(default_factory=list)  # one row per iteration
    evaluations: list[dict[str, Any]] = field(default_factory=list)  # one row per held-out evaluation

    @property
    def params(self) -> Any:
        return self.state.params


def resolve_functional_env(env: str | FunctionalEnv, env_kwargs: dict[str, Any] | None = None) -> FunctionalEnv:
    """A functional env from an instance or an id (``PRN``, ``mamba_rl/Rooms3-v0``, ...)."""
    if isinstance(env, FunctionalEnv):
        if env_kwargs:
            raise ValueError("env_kwargs apply to an env id, not to an env instance")
        return env
    functional = make_functional(env, **(env_kwargs or {}))
    if functional is None:
        raise ValueError(f"{env!r} has no functional (pure-JAX) form, which these functions need; `mamba-rl train "
                         f"--preset rl2` (mamba_rl.train) trains the baselines on it through Gymnasium vector "
                         f"envs")
    return functional


def _train(agent_class: type, config: Any, env: str | FunctionalEnv, total_steps: int, seed: int,
           num_tasks: int | None, env_kwargs: dict[str, Any] | None, loop_options: dict[str, Any]) -> TrainResult:
    if num_tasks is not None:
        config = config.replace(num_tasks=num_tasks)
    return train_agent(agent_class(resolve_functional_env(env, env_kwargs), config), total_steps, seed, **loop_options)


def train_rl2(env: str | FunctionalEnv, total_steps: int, seed: int = 0, num_tasks: int | None = None,
              config: RL2Config | None = None, *, env_kwargs: dict[str, Any] | None = None,
              **loop_options: Any) -> TrainResult:
    """Train RL2 for at least ``total_steps`` env steps; ``loop_options`` as ``train_agent``'s."""
    return _train(RL2, config or RL2Config(), env, total_steps, seed, num_tasks, env_kwargs, loop_options)


def train_varibad(env: str | FunctionalEnv, total_steps: int, seed: int = 0, num_tasks: int | None = None,
                  config: VariBADConfig | None = None, *, env_kwargs: dict[str, Any] | None = None,
                  **loop_options: Any) -> TrainResult:
    """Train VariBAD (VariBAD-Local with ``config.replace(decode_window=10)``) for at least ``total_steps`` env
    steps; ``loop_options`` as ``train_agent``'s."""
    return _train(VariBAD, config or VariBADConfig(), env, total_steps, seed, num_tasks, env_kwargs, loop_options)


def train_hyperx(env: str | FunctionalEnv, total_steps: int, seed: int = 0, num_tasks: int | None = None,
                 config: HyperXConfig | None = None, *, env_kwargs: dict[str, Any] | None = None,
                 **loop_options: Any) -> TrainResult:
    """Train HyperX for at least ``total_steps`` env steps, its bonus weights annealed to 0 over them (unless
    ``config.total_steps`` says otherwise); ``loop_options`` as ``train_agent``'s."""
    config = config or HyperXConfig()
    if config.total_steps is None:
        config = config.replace(total_steps=total_steps)
    return _train(HyperX, config, env, total_steps, seed, num_tasks, env_kwargs, loop_options)


def train_agent(
    agent: Any,
    total_steps: int,
    seed: int = 0,
    *,
    eval_every_steps: int = 1_000_000,
    eval_episodes: int = 100,
    eval_seed: int = HELD_OUT_SEED,
    iterations_per_call: int = 10,
    max_seconds: float | None = None,
    log_fn: Callable[[dict[str, Any]], None] | None = None,
) -> TrainResult:
    """Train ``agent`` (``RL2``, ``VariBAD`` or ``HyperX``) for at least ``total_steps`` env steps (whole
    iterations of N x T), with the run loop of ``mamba-rl train`` (``runs.loop.RunLoop``) kept in memory: no run
    directory, no checkpoints.

    The rows use a run directory's metrics names (metrics.jsonl): ``log_fn`` receives every iteration's row
    (``step``: env steps, ``wall_time``, ``cpu_time``, ``train/updates``: the iteration, ``train/steps_per_second``,
    and ``train/NAME`` for each of the agent's metrics, ``train/episode_return`` the mean return of the
    meta-episodes finished in that iteration) and every evaluation's row (``step``, ``wall_time``, ``cpu_time``,
    ``train/updates``, ``eval/return_mean``, ``eval/return_std``, ``eval/subK_mean``, ``eval/subK_std``,
    ``eval/episodes``, and ``task_set_hash``). Evaluations run before training, after each chunk of
    ``iterations_per_call`` iterations that crosses a multiple of ``eval_every_steps``, and at the end.
    ``max_seconds`` stops early (after the chunk that passes it, with the final evaluation) on a wall-clock budget.
    """
    evaluator = HeldOutEvaluator(agent.meta_fn, agent.deterministic_step, agent.initial_carry, eval_episodes,
                                 eval_seed)
    # log_every 1: every iteration's row, as the history has always held
    learner = BaselineLearner(agent, agent, evaluator, total_steps, seed, log_every=1, chunk=iterations_per_call)
    loop = RunLoop.in_memory(learner, eval_every_steps, log_fn, max_seconds)
    try:
        loop.train()
    finally:
        loop.close()
    run = loop.runs[0]
    return TrainResult(agent, learner.state, run.history, run.evaluations)


def sub_episode_means(row: dict[str, Any]) -> list[float]:
    """The mean held-out return of each sub-episode, from an evaluation row (eval/sub1_mean, eval/sub2_mean, ...)."""
    means, k = [], 1
    while f"eval/sub{k}_mean" in row:
        means.append(row[f"eval/sub{k}_mean"])
        k += 1
    return means
