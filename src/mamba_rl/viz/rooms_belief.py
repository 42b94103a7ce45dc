"""What a trained agent's world model believes about the goals of a Rooms task, step by step (the paper's Figure 2).

At chosen steps of one meta-episode of the trained policy, the world model is asked, for every floor cell, what
reward it predicts on arriving there: from the agent's posterior latent at that step the prior is rolled forward
along the shortest path to the cell (the same prior imagination trains the actor on), and the reward head's
expectation is read at the arrival step, averaged over a few samples of the prior's stochastic latents. Reading
the belief through the prior, not by feeding a made-up observation of the cell to the posterior, keeps the query
meaningful when the observation carries the last reward (`reward_in_obs`) and when the reward head reads the
deterministic state only (`reward_head_input=deter`). For the agent's own cell the path is one "stay" step.

A model that has found a goal predicts +1 there and the step penalty (-0.1) elsewhere; before it has found a
room's goal it spreads its expectation over the room's corners.
"""

from __future__ import annotations

import functools
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np

from mamba_rl.dreamer.dists import twohot_bins, twohot_mean
from mamba_rl.dreamer.rssm import LatentState, features
from mamba_rl.envs.meta import MetaEpisodeFn
from mamba_rl.envs.families.rooms.env import MOVES, ROOM_SIZE, Rooms, goal_cells, is_floor, map_width
from mamba_rl.envs.registry import make_functional
from mamba_rl.runs.agents import agent_of
from mamba_rl.viz.policy_pictures import held_out_task
from mamba_rl.viz.trajectories import PICTURE_TASK_SEED

STAY = 0


@functools.lru_cache(maxsize=None)
def floor_cells(num_rooms: int) -> tuple[tuple[int, int], ...]:
    """Every floor cell (x, y) of Rooms-N, row by row."""
    return tuple((x, y) for y in range(ROOM_SIZE) for x in range(map_width(num_rooms))
                 if bool(is_floor(np.array([x, y]), num_rooms)))


@functools.lru_cache(maxsize=None)
def shortest_paths(num_rooms: int, start: tuple[int, int]) -> dict[tuple[int, int], list[int]]:
    """Breadth-first search from `start`: each floor cell -> the action indices of a shortest path to it
    (`[STAY]` for `start` itself)."""
    floor = set(floor_cells(num_rooms))
    moves = np.asarray(MOVES)
    paths = {start: []}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        for action in range(1, len(moves)):
            nxt = (cell[0] + int(moves[action, 0]), cell[1] + int(moves[action, 1]))
            if nxt in floor and nxt not in paths:
                paths[nxt] = paths[cell] + [action]
                queue.append(nxt)
    paths[start] = [STAY]
    return paths  # cached: do not modify


@functools.lru_cache(maxsize=None)
def longest_path(num_rooms: int) -> int:
    """The most moves any shortest path of Rooms-N takes (from any floor cell to any other)."""
    return max(len(path) for start in floor_cells(num_rooms) for path in shortest_paths(num_rooms, start).values())


@functools.partial(jax.jit, static_argnames=("agent", "samples"))
def predicted_arrival_rewards(agent, world_model_params, deter, stoch, actions, lengths, key, samples: int):
    """The prior rolled along each path from one latent: deter [D], stoch [S, C], actions one-hot [N, L, A],
    lengths int [N] (steps to the target, 1..L) -> the reward predicted on arrival [N], mean over `samples`."""
    world_model = agent.world_model(world_model_params)
    bins = twohot_bins(agent.config.bins)
    n, path_len, _ = actions.shape
    state = LatentState(jnp.broadcast_to(deter, (samples * n, *deter.shape)),
                        jnp.broadcast_to(stoch, (samples * n, *stoch.shape)))
    tiled = jnp.tile(actions, (samples, 1, 1))  # [samples * N, L, A]
    rewards = []
    for step, step_key in enumerate(jax.random.split(key, path_len)):
        state = world_model.rssm.img_step(state, tiled[:, step], step_key)
        rewards.append(twohot_mean(world_model.reward_logits(features(state)), bins))  # [samples * N]
    rewards = jnp.stack(rewards, -1).reshape(samples, n, path_len)
    arrival = jnp.take_along_axis(rewards, (lengths - 1)[None, :, None], -1)[..., 0]  # [samples, N]
    return arrival.mean(0)


@dataclass
class BeliefTrace:
    """One meta-episode of a trained Rooms policy with the world model's reward map at chosen steps."""

    num_rooms: int
    goals: np.ndarray  # int [N, 2]: each room's goal cell
    cells: np.ndarray  # int [H + 1, 2]: the agent's cell at every step (index 0: the start)
    sub_episode: np.ndarray  # int [H + 1]: the sub-episode of each step
    rewards: np.ndarray  # f32 [H]: the reward of each step
    snapshot_steps: list[int]  # the steps at which the maps were taken
    maps: np.ndarray  # f32 [len(snapshot_steps), 3, W]: predicted reward on arriving at each cell (nan: wall)
    own_cell_prediction: np.ndarray  # f32 [H + 1]: the map's value at the agent's own cell, at every step


def default_snapshot_steps(sub_episode_length: int, num_sub_episodes: int, per_sub_episode: int = 3) -> list[int]:
    """Steps spread over each sub-episode: its first step, then evenly (e.g. T = 100, K = 2: 0, 33, 66, 100, ...)."""
    steps = []
    for k in range(num_sub_episodes):
        first = k * sub_episode_length
        steps += [first + (i * sub_episode_length) // per_sub_episode for i in range(per_sub_episode)]
    return steps


def _query_rewards(policy, paths: list[list[int]], key: jax.Array, *, length: int, action_dim: int,
                   samples: int) -> np.ndarray:
    """The predicted reward at the end of each path from the policy's current posterior: f32[len(paths)]."""
    actions = np.zeros((len(paths), length, action_dim), np.float32)  # [N, L, A] one-hot, padded by STAY
    for i, path in enumerate(paths):
        actions[i, np.arange(length), path + [STAY] * (length - len(path))] = 1.0
    lengths = jnp.asarray([len(path) for path in paths], jnp.int32)
    return np.asarray(predicted_arrival_rewards(policy.agent, policy.state.world_model, policy.carry.deter[0],
                                                policy.carry.stoch[0], jnp.asarray(actions), lengths, key, samples))


def trace_belief(policy, num_rooms: int, sub_episode_length: int, num_sub_episodes: int,
                 task_seed: int = PICTURE_TASK_SEED, snapshot_steps: list[int] | None = None, samples: int = 8,
                 seed: int = 0) -> BeliefTrace:
    """Run `policy` (an `evaluate.Policy` trained on Rooms-N) for one meta-episode on the first held-out task of
    `task_seed` (by default the meta-episode pictures' task) and read the world model's reward map at
    `snapshot_steps` (default: `default_snapshot_steps`)."""
    config = policy.config
    env = Rooms(num_rooms, sub_episode_length, num_sub_episodes)
    meta = MetaEpisodeFn(env, reward_in_obs=config.reward_in_obs, time_in_obs=config.time_in_obs)
    horizon = meta.meta_episode_length
    snapshots = sorted(set(default_snapshot_steps(sub_episode_length, num_sub_episodes)
                           if snapshot_steps is None else snapshot_steps))
    if not all(0 <= s <= horizon for s in snapshots):
        raise ValueError(f"snapshot steps must lie in 0..{horizon}, got {snapshots}")
    task = held_out_task(policy, task_seed)  # the meta-episode pictures' task for the same seed
    meta_state, obs = meta.reset(jax.random.PRNGKey(seed), task)
    step_fn = jax.jit(meta.step)
    floor = floor_cells(num_rooms)
    length = longest_path(num_rooms)  # every query padded to it: one compiled query for the whole meta-episode
    maps, own, cells, subs, rewards = [], [], [], [], []
    key = jax.random.PRNGKey(seed + 1)
    policy.reset(1)

    query = functools.partial(_query_rewards, policy, length=length, action_dim=env.action_dim, samples=samples)
    for t in range(horizon + 1):
        cell = tuple(int(v) for v in np.asarray(meta_state.env_state.cell))
        cells.append(cell)
        subs.append(int(meta_state.sub_episode))
        action = policy.act(np.asarray(obs)[None], np.array([t == 0]))  # updates policy.carry to step t's posterior
        key, query_key = jax.random.split(key)
        if t in snapshots:
            paths = shortest_paths(num_rooms, cell)
            grid = np.full((ROOM_SIZE, map_width(num_rooms)), np.nan, np.float32)  # [3, W]
            grid[tuple(np.asarray(floor).T[::-1])] = query([paths[target] for target in floor], query_key)
            maps.append(grid)
            own.append(grid[cell[1], cell[0]])
        else:
            own.append(query([[STAY]], query_key)[0])
        if t == horizon:
            break
        key, step_key = jax.random.split(key)
        meta_state, obs, reward, _, _ = step_fn(step_key, meta_state, jnp.asarray(int(action[0])))
        rewards.append(float(reward))
    return BeliefTrace(num_rooms, np.asarray(goal_cells(task.goal_corners)), np.asarray(cells), np.asarray(subs),
                       np.asarray(rewards, np.float32), snapshots, np.stack(maps), np.asarray(own, np.float32))


def plot_belief(trace: BeliefTrace, path: str | Path, title: str = "") -> Path:
    """The reward maps (green: a predicted goal, red: the step penalty; goals outlined, the path so far in blue)
    and, below, the prediction at the agent's own cell against the reward it got."""
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after use("Agg") (no display), only when a figure is drawn

    width = map_width(trace.num_rooms)
    count = len(trace.snapshot_steps)
    columns = min(count, 3)
    rows = -(-count // columns)
    figure = plt.figure(figsize=(4.2 * columns, 1.5 * rows + 2.4))
    grid = figure.add_gridspec(rows + 1, columns, height_ratios=[1.0] * rows + [1.6])
    cmap = matplotlib.colormaps["RdYlGn"].with_extremes(bad=(0.25, 0.25, 0.25))  # walls (nan) in dark grey
    for i, (step, reward_map) in enumerate(zip(trace.snapshot_steps, trace.maps)):
        axes = figure.add_subplot(grid[i // columns, i % columns])
        image = axes.imshow(reward_map, origin="lower", cmap=cmap, vmin=-1.0, vmax=1.0, extent=(-0.5, width - 0.5,
                                                                                                  -0.5, ROOM_SIZE - 0.5))
        for gx, gy in trace.goals:
            axes.add_patch(plt.Rectangle((gx - 0.5, gy - 0.5), 1, 1, fill=False, edgecolor="gold", linewidth=2))
        sub = trace.sub_episode[step]
        so_far = trace.cells[: step + 1][trace.sub_episode[: step + 1] == sub]
        axes.plot(so_far[:, 0], so_far[:, 1], color="tab:blue", linewidth=1.2)
        axes.plot(*trace.cells[step], "o", color="tab:blue", markersize=6)
        axes.set_title(f"step {step} (sub-episode {sub + 1})", fontsize=9)
        axes.set_xticks([])
        axes.set_yticks([])
    figure.colorbar(image, ax=figure.axes, fraction=0.02, pad=0.01, label="predicted reward on arrival")
    timeline = figure.add_subplot(grid[rows, :])
    steps = np.arange(len(trace.own_cell_prediction))
    timeline.plot(steps, trace.own_cell_prediction, color="tab:green", label="predicted reward at own cell")
    timeline.plot(steps[1:], trace.rewards, color="tab:red", linewidth=0.8, alpha=0.7, label="reward received")
    for step in trace.snapshot_steps:
        timeline.axvline(step, color="grey", linewidth=0.5, linestyle=":")
    timeline.set_xlabel("step of the meta-episode")
    timeline.legend(fontsize=8, loc="upper left")
    if title:
        figure.suptitle(title, fontsize=11)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def rooms_env(env_id: str, env_kwargs: dict | None = None) -> Rooms | None:
    """The Rooms-N env an id (with a run's env_kwargs) builds, or None for any other family."""
    try:
        env = make_functional(env_id, **(env_kwargs or {}))
    except Exception:  # an unknown or non-functional id is simply not Rooms
        return None
    return env if isinstance(env, Rooms) else None


def draw_policy_belief(policy, path: str | Path, task_seed: int = PICTURE_TASK_SEED, title: str = "") -> Path:
    """`trace_belief` + `plot_belief` for MAMBA's (or a Dreamer's) policy on a Rooms-N env (ValueError for any other
    env, or for a model-free baseline: it has no world model to read)."""
    config = policy.config
    if not agent_of(config.agent).world_model:
        raise ValueError(f"the belief picture reads the world model's reward predictions, and a model-free baseline "
                         f"({config.agent}) has none")
    env = rooms_env(config.env_id, config.env_kwargs)
    if env is None:
        raise ValueError(f"the belief picture is for Rooms-N runs, not {config.env_id}")
    trace = trace_belief(policy, env.num_rooms, env.sub_episode_length, env.num_sub_episodes, task_seed)
    return plot_belief(trace, path, title)


__all__ = ["BeliefTrace", "default_snapshot_steps", "draw_policy_belief", "floor_cells", "plot_belief",
           "predicted_arrival_rewards", "rooms_env", "shortest_paths", "trace_belief"]
