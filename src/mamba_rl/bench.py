"""Throughput benchmark: seconds per training update, collection env steps/s, and `act` latency.

Measured on the PRN config (B=16, H=300, L=64, 512 imagination starts, horizon 2) unless overridden. Writes
`throughput.json` and `throughput.png` to the output directory. Times are medians over `repeats` runs after a
warm-up (compilation excluded, reported separately).
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.config import make_config
from mamba_rl.dreamer.world_model import Batch
from mamba_rl.envs.observations import IMAGE_KEY, VECTOR_KEY
from mamba_rl.runs.seeds import stack_seeds
from mamba_rl.run_setup import build_agent, make_env


def _median_time(fn, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return float(np.median(times)), times


def random_batch(env, batch_size: int, length: int, rng: np.random.Generator) -> Batch:
    """A batch with the shapes and flags of real meta-episodes of `env` (contents do not change the cost); image
    envs get random uint8 frames beside the vector part."""
    is_first = np.zeros((batch_size, length), bool)
    is_first[:, 0] = True
    obs = jnp.asarray(rng.normal(size=(batch_size, length, env.obs_dim)), jnp.float32)  # [B, L, D]
    if env.image_shape is not None:
        frames = rng.integers(0, 256, (batch_size, length, *env.image_shape), dtype=np.uint8)  # [B, L, H, W, C]
        obs = {VECTOR_KEY: obs, IMAGE_KEY: jnp.asarray(frames)}
    return Batch(obs=obs,
                 action=jnp.asarray(rng.uniform(-1, 1, (batch_size, length, env.action_dim)), jnp.float32),
                 reward=jnp.asarray(rng.uniform(0, 1, (batch_size, length)), jnp.float32),
                 is_first=jnp.asarray(is_first), is_terminal=jnp.zeros((batch_size, length), bool),
                 mask=jnp.ones((batch_size, length), jnp.float32))


def update_timer(config) -> tuple[Any, dict[str, Any]]:
    """A callable running one training update of `config` on a fixed full-length batch (compiled on return), and
    what it measures: compile seconds and the shapes that set the cost."""
    env = make_env(config, 1, 0)
    agent = build_agent(config, env)
    length = env.meta_episode_length + 1
    batch = random_batch(env, config.batch_size, length, np.random.default_rng(0))
    env.close()
    key = jax.random.PRNGKey(0)
    holder = {"state": agent.init_state(), "key": key}

    def one_update():
        holder["key"], sub = jax.random.split(holder["key"])
        holder["state"], metrics = agent.train_step(holder["state"], batch, sub)
        return metrics

    start = time.perf_counter()
    jax.block_until_ready(one_update())
    info = {"compile_s": time.perf_counter() - start, "sequence_length": length, "batch_size": config.batch_size,
            "imag_starts": config.imag_starts, "wm_indices": config.wm_indices, "imag_horizon": config.imag_horizon}
    return one_update, info


def measure_update(config, repeats: int) -> dict[str, Any]:
    one_update, info = update_timer(config)
    median, times = _median_time(one_update, repeats)
    return {"update_s_median": median, "update_s_all": times, **info}


def measure_seed_scaling(config, seed_counts: list[int], repeats: int) -> dict[str, Any]:
    """Seconds per update of S seeds trained as one batched update (`train_step_seeds`) for each S, against one
    seed's plain `train_step` (S = 1); the counts take turns update by update, so that machine load hits them
    alike. `per_seed_speedup` is per-seed throughput against the first count."""
    env = make_env(config, 1, 0)
    agent = build_agent(config, env)
    length = env.meta_episode_length + 1
    rng = np.random.default_rng(0)
    batches = [random_batch(env, config.batch_size, length, rng) for _ in range(max(seed_counts))]
    keys = iter(jax.random.split(jax.random.PRNGKey(0), (repeats + 1) * max(seed_counts) * len(seed_counts)))
    states, updates, compile_s = {}, {}, {}
    for count in seed_counts:
        if count == 1:
            states[1] = agent.init_state()

            def one(count=1):
                states[count], metrics = agent.train_step(states[count], batches[0], next(keys))
                return metrics
        else:
            states[count] = stack_seeds([agent.init_state() for _ in range(count)])
            batch = stack_seeds(batches[:count])
            active = jnp.ones(count, bool)

            def one(count=count, batch=batch, active=active):
                step_keys = jnp.stack([next(keys) for _ in range(count)])
                states[count], metrics = agent.train_step_seeds(states[count], batch, step_keys, active)
                return metrics
        updates[count] = one
        start = time.perf_counter()
        jax.block_until_ready(one())
        compile_s[count] = time.perf_counter() - start
    times: dict[int, list[float]] = {count: [] for count in seed_counts}
    for _ in range(repeats):
        for count in seed_counts:
            start = time.perf_counter()
            jax.block_until_ready(updates[count]())
            times[count].append(time.perf_counter() - start)
    base = float(np.median(times[seed_counts[0]])) / seed_counts[0]
    rows = []
    for count in seed_counts:
        median = float(np.median(times[count]))
        rows.append({"seeds": count, "update_s_median": median, "update_s_all": times[count],
                     "compile_s": compile_s[count], "per_seed_s": median / count,
                     "per_seed_speedup": base / (median / count)})
    return {"rows": rows, "repeats": repeats, "batch_size": config.batch_size, "sequence_length": length}


def measure_collection(config, repeats: int, steps: int = 300) -> dict[str, Any]:
    """Env steps/s of the acting loop with config.num_envs envs: one jitted policy call + one env step."""
    env = make_env(config, config.num_envs, 0)
    agent = build_agent(config, env)
    state = agent.init_state()
    obs = env.reset()
    is_first = np.ones(env.num_envs, bool)
    carry = agent.init_carry(env.num_envs)
    key = jax.random.PRNGKey(0)

    def act_once(obs, is_first, carry, key):
        key, sub = jax.random.split(key)
        action, carry = agent.act(state.world_model, state.actor, carry, jax.tree_util.tree_map(jnp.asarray, obs),
                                  jnp.asarray(is_first), sub)
        return agent.env_actions(action), carry, key

    action, carry, key = act_once(obs, is_first, carry, key)  # compile
    env.step(action)
    rates, latencies = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        act_time = 0.0
        for _ in range(steps):
            t0 = time.perf_counter()
            action, carry, key = act_once(obs, is_first, carry, key)
            act_time += time.perf_counter() - t0
            step = env.step(action)
            obs, is_first = step.obs, step.is_first
        rates.append(steps * env.num_envs / (time.perf_counter() - start))
        latencies.append(act_time / steps)
    env.close()
    return {"num_envs": env.num_envs, "collect_env_steps_per_s_median": float(np.median(rates)),
            "act_latency_ms_median": 1e3 * float(np.median(latencies))}


SWEEP_TIMED_UPDATES = 2  # updates timed after the compilation, for a sweep's plan
SWEEP_COLLECTION_STEPS = 100


def sweep_timing(config) -> dict[str, Any]:
    """What a MAMBA / Dreamer run of `config` costs here, for the sweep's plan (`sweep.Timing`'s fields): the
    full-length update's compilation and its fastest of SWEEP_TIMED_UPDATES calls, and one collection step."""
    one_update, info = update_timer(config)
    times = []
    for _ in range(SWEEP_TIMED_UPDATES):
        start = time.perf_counter()
        jax.block_until_ready(one_update())
        times.append(time.perf_counter() - start)
    collection = measure_collection(config, repeats=1, steps=SWEEP_COLLECTION_STEPS)
    env = make_env(config, 1, 0)
    shape = env.num_sub_episodes, env.meta_episode_length
    env.close()
    return dict(update_s=min(times), compile_s=info["compile_s"],
                step_call_s=collection["num_envs"] / collection["collect_env_steps_per_s_median"],
                sequence_length=info["sequence_length"], num_sub_episodes=shape[0], meta_episode_length=shape[1])


def run_throughput(output: Path, repeats: int = 10, overrides: dict | None = None, env_id: str = "PRN",
                   preset: str = "mamba", seed_counts: list[int] | None = None) -> dict:
    """seed_counts: also time S seeds as one batched update for each S (e.g. [1, 4])."""
    config = make_config(preset, env_id, overrides or {})
    output.mkdir(parents=True, exist_ok=True)
    print(f"measuring one training update on {env_id} (B={config.batch_size}, L={config.wm_indices}, "
          f"{config.imag_starts} imagination starts, horizon {config.imag_horizon}) ...")
    update = measure_update(config, repeats)
    print(f"  {update['update_s_median']:.3f} s per update (median of {repeats}; compile {update['compile_s']:.1f} s)")
    collection = measure_collection(config, max(3, repeats // 3))
    print(f"  collection: {collection['collect_env_steps_per_s_median']:,.0f} env steps/s with "
          f"{collection['num_envs']} envs; act latency {collection['act_latency_ms_median']:.2f} ms")
    result = {"env_id": env_id, "preset": preset, "overrides": overrides or {}, "update": update,
              "collection": collection,
              "machine": {"platform": platform.platform(), "processor": platform.processor(),
                          "jax": jax.__version__, "devices": [str(d) for d in jax.devices()]}}
    if seed_counts:
        print(f"timing {', '.join(map(str, seed_counts))} seeds as one batched update ...")
        result["seeds"] = measure_seed_scaling(config, seed_counts, repeats)
        for row in result["seeds"]["rows"]:
            print(f"  {row['seeds']} seed(s): {row['update_s_median']:.3f} s per update, {row['per_seed_s']:.3f} s "
                  f"per seed ({row['per_seed_speedup']:.2f}x per-seed throughput)")
    (output / "throughput.json").write_text(json.dumps(result, indent=2))
    _plot(result, output / "throughput.png")
    print(f"written to {output}/throughput.json and throughput.png")
    return result


def _plot(result: dict, path: Path) -> None:
    import matplotlib  # matplotlib loads only when the figure is drawn (start-up time)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after use("Agg"): no display needed

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    times = result["update"]["update_s_all"]
    axes[0].plot(range(1, len(times) + 1), times, "o-")
    axes[0].axhline(1.0, color="green", ls="--", label="target 1.0 s")
    axes[0].axhline(3.0, color="red", ls=":", label="reference code 3.0 s")
    axes[0].set(xlabel="repeat", ylabel="seconds per update", title="training update", ylim=(0, None))
    axes[0].legend()
    c = result["collection"]
    axes[1].bar(["collect env steps/s"], [c["collect_env_steps_per_s_median"]])
    axes[1].set(title=f"collection, {c['num_envs']} envs (act {c['act_latency_ms_median']:.2f} ms)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
