"""Panda Reacher throughput: panda-gym alone vs our env (without and with the image) vs MetaEpisode over it.

    .venv/bin/python benchmarks/panda_throughput.py --out benchmarks/results/panda_throughput.json

Single env, single process, steps per second, median of ``--repeats`` repeats of ``--steps`` steps with
pre-drawn uniform random actions in [-1, 1]^3 (not timed). Every env is reset after 50 steps (one
sub-episode) and panda-gym's also when it reports success, so resets are timed in every row. The rows take
turns within each repeat.

* ``panda_gym``: panda-gym's own ``PandaReachEnv`` (state observations, no rendering): the simulator alone.
* ``ours_state``: ``PandaReacher(observation_type="state")``: the same physics, our reward, no image.
* ``meta_episode_state``: ``MetaEpisode`` over that: the wrapper's cost, without the image.
* ``ours_image``: ``PandaReacher()``: the 64x64 image observation, rendered every step.
* ``meta_episode_image``: ``MetaEpisode(PandaReacher())``: what the agent steps.
* ``render_64`` / ``render_128``: TinyRenderer frames per second alone (our low-poly arm, shadows off), at the
  observation size and at ``render()``'s size; ``render_64_stock_meshes``: the same camera on panda-gym's stock
  Panda meshes (~100k triangles), the reason the env renders a low-poly copy.

The target: ``ours_state`` and ``meta_episode_state`` at most 20% slower than ``panda_gym``. The machine's load average is recorded.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Callable

import numpy as np

SUB_EPISODE_LENGTH = 50


def step_seconds(env, actions: np.ndarray) -> float:
    """Seconds to step ``env`` (already reset) through ``actions`` (f32[S, 3]), resetting every 50 steps."""
    start = time.perf_counter()
    steps_in_sub = 0
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        steps_in_sub += 1
        if terminated or truncated or steps_in_sub >= SUB_EPISODE_LENGTH:
            env.reset()
            steps_in_sub = 0
    return time.perf_counter() - start


def call_seconds(call: Callable[[], object], count: int) -> float:
    start = time.perf_counter()
    for _ in range(count):
        call()
    return time.perf_counter() - start


def _summary(seconds: list[float], count: int) -> dict:
    rates = [count / s for s in seconds]
    return {"per_s_median": statistics.median(rates), "per_s_min": min(rates), "per_s_max": max(rates),
            "repeats": len(rates), "count_per_repeat": count}


def stock_mesh_render() -> Callable[[], object]:
    """A 64x64 TinyRenderer frame of panda-gym's stock Panda (high-poly meshes) from our camera."""
    import pybullet
    from panda_gym.envs.robots.panda import Panda
    from panda_gym.pybullet import PyBullet

    from mamba_rl.envs.families.panda_reacher import env as pr

    sim = PyBullet(render_mode="rgb_array", renderer="Tiny")
    Panda(sim, block_gripper=True, base_position=np.array(pr.ROBOT_BASE_POSITION), control_type="ee").reset()
    sim.create_plane(z_offset=-0.4)
    sim.create_table(length=1.1, width=0.7, height=0.4, x_offset=-0.3)
    client = sim.physics_client
    view = client.computeViewMatrixFromYawPitchRoll(pr.CAMERA_TARGET, pr.CAMERA_DISTANCE, pr.CAMERA_YAW,
                                                    pr.CAMERA_PITCH, 0.0, 2)
    projection = client.computeProjectionMatrixFOV(pr.CAMERA_FOV, 64 / 60, 0.1, 10.0)
    return lambda: client.getCameraImage(64, 60, view, projection, shadow=0, renderer=pybullet.ER_TINY_RENDERER,
                                         flags=pybullet.ER_NO_SEGMENTATION_MASK)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/panda_throughput.json"))
    args = parser.parse_args()

    from panda_gym.envs import PandaReachEnv

    from mamba_rl.envs.meta import MetaEpisode
    from mamba_rl.envs.families.panda_reacher.env import PandaReacher

    actions = np.random.default_rng(0).uniform(-1, 1, (args.steps, 3)).astype(np.float32)
    envs = {
        "panda_gym": PandaReachEnv(control_type="ee"),
        "ours_state": PandaReacher(observation_type="state"),
        "meta_episode_state": MetaEpisode(PandaReacher(observation_type="state")),
        "ours_image": PandaReacher(),
        "meta_episode_image": MetaEpisode(PandaReacher()),
    }
    image_env = envs["ours_image"]
    renders = {  # name -> (call, calls per repeat)
        "render_64": (lambda: image_env._image(64), 200),
        "render_128": (image_env.render, 100),
        "render_64_stock_meshes": (stock_mesh_render(), 20),
    }
    for env in envs.values():
        env.reset(seed=0)
    load_before = os.getloadavg()
    seconds = {name: [] for name in [*envs, *renders]}
    for _ in range(args.repeats):  # the rows take turns, so a change in the machine's load hits them all
        for name, env in envs.items():
            seconds[name].append(step_seconds(env, actions))
        for name, (call, count) in renders.items():
            seconds[name].append(call_seconds(call, count))
    results = {name: _summary(seconds[name], len(actions)) for name in envs}
    results.update({name: _summary(seconds[name], count) for name, (_, count) in renders.items()})
    for env in envs.values():
        env.close()

    baseline = results["panda_gym"]["per_s_median"]
    slowdown = {name: 1.0 - results[name]["per_s_median"] / baseline
                for name in ("ours_state", "meta_episode_state", "ours_image", "meta_episode_image")}
    report = {
        "what": "single-env steps/s (median of repeats); render rows are frames/s",
        "results": results,
        "slowdown_vs_panda_gym": slowdown,
        "target": "ours_state and meta_episode_state at most 20% slower than panda_gym",
        "target_met": max(slowdown["ours_state"], slowdown["meta_episode_state"]) <= 0.20,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
    }
    print(json.dumps(report, indent=2))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
