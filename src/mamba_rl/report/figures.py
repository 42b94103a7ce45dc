"""The report's PNGs (matplotlib, no display needed): learning curves per env, returns per sub-episode (the paper's
Figure 4 as grouped bars), a scripted and a trained meta-episode picture per env, and for Rooms the world model's belief about the
goals during one meta-episode of a trained run (the paper's Figure 2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter

from mamba_rl.report.paper import paper_number
from mamba_rl.report.sweep_data import Group, Sweep

CURVE_POINTS = 200
LENGTH_RATIO = 10.0  # curves whose x ranges differ more than this get a log-scaled x axis (see x_scale)
DPI = 90
PRESET_COLOURS = {"mamba": "tab:blue", "dreamer-tune": "tab:orange", "dreamer-vanilla": "tab:green",
                  "rl2": "tab:purple", "varibad": "tab:brown", "varibad-local": "tab:pink", "hyperx": "tab:olive"}
OTHER_COLOURS = ("tab:red", "tab:cyan", "tab:gray", "black", "gold", "navy")


def preset_colours(presets: list[str]) -> dict[str, str]:
    """A fixed colour per preset (the same in every figure)."""
    others = iter(OTHER_COLOURS * (1 + len(presets) // len(OTHER_COLOURS)))
    return {preset: PRESET_COLOURS.get(preset) or next(others) for preset in presets}


def seed_band(curves: list[tuple[np.ndarray, np.ndarray]], points: int = CURVE_POINTS):
    """Interpolate each seed's (x, y) curve onto a common grid over the x range every seed covers; returns
    (grid, mean, min, max) over seeds, or None when the seeds' ranges do not overlap."""
    cleaned = []
    for x, y in curves:
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        keep = np.isfinite(x) & np.isfinite(y)
        order = np.argsort(x[keep], kind="stable")
        if order.size:
            cleaned.append((x[keep][order], y[keep][order]))
    if not cleaned:
        return None
    start, stop = max(x[0] for x, _ in cleaned), min(x[-1] for x, _ in cleaned)
    if start > stop:
        return None
    grid = np.linspace(start, stop, points) if stop > start else np.array([start])
    values = np.stack([np.interp(grid, x, y) for x, y in cleaned])
    return grid, values.mean(axis=0), values.min(axis=0), values.max(axis=0)


def _group_curves(group: Group, x_key: str, scale: float) -> list[tuple[np.ndarray, np.ndarray]]:
    curves = []
    for run in group.runs:
        xs, ys = run.curve.get(x_key) or [], run.curve.get("return_mean") or []
        if xs and len(xs) == len(ys):
            curves.append((np.asarray(xs, np.float64) / scale, np.asarray(ys, np.float64)))
    return curves


def x_scale(ends: list[float]) -> tuple[str, float | None]:
    """The x scale for curves whose x ranges end at ``ends``: ('linear', None), or ('symlog', linthresh) when the
    longest is more than LENGTH_RATIO times the shortest, which on a shared linear axis would be squeezed against
    the y axis (a 20k-step run beside a 20M-step one is 0.1% of the width). Symlog rather than log because curves
    start at step 0: linear below a tenth of the shortest range, logarithmic above, so the shortest curve keeps
    about two decades' width of the axis."""
    positive = [end for end in ends if end > 0]
    if len(positive) < 2 or max(positive) <= LENGTH_RATIO * min(positive):
        return "linear", None
    return "symlog", min(positive) / LENGTH_RATIO


def learning_curve_figure(sweep: Sweep, env: str) -> Figure | None:
    """Held-out return during training against real env steps and against wall-clock hours: per preset the mean
    over seeds (line) and min..max over seeds (band), dashed: the paper's number for that method; each x axis
    scaled by `x_scale`; None when no run of ``env`` has a curve."""
    colours = preset_colours(sweep.presets)
    figure = Figure(figsize=(11, 3.8), layout="constrained")
    by_steps, by_time = figure.subplots(1, 2)
    ranges: dict[object, list[tuple[float, float]]] = {by_steps: [], by_time: []}  # each preset's drawn x range
    for preset in sweep.presets:
        group = sweep.group(env, preset)
        if group is None:
            continue
        for axes, x_key, scale in ((by_steps, "env_steps", 1.0), (by_time, "wall_time_s", 3600.0)):
            band = seed_band(_group_curves(group, x_key, scale))
            if band is None:
                continue
            grid, mean, low, high = band
            label = f"{preset} ({len(group.runs)} seeds)"
            axes.plot(grid, mean, color=colours[preset], linewidth=1.8, label=label, marker="o" if grid.size == 1
                      else None)
            axes.fill_between(grid, low, high, color=colours[preset], alpha=0.18, linewidth=0)
            ranges[axes].append((float(grid[0]), float(grid[-1])))
        number = paper_number(env, preset, group.env_id)
        if number is not None:
            by_steps.axhline(number.mean, color=colours[preset], linestyle="--", linewidth=1,
                             label=f"paper {number.method}: {number.mean:.1f}")
    if not ranges[by_steps] and not ranges[by_time]:
        return None
    for axes, label in ((by_steps, "real env steps"), (by_time, "wall-clock hours")):
        kind, linthresh = x_scale([end for _, end in ranges[axes]])
        if kind == "symlog":
            axes.set_xscale("symlog", linthresh=linthresh)
            # the limits as drawn: autoscaling may have run on the linear scale (its margin reached -1M steps)
            axes.set_xlim(min(start for start, _ in ranges[axes]), max(end for _, end in ranges[axes]))
            label += " (log scale: runs of very different lengths)"
        axes.set_xlabel(label)
        axes.set_ylabel("held-out mean return")
        axes.grid(alpha=0.3)
    by_steps.xaxis.set_major_formatter(EngFormatter(sep=""))
    by_steps.legend(fontsize=8, loc="best")
    figure.suptitle(f"{env}: learning curves (line: mean over seeds, band: min..max over seeds)", fontsize=11)
    return figure


def learning_curves(sweep: Sweep, env: str, path: Path) -> Path | None:
    """`learning_curve_figure` saved as a PNG at ``path``; None when there is no curve to draw."""
    figure = learning_curve_figure(sweep, env)
    return None if figure is None else _save(figure, path)


def sub_episode_bars(sweep: Sweep, path: Path, checkpoint: str) -> Path | None:
    """Per env a panel of grouped bars: sub-episode 1..K on the x axis, one bar per preset = mean over seeds of the
    run's mean return in that sub-episode, error bar = std over seeds; None when no run has sub-episode returns."""
    colours = preset_colours(sweep.presets)
    panels = []
    for env in sweep.envs:
        bars = {}
        for preset in sweep.presets:
            group = sweep.group(env, preset)
            sub = group.sub_returns(checkpoint) if group is not None else np.zeros((0, 0))
            if sub.size:
                bars[preset] = sub
        if bars:
            panels.append((env, bars))
    if not panels:
        return None
    columns = min(len(panels), 3)
    rows = -(-len(panels) // columns)
    figure = Figure(figsize=(4.2 * columns, 3.4 * rows), layout="constrained")
    axes_grid = np.atleast_1d(figure.subplots(rows, columns, squeeze=False)).reshape(-1)
    for axes, (env, bars) in zip(axes_grid, panels):
        count = max(sub.shape[1] for sub in bars.values())
        width = 0.8 / len(bars)
        for index, (preset, sub) in enumerate(bars.items()):
            positions = np.arange(sub.shape[1]) + (index - (len(bars) - 1) / 2) * width
            axes.bar(positions, sub.mean(axis=0), width, yerr=sub.std(axis=0), capsize=3, color=colours[preset],
                     label=f"{preset} ({sub.shape[0]} seeds)")
        axes.set_xticks(np.arange(count), [f"sub-episode {k + 1}" for k in range(count)], fontsize=8)
        axes.set_title(env, fontsize=10)
        axes.set_ylabel("mean return", fontsize=9)
        axes.axhline(0.0, color="0.5", linewidth=0.8)
        axes.grid(axis="y", alpha=0.3)
        axes.legend(fontsize=7)
    for axes in axes_grid[len(panels):]:
        axes.set_visible(False)
    # two lines: one panel is 4.2 inches wide, too narrow for the title on one line (it was cut at both ends)
    figure.suptitle(f"return per sub-episode, {checkpoint} checkpoint\n(bar: mean over seeds, error bar: std)",
                    fontsize=11)
    return _save(figure, path)


def meta_episode_picture(env_id: str, path: Path, seed: int | None = None) -> tuple[Path | None, str]:
    """The scripted reference policy's meta-episode on one held-out task of ``env_id`` (the pictures of
    `mamba-rl envs --show`; None: the task the trained policy's picture shows); returns (path, '') or (None, why
    there is none)."""
    from mamba_rl.viz.trajectories import draw_scripted_meta_episode  # JAX: only when pictures are drawn

    try:
        return Path(draw_scripted_meta_episode(env_id, seed, path)["path"]), ""
    except Exception as error:  # a missing simulator extra, an env without a scripted policy: say so, go on
        return None, _reason(error)


def best_run_dir(sweep: Sweep, group: Group, checkpoint: str) -> tuple[Path, int] | None:
    """(run directory, seed) of the group's seed with the highest held-out return at ``checkpoint``."""
    scored = [(run.return_mean(checkpoint), run) for run in group.runs if run.return_mean(checkpoint) is not None]
    if not scored:
        return None
    run = max(scored, key=lambda pair: pair[0])[1]
    return run.run_dir, run.seed


def _reason(error: Exception) -> str:
    """An exception as a one-line reason for a picture that is not drawn."""
    return f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"


Drawn = tuple[Path | None, str]  # (the picture, its caption) or (None, why there is none)


def trained_pictures(sweep: Sweep, group: Group, checkpoint: str, picture_path: Path,
                     belief_path: Path | None = None) -> tuple[Drawn, Drawn | None]:
    """The group's best seed at ``checkpoint``, loaded once: one meta-episode on the first held-out task, drawn as
    `mamba-rl eval --show` draws it, and, given ``belief_path`` (a Rooms env), its belief picture
    (`viz.rooms_belief`, on the same task); the second entry is None without ``belief_path``."""
    def both(why: str) -> tuple[Drawn, Drawn | None]:
        return (None, why), (None if belief_path is None else (None, why))

    best = best_run_dir(sweep, group, checkpoint)
    if best is None:
        return both(f"no run with a {checkpoint} checkpoint result")
    run_dir, seed = best
    if not (run_dir / "checkpoints").is_dir():
        return both(f"{run_dir} holds no checkpoints: the sweep was kept without them")
    label = f"{group.env}, {group.preset} seed {seed} ({checkpoint} checkpoint)"
    try:
        from mamba_rl.load import load_policy  # JAX: only when pictures are drawn

        policy = load_policy(run_dir, checkpoint)
    except Exception as error:  # a run without a loadable policy
        return both(_reason(error))
    return (_meta_episode_picture(policy, picture_path, label),
            None if belief_path is None else _belief_picture(policy, belief_path, label))


def _meta_episode_picture(policy, path: Path, label: str) -> Drawn:
    try:
        from mamba_rl.viz.policy_pictures import draw_policy_meta_episode  # JAX: only when pictures are drawn

        drawn = draw_policy_meta_episode(policy, path.parent, name=path.stem, gif=False)
    except Exception as error:  # a missing simulator extra
        return None, _reason(error)
    subs = ", ".join(f"{value:.1f}" for value in drawn["sub_episode_returns"])
    return drawn["picture"], f"{label}: return {drawn['return']:.1f} (sub-episodes {subs})"


def _belief_picture(policy, path: Path, label: str) -> Drawn:
    try:
        from mamba_rl.viz.rooms_belief import draw_policy_belief  # JAX: only when pictures are drawn

        title = f"{label}, the first held-out task"
        return draw_policy_belief(policy, path, title=title), title
    except Exception as error:  # a policy without a world model (a model-free baseline)
        return None, _reason(error)


def _save(figure: Figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=DPI, format="png")
    return path
