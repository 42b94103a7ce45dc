"""Rendering throughput of the reacher's 64 x 64 top camera, and steps/s of the visual Reacher.

    .venv/bin/python benchmarks/render_throughput.py        # writes benchmarks/results/render_throughput.{json,png}

Frames/s, all in one process, of

* dm_control's ``physics.render(64, 64, camera_id="fixed")`` on the stock reacher.xml, and on a model with
  the ``FAST_RENDER`` settings (the flags set through ``scene_callback``);
* ``mujoco.Renderer`` (``reacher.TopCamera``) on the stock model, then with one more setting turned down at a
  time: a 64 x 64 offscreen buffer (stock 640 x 480), no multisampling (stock 4 samples), a 256 x 256 shadow map
  (stock 2048), no floor reflections, no skybox (= ``FAST_RENDER``); and, rejected, no shadow pass at all.

Each configuration has its own env and camera, the arm moves between frames (random actions, not timed) and
only the render call is timed; the configurations take turns within every repeat, so that a change in the
machine's load hits them alike; frames/s is the median over repeats. Each configuration's images of six arm
poses are compared with the stock ``mujoco.Renderer``'s: mean and max absolute difference, and the number of
arm-coloured pixels (the arm must stay as visible).

Env steps/s (random actions, median of repeats): ``ReacherN.step`` (physics alone), ``ReacherN.step`` +
``TopCamera.render`` (the simulator and the renderer called directly), ``VisualReacher.step`` and
``MetaEpisode(VisualReacher).step``, taking turns within every repeat; the wrappers' overhead is the last two
against the direct calls.

Writes the JSON, a bar chart (same name, ``.png``) and ``render_before_after.png`` (stock, FAST_RENDER,
their difference x4, and the rejected no-shadow-pass image) beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from mamba_rl.envs.meta import MetaEpisode
from mamba_rl.envs.families.reacher.env import FAST_RENDER, STOCK_RENDER, ReacherN, RenderSettings, TopCamera
from mamba_rl.envs.families.visual_reacher.env import VisualReacher

RESULTS = Path(__file__).resolve().parent / "results"
TARGET_FRAMES_PER_S = 200
POSES = [(0.0, 1.57), (0.3, 1.2), (2.0, -2.5), (-1.0, 0.2), (3.0, 2.7), (1.0, 0.0)]  # shoulder, wrist (radians)
NO_SHADOW_PASS = RenderSettings(64, 0, 0, False, False)  # shadowsize 0: MuJoCo skips the shadow pass

# (label, settings, renderer): cumulative, each row turns down one more thing than the row before
MUJOCO_CONFIGS = [
    ("mujoco.Renderer, stock reacher.xml", STOCK_RENDER),
    ("+ offscreen buffer 64x64 (stock 640x480)", RenderSettings(64, None, None, True, True)),
    ("+ no multisampling (stock 4 samples)", RenderSettings(64, 0, None, True, True)),
    ("+ shadow map 256 (stock 2048)", RenderSettings(64, 0, 256, True, True)),
    ("+ no floor reflections", RenderSettings(64, 0, 256, False, True)),
    ("+ no skybox = FAST_RENDER", FAST_RENDER),
    ("rejected: no shadow pass (shadowsize 0)", NO_SHADOW_PASS),
]


class DmControlCamera:
    """dm_control's ``physics.render`` with a ``RenderSettings`` applied to the model (before its first render)."""

    def __init__(self, physics, settings: RenderSettings):
        import mujoco

        self.physics = physics
        model = physics.model.ptr
        if settings.offscreen_size is not None:
            model.vis.global_.offwidth = model.vis.global_.offheight = settings.offscreen_size
        if settings.multisamples is not None:
            model.vis.quality.offsamples = settings.multisamples
        if settings.shadow_map_size is not None:
            model.vis.quality.shadowsize = settings.shadow_map_size

        def set_flags(physics, scene):
            scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = settings.reflections
            scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = settings.skybox

        self._scene_callback = None if settings == STOCK_RENDER else set_flags

    def render(self) -> np.ndarray:
        return self.physics.render(64, 64, camera_id="fixed", scene_callback=self._scene_callback)

    def close(self) -> None:
        self.physics.free()  # frees dm_control's rendering contexts while EGL is still up


def arm_pixel_count(image: np.ndarray) -> int:
    red, blue = image[..., 0].astype(int), image[..., 2].astype(int)
    return int(((red > 120) & (red > blue + 40)).sum())


def pose_images(env: ReacherN, camera) -> np.ndarray:
    """uint8[len(POSES), 64, 64, 3]."""
    images = []
    for pose in POSES:
        env.set_joint_state(pose)
        images.append(camera.render().copy())
    return np.stack(images)


def bench_frames(cameras: dict, frames: int, repeats: int, seed: int) -> dict:
    """Median frames/s of each camera, the configurations taking turns within every repeat."""
    rng = np.random.default_rng(seed)
    fps = {label: [] for label in cameras}
    for env, camera in cameras.values():
        env.reset(seed=seed)
        for _ in range(5):  # warm-up: context creation, first uploads
            camera.render()
    for _ in range(repeats):
        for label, (env, camera) in cameras.items():
            actions = rng.uniform(-1, 1, (frames, 2)).astype(np.float32)
            seconds = 0.0
            for action in actions:
                _, _, _, truncated, _ = env.step(action)
                if truncated:
                    env.reset()
                start = time.perf_counter()
                camera.render()
                seconds += time.perf_counter() - start
            fps[label].append(frames / seconds)
    return {label: {"frames_per_s": statistics.median(values), "frames_per_s_all_repeats": values}
            for label, values in fps.items()}


def bench_steps(makers: dict, steps: int, repeats: int, seed: int) -> dict:
    """Median steps/s of each ``makers[label]()`` (a step function), the step functions taking turns."""
    step_functions = {label: make() for label, make in makers.items()}
    rng = np.random.default_rng(seed)
    rates = {label: [] for label in makers}
    for repeat in range(repeats + 1):  # the first repeat warms up
        for label, step in step_functions.items():
            actions = rng.uniform(-1, 1, (steps, 2)).astype(np.float32)
            start = time.perf_counter()
            for action in actions:
                step(action)
            if repeat > 0:
                rates[label].append(steps / (time.perf_counter() - start))
    return {label: {"steps_per_s": statistics.median(values), "steps_per_s_all_repeats": values}
            for label, values in rates.items()}


def _state_env_step():
    env = ReacherN(1)
    env.reset(seed=0)

    def step(action):
        if env.step(action)[3]:
            env.reset()

    return step


def _state_env_step_and_render():
    env = ReacherN(1)
    env.reset(seed=0)
    camera = TopCamera(env.physics)

    def step(action):
        if env.step(action)[3]:
            env.reset()
        camera.render()

    return step


def _visual_env_step():
    env = VisualReacher()
    env.reset(seed=0)

    def step(action):
        if env.step(action)[3]:
            env.reset()

    return step


def _meta_episode_step():
    env = MetaEpisode(VisualReacher())
    env.reset(seed=0)

    def step(action):
        if env.step(action)[3]:
            env.reset()

    return step


STEP_BENCHES = {
    "ReacherN.step (physics alone)": _state_env_step,
    "ReacherN.step + TopCamera.render (simulator + renderer, direct)": _state_env_step_and_render,
    "VisualReacher.step": _visual_env_step,
    "MetaEpisode(VisualReacher).step": _meta_episode_step,
}


def plot(results: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    labels = list(results["frames"])
    values = [results["frames"][label]["frames_per_s"] for label in labels]
    figure = Figure(figsize=(8.0, 3.8))
    axes = figure.add_subplot()
    colours = ["0.6" if label.startswith("dm_control") else ("tab:red" if label.startswith("rejected") else
               "tab:blue") for label in labels]
    axes.barh(np.arange(len(labels)), values, color=colours)
    for index, value in enumerate(values):
        axes.text(value * 1.05, index, f"{value:.0f}", va="center", fontsize=7)
    axes.axvline(TARGET_FRAMES_PER_S, color="k", linestyle="--", linewidth=1, label="target 200 frames/s")
    axes.set_yticks(np.arange(len(labels)), labels, fontsize=7)
    axes.invert_yaxis()
    axes.set_xscale("log")
    axes.set_xlabel("64x64 frames / s (median of repeats), log scale", fontsize=8)
    axes.set_title("Reacher top camera, 64x64, headless EGL (llvmpipe): one more setting off per row", fontsize=9)
    axes.legend(fontsize=7, loc="upper right")
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def plot_before_after(images: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    stock, fast, rejected = images["stock"], images["fast"], images["rejected"]
    columns = [("stock reacher.xml", stock), ("FAST_RENDER", fast),
               ("|stock - FAST_RENDER| x 4", np.clip(4 * np.abs(stock.astype(int) - fast), 0, 255).astype(np.uint8)),
               ("rejected: no shadow pass", rejected)]
    rows = (0, 2)  # two poses
    figure = Figure(figsize=(8.0, 4.3))
    for r, pose_index in enumerate(rows):
        for c, (title, stack) in enumerate(columns):
            axes = figure.add_subplot(len(rows), len(columns), r * len(columns) + c + 1)
            axes.imshow(stack[pose_index], interpolation="nearest")
            axes.set_xticks([])
            axes.set_yticks([])
            if r == 0:
                axes.set_title(title, fontsize=8)
    figure.suptitle("64x64 observations of the visual Reacher, two arm poses", fontsize=9)
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(RESULTS / "render_throughput.json"))
    parser.add_argument("--frames", type=int, default=100, help="frames per configuration per repeat")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--steps", type=int, default=600, help="env steps per repeat")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    started = time.time()
    load_at_start = list(os.getloadavg())

    cameras = {}
    for label, settings in (("dm_control physics.render, stock reacher.xml", STOCK_RENDER),
                            ("dm_control physics.render, FAST_RENDER settings", FAST_RENDER)):
        env = ReacherN(1)
        cameras[label] = (env, DmControlCamera(env.physics, settings))
    for label, settings in MUJOCO_CONFIGS:
        env = ReacherN(1)
        cameras[label] = (env, TopCamera(env.physics, settings=settings))
    frames = bench_frames(cameras, args.frames, args.repeats, args.seed)

    images = {label: pose_images(env, camera) for label, (env, camera) in cameras.items()}
    gl_renderer = _gl_renderer_name()  # while a context is current
    reference = images[MUJOCO_CONFIGS[0][0]]
    for label, stack in images.items():
        difference = np.abs(stack.astype(int) - reference)
        frames[label].update(
            settings=None if label.startswith("dm_control") else dict(dict(MUJOCO_CONFIGS)[label]._asdict()),
            mean_abs_pixel_difference_vs_stock=float(difference.mean()),
            max_abs_pixel_difference_vs_stock=int(difference.max()),
            fraction_of_pixels_off_by_more_than_16=float((difference.max(-1) > 16).mean()),
            arm_pixels_per_pose=[arm_pixel_count(image) for image in stack],
            mean_brightness=float(stack.mean()),
        )
    plot_before_after({"stock": reference, "fast": images[MUJOCO_CONFIGS[5][0]],
                       "rejected": images[MUJOCO_CONFIGS[6][0]]}, out.parent / "render_before_after.png")
    for env, camera in cameras.values():
        camera.close()
        env.close()

    steps = bench_steps(STEP_BENCHES, args.steps, args.repeats, args.seed)
    direct = steps["ReacherN.step + TopCamera.render (simulator + renderer, direct)"]["steps_per_s"]
    for label in ("VisualReacher.step", "MetaEpisode(VisualReacher).step"):
        steps[label]["overhead_vs_direct_calls"] = direct / steps[label]["steps_per_s"] - 1.0

    fast_fps = frames[MUJOCO_CONFIGS[5][0]]["frames_per_s"]
    results = {
        "benchmark": "render_throughput",
        "command": ".venv/bin/python benchmarks/render_throughput.py",
        "method": (f"frames: {args.frames} renders per configuration per repeat, the arm stepped with random "
                   f"actions between renders (not timed), configurations interleaved, median of {args.repeats} "
                   f"repeats. steps: {args.steps} env steps per repeat with random actions, median of "
                   f"{args.repeats} repeats after one warm-up repeat. Image differences: {len(POSES)} arm poses, "
                   "against the stock mujoco.Renderer image, uint8 levels."),
        "target": {"description": ">= 200 frames/s headless at 64x64", "frames_per_s": TARGET_FRAMES_PER_S,
                   "fast_render_frames_per_s": fast_fps, "met": fast_fps >= TARGET_FRAMES_PER_S},
        "frames": frames,
        "steps": steps,
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                    "gl": gl_renderer, "mujoco_gl": os.environ.get("MUJOCO_GL"),
                    "load_average_at_start": load_at_start, "load_average_at_end": list(os.getloadavg())},
        "total_seconds": time.time() - started,
    }
    out.write_text(json.dumps(results, indent=2) + "\n")
    plot(results, out.with_suffix(".png"))
    for label, row in frames.items():
        print(f"{row['frames_per_s']:8.0f} frames/s  diff {row['mean_abs_pixel_difference_vs_stock']:5.2f}  {label}")
    for label, row in steps.items():
        print(f"{row['steps_per_s']:8.0f} steps/s   {label}")
    print(f"wrote {out} ({results['total_seconds']:.0f} s)")


def _gl_renderer_name() -> str | None:
    try:
        from OpenGL import GL

        return GL.glGetString(GL.GL_RENDERER).decode()
    except Exception:  # no current context any more, or no PyOpenGL: not essential
        return None


if __name__ == "__main__":
    main()
