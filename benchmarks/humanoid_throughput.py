"""Humanoid-Dir throughput: MuJoCo alone vs Gymnasium's Humanoid-v5 vs our env vs MetaEpisode over it.

    .venv/bin/python benchmarks/humanoid_throughput.py --out benchmarks/results/humanoid_throughput.json

Single env, single process, env steps per second (wall clock and CPU time), median of ``--repeats`` repeats of
``--steps`` steps with pre-drawn uniform random actions in [-1, 1]^17 (not timed). The rows take turns, one
repeat each per round, after one warm-up repeat each. Random actions topple the humanoid every ~25
steps, so every row resets often (when the torso leaves [1, 2], and after T = 200 steps), and resets are timed.

* ``mujoco_raw``: the simulator alone, the loop our env adds its bookkeeping to: write ``ctrl`` (already scaled
  to [-0.4, 0.4]), ``mj_step`` x 5, ``mj_rnePostConstraint``, the 348-value observation assembled into f32, the
  torso height check; a reset is ``mj_resetData`` + the initial pose with uniform noise + ``mj_forward``.
* ``gymnasium_humanoid_v5``: Gymnasium's own ``HumanoidEnv.step`` (its reward, its info dict), for reference.
* ``ours``: ``HumanoidDir.step`` (clip and scale, the reward from the COM before and after, info).
* ``meta_episode``: ``MetaEpisode(HumanoidDir()).step``: what the agent steps (K = 2 sub-episodes).

The target: ``ours`` and ``meta_episode`` at most 20% slower than ``mujoco_raw``, compared in steps per CPU
second (steadier than wall time on a loaded machine). The load average is recorded.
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

SUB_EPISODE_LENGTH = 200


def _summary(wall: list[float], cpu: list[float], count: int) -> dict:
    rates, cpu_rates = [count / s for s in wall], [count / s for s in cpu]
    return {"per_s_median": statistics.median(rates), "per_s_min": min(rates), "per_s_max": max(rates),
            "per_cpu_s_median": statistics.median(cpu_rates), "repeats": len(rates), "count_per_repeat": count}


def env_runner(env, actions: np.ndarray, episode_ends) -> Callable[[], None]:
    """One repeat: ``env.step`` over ``actions``; ``episode_ends(terminated, truncated, steps)`` says when to
    call ``env.reset()``."""
    env.reset(seed=0)

    def run() -> None:
        steps = 0
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            steps += 1
            if episode_ends(terminated, truncated, steps):
                env.reset()
                steps = 0

    return run


def mujoco_raw_runner(actions: np.ndarray) -> Callable[[], None]:
    """One repeat of the bare MuJoCo loop (see the module docstring) over ``actions``."""
    import mujoco

    from mamba_rl.envs.families.humanoid_dir.env import FRAME_SKIP, RESET_NOISE_SCALE, humanoid_model_path

    model = mujoco.MjModel.from_xml_path(humanoid_model_path())
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    ctrls = 0.4 * np.clip(actions.astype(np.float64), -1.0, 1.0)  # scaled before timing: not the simulator's job
    parts = (data.qpos[2:], data.qvel, data.cinert[1:], data.cvel[1:], data.qfrc_actuator[6:], data.cfrc_ext[1:])

    def reset():
        mujoco.mj_resetData(model, data)
        data.qpos[:] = model.qpos0 + rng.uniform(-RESET_NOISE_SCALE, RESET_NOISE_SCALE, model.nq)
        data.qvel[:] = rng.uniform(-RESET_NOISE_SCALE, RESET_NOISE_SCALE, model.nv)
        mujoco.mj_forward(model, data)

    reset()

    def run() -> None:
        steps = 0
        for ctrl in ctrls:
            data.ctrl[:] = ctrl
            mujoco.mj_step(model, data, nstep=FRAME_SKIP)
            mujoco.mj_rnePostConstraint(model, data)
            np.concatenate([part.reshape(-1) for part in parts], dtype=np.float32)
            steps += 1
            if not 1.0 <= data.qpos[2] <= 2.0 or steps >= SUB_EPISODE_LENGTH:
                reset()
                steps = 0

    return run


def time_interleaved(runners: dict[str, Callable[[], None]], count: int, repeats: int) -> dict[str, dict]:
    """Each runner once per round, ``repeats`` rounds, so that a change of load hits every row alike."""
    wall: dict[str, list[float]] = {name: [] for name in runners}
    cpu: dict[str, list[float]] = {name: [] for name in runners}
    for _ in range(repeats):
        for name, run in runners.items():
            wall_start, cpu_start = time.perf_counter(), time.process_time()
            run()
            wall[name].append(time.perf_counter() - wall_start)
            cpu[name].append(time.process_time() - cpu_start)
    return {name: _summary(wall[name], cpu[name], count) for name in runners}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/humanoid_throughput.json"))
    args = parser.parse_args()

    import gymnasium

    from mamba_rl.envs.families.humanoid_dir.env import HumanoidDir
    from mamba_rl.envs.meta import MetaEpisode

    actions = np.random.default_rng(0).uniform(-1.0, 1.0, size=(args.steps, 17)).astype(np.float32)
    load_before = os.getloadavg()
    sub_episode_ends = lambda terminated, truncated, steps: terminated or truncated  # noqa: E731
    gymnasium_ends = lambda terminated, truncated, steps: terminated or steps >= SUB_EPISODE_LENGTH  # noqa: E731
    meta_episode_ends = lambda terminated, truncated, steps: truncated  # noqa: E731
    reference = gymnasium.make("Humanoid-v5").unwrapped
    runners = {
        "mujoco_raw": mujoco_raw_runner(actions),
        "gymnasium_humanoid_v5": env_runner(reference, 0.4 * actions, gymnasium_ends),
        "ours": env_runner(HumanoidDir(), actions, sub_episode_ends),
        "meta_episode": env_runner(MetaEpisode(HumanoidDir()), actions, meta_episode_ends),
    }
    for run in runners.values():  # warm-up
        run()
    rows = time_interleaved(runners, args.steps, args.repeats)
    raw = rows["mujoco_raw"]["per_cpu_s_median"]
    slowdown = {name: 1.0 - row["per_cpu_s_median"] / raw for name, row in rows.items() if name != "mujoco_raw"}
    report = {
        "env": "mamba_rl/HumanoidDir-v0",
        "unit": "env steps per second (5 MuJoCo steps each), single env",
        "rows": rows,
        "slowdown_vs_mujoco_raw": slowdown,
        "slowdown_measure": "1 - (steps per CPU second) / (mujoco_raw's): CPU time is steadier than wall time "
        "on a shared, loaded machine",
        "target": "ours and meta_episode at most 20% slower than mujoco_raw",
        "target_met": bool(slowdown["ours"] <= 0.2 and slowdown["meta_episode"] <= 0.2),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.python_implementation()} "
        f"{platform.python_version()}",
    }
    print(json.dumps(report, indent=2))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
