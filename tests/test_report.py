"""`mamba-rl report`: the statistics, the paper's numbers and the report written from a hand-made evaluated sweep
(no training: the sweep_eval.json files are written here, per the `evaluate-sweep` schema)."""

from __future__ import annotations

import base64
import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import trim_mean

from mamba_rl.cli import main
from mamba_rl.report.build import build_report
from mamba_rl.report.figures import learning_curve_figure, seed_band, x_scale
from mamba_rl.report.paper import paper_number, paper_numbers, preset_to_method, raw_paper_numbers
from mamba_rl.report.stats import interquartile_mean, iqm_with_ci, stratified_bootstrap
from mamba_rl.report.sweep_data import load_sweep
from mamba_rl.report.tables import (
    iqm_table,
    paper_cell,
    paper_format_table,
    sub_episode_comparison,
    sub_episode_sentence,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
ENV_IDS = {"PRN": "mamba_rl/PRN-v0", "Rooms-3": "mamba_rl/Rooms3-v0"}
EPISODES = 4

# (env, preset) -> per seed: the best checkpoint's sub-episode means; latest = best - 5 in every sub-episode
BEST_SUB_MEANS = {
    ("PRN", "mamba"): [[40.0, 90.0, 95.0], [50.0, 88.0, 92.0], [45.0, 85.0, 99.0]],
    ("PRN", "dreamer-tune"): [[42.0, 70.0, 72.0], [38.0, 75.0, 71.0]],
    ("Rooms-3", "mamba"): [[60.0, 80.0], [62.0, 85.0], [58.0, 79.0]],
    ("Rooms-3", "dreamer-tune"): [[70.0, 60.0], [66.0, 64.0]],  # the 2nd sub-episode does not beat the 1st
}
CONVERGED_AT = {("PRN", "mamba"): [12_000, 14_000, None], ("PRN", "dreamer-tune"): [None, None],
                ("Rooms-3", "mamba"): [18_000, 16_000, 20_000], ("Rooms-3", "dreamer-tune"): [None, 20_000]}


def _checkpoint(sub_means: list[float], env_steps: int) -> dict:
    total = float(sum(sub_means))
    return {"env_steps": env_steps, "return_mean": total, "return_std": 2.0, "sub_means": sub_means,
            "sub_stds": [1.0] * len(sub_means), "returns": [total] * EPISODES,
            "sub_returns": [list(sub_means)] * EPISODES}


def _run_record(env: str, preset: str, seed: int, best: list[float]) -> dict:
    latest = [value - 5.0 for value in best]
    steps = [0, 5_000, 10_000, 20_000 + 1_000 * seed]  # the seeds' curves end at different steps
    total = sum(best)
    return {
        "run_dir": f"{env}/{preset}/seed_{seed}", "env_id": ENV_IDS[env], "env": env, "preset": preset,
        "seed": seed, "episodes": EPISODES, "held_out_seed": 1_000_003, "task_set_hash": f"hash-{env}",
        "num_sub_episodes": len(best),
        "checkpoints": {"best": _checkpoint(best, 10_000), "latest": _checkpoint(latest, steps[-1])},
        "curve": {"env_steps": steps, "wall_time_s": [0.0, 900.0, 1800.0, 3600.0 + 60 * seed],
                  "updates": [0, 50, 100, 200], "return_mean": [0.0, 0.5 * total, total, total - 5.0],
                  "return_std": [0.0, 1.0, 1.0, 1.0], "sub_means": [[0.0] * len(best)] * 4},
        "steps_to_convergence": CONVERGED_AT.get((env, preset), [None] * 8)[seed],
        "convergence": "first evaluation within 5% of the run's final return",
        "final_env_steps": steps[-1], "config_steps": 20_000,
    }


def write_sweep(root: Path, best_sub_means: dict = BEST_SUB_MEANS) -> Path:
    """A sweep directory as `mamba-rl evaluate-sweep` leaves it."""
    runs, groups = [], []
    for (env, preset), per_seed in best_sub_means.items():
        totals = []
        for seed, best in enumerate(per_seed):
            record = _run_record(env, preset, seed, best)
            run_file = root / record["run_dir"] / "eval_sweep.json"
            run_file.parent.mkdir(parents=True)
            run_file.write_text(json.dumps(record))
            index_record = {**record, "path": f"{record['run_dir']}/eval_sweep.json"}
            for checkpoint in index_record["checkpoints"].values():
                checkpoint.pop("returns"), checkpoint.pop("sub_returns")
            runs.append(index_record)
            totals.append(sum(best))
        groups.append({"env": env, "env_id": ENV_IDS[env], "preset": preset, "seeds": list(range(len(per_seed))),
                       "task_set_hash": f"hash-{env}", "best_mean": float(np.mean(totals)),
                       "best_std": float(np.std(totals)), "latest_mean": float(np.mean(totals)) - 5 * len(best),
                       "latest_std": float(np.std(totals)), "steps_to_convergence_mean": None,
                       "steps_to_convergence_std": None, "sub_means": list(np.mean(per_seed, axis=0)),
                       "final_env_steps": [20_000 + 1_000 * s for s in range(len(per_seed))]})
    index = {"created": "2024-05-01T12:00:00+00:00", "episodes": EPISODES, "held_out_seed": 1_000_003,
             "convergence": "first evaluation within 5% of the run's final return", "runs": runs, "groups": groups,
             "skipped": [{"run_dir": "PRN/mamba/seed_7", "reason": "no best checkpoint"}]}
    (root / "sweep_eval.json").write_text(json.dumps(index))
    return root


BELIEF_RUN = "Rooms-3/mamba/seed_1"  # the best Rooms-3 mamba seed of the fixture: the belief picture reads it


def save_untrained_run(run_dir: Path) -> None:
    """A run directory holding a small untrained agent as its best checkpoint (sub-episodes of 12 steps)."""
    from mamba_rl.checkpoint import Checkpointer
    from mamba_rl.config import make_config
    from mamba_rl.run_setup import build_agent

    config = make_config("mamba", "Rooms-3", {
        "deter": 32, "hidden": 16, "stoch": 4, "classes": 4, "units": 16, "encoder_units": 32, "encoder_layers": 1,
        "bins": 31, "head_layers": 1, "env_kwargs": {"sub_episode_length": 12, "num_sub_episodes": 2}})
    (run_dir / "config.json").write_text(json.dumps(config.to_dict()))
    with Checkpointer(run_dir / "checkpoints") as checkpointer:
        checkpointer.save("best", 0, build_agent(config).init_state(), {"env_steps": 0})


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """The report of the fixture sweep, pictures included (built once: the pictures run the scripted policies, and
    the Rooms belief picture an untrained agent saved in one run directory)."""
    root = write_sweep(tmp_path_factory.mktemp("sweep"))
    save_untrained_run(root / BELIEF_RUN)
    files = build_report(root, resamples=500)
    return root, files


# ----------------------------------------------------------------------------------------------
# statistics
# ----------------------------------------------------------------------------------------------


def test_iqm_of_one_to_eight_keeps_the_middle_four():
    scores = np.arange(1, 9)
    assert interquartile_mean(scores) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert interquartile_mean(scores) == pytest.approx(trim_mean(scores, 0.25))


def test_iqm_cuts_floor_of_a_quarter_like_scipy():
    assert interquartile_mean(np.arange(1, 11)) == pytest.approx(5.5)  # floor(2.5) = 2 cut: 3..8 kept
    assert interquartile_mean([1.0, 2.0, 100.0]) == pytest.approx(103.0 / 3)  # floor(0.75) = 0: the plain mean
    assert interquartile_mean([5.0, 1.0, 9.0, 7.0]) == pytest.approx(6.0)  # middle two of 1, 5, 7, 9
    rng = np.random.default_rng(3)
    for size in (5, 6, 7, 13):
        values = rng.normal(size=size)
        assert interquartile_mean(values) == pytest.approx(trim_mean(values, 0.25))
    rows = np.array([[1.0, 2.0, 3.0, 4.0], [10.0, 0.0, 30.0, 20.0]])
    np.testing.assert_allclose(interquartile_mean(rows, axis=1), [2.5, 15.0])


def test_bootstrap_ci_contains_the_point_estimate():
    estimate = iqm_with_ci([[1.0, 4.0, 2.0, 8.0, 5.0], [3.0, 9.0, 7.0]], resamples=2000, seed=0)
    assert estimate.point == pytest.approx(interquartile_mean([1, 4, 2, 8, 5, 3, 9, 7]))
    assert estimate.low < estimate.point < estimate.high
    assert estimate.contains(estimate.point)
    assert iqm_with_ci([[1.0, 4.0, 2.0, 8.0, 5.0], [3.0, 9.0, 7.0]], resamples=2000, seed=0) == estimate


def test_constant_scores_give_a_zero_width_ci():
    estimate = iqm_with_ci([[3.0, 3.0, 3.0], [3.0, 3.0]])
    assert (estimate.point, estimate.low, estimate.high) == (3.0, 3.0, 3.0)


def test_bootstrap_resamples_within_each_stratum():
    """Each resample keeps two runs per env: pooled {0, 0, 10, 10} always has IQM 5 (a bootstrap that mixed the
    envs' runs would draw e.g. four 0s)."""
    estimate = iqm_with_ci([[0.0, 0.0], [10.0, 10.0]], resamples=500)
    assert (estimate.low, estimate.high) == (5.0, 5.0)


def test_percentile_interval_of_two_scores():
    """The mean of a resample of (1, 2) is 1, 1.5 or 2 (probabilities 1/4, 1/2, 1/4): the 95% interval is [1, 2]."""
    estimate = stratified_bootstrap([[1.0, 2.0]], statistic=lambda x, axis: np.mean(x, axis=axis), resamples=4000)
    assert (estimate.point, estimate.low, estimate.high) == (1.5, 1.0, 2.0)


# ----------------------------------------------------------------------------------------------
# the paper's numbers
# ----------------------------------------------------------------------------------------------


def test_paper_numbers_hold_table_one():
    prn = paper_number("PRN", "mamba")
    assert (prn.mean, prn.std, prn.steps, prn.steps_counted_twice) == (242.2, 7.9, 2_000_000, True)
    rooms = paper_number("Rooms-3", "mamba")
    assert (rooms.mean, rooms.std) == (156.2, 1.7)
    assert paper_number("whatever", "mamba", env_id="mamba_rl/Rooms3-v0") == rooms  # looked up by Gymnasium id
    assert paper_number("Reacher-4", "dreamer-tune").std == 0.2
    assert paper_number("Reacher-2", "rl2").steps is None  # '-' in the paper
    assert paper_number("EscapeRoom", "hyperx").text == "66.9 ± 6.5"
    data = raw_paper_numbers()
    for env in data["table1_envs"]:
        for method in data["table1_methods"]:
            assert paper_number(env, data["methods"][method]["preset"]) is not None, (env, method)
    assert paper_number("PRN", "mamba-fast") == prn  # a preset built on MAMBA is compared with it
    assert paper_number("PRN", "mamba-no-such") is None


def test_paper_appendix_numbers_and_method_names():
    assert paper_number("Rooms-7", "mamba").mean == 73.2 and paper_number("Rooms-8", "mamba").mean == 55.6
    assert paper_number("HumanoidDir", "mamba").mean == 2405.9
    assert paper_number("PRN-Wind", "mamba").mean == 224.1
    assert paper_number("VisualReacher", "mamba").mean == 215.6
    assert paper_number("PandaReacher", "mamba").mean == 137.6
    assert (paper_number("Rooms-4", "varibad-local").mean, paper_number("Rooms-5", "varibad-local").mean) == (88.1,
                                                                                                              15.1)
    assert paper_number("HumanoidDir", "hyperx") is None  # '-' in the paper
    assert paper_cell("PandaReacher", "mamba_rl/PandaReacher-v0", "mamba").small == [
        "trained ~20M paper steps (≈10M real)"]  # the paper gives its training length there
    assert paper_cell("Rooms-7", "mamba_rl/Rooms7-v0", "dreamer-vanilla").text == "—"
    mapping = preset_to_method()
    assert mapping["dreamer-tune"] == "Dreamer-Tune" and mapping["dreamer-vanilla"] == "Dreamer-Vanilla"
    assert {"rl2", "varibad", "varibad-local", "hyperx", "mamba"} <= set(mapping)
    assert len({(n.env, n.method) for n in paper_numbers()}) == len(paper_numbers())  # no duplicate entries


def test_paper_numbers_are_package_data():
    pyproject = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    assert "paper_numbers.json" in pyproject["tool"]["setuptools"]["package-data"]["mamba_rl.report"]


# ----------------------------------------------------------------------------------------------
# tables and sentences
# ----------------------------------------------------------------------------------------------


def test_table_cell_shows_mean_and_std_over_seeds_of_the_best_checkpoint(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path))
    table = paper_format_table(sweep)
    assert table.header == ["env", "dreamer-tune (ours)", "paper: Dreamer-Tune", "mamba (ours)", "paper: MAMBA"]
    prn = next(row for row in table.rows if row[0] == "PRN")
    totals = np.array([sum(seed) for seed in BEST_SUB_MEANS[("PRN", "mamba")]])  # 225, 230, 229
    assert prn[3].text == f"{totals.mean():.1f} ± {totals.std():.1f}" == "228.0 ± 2.2"
    assert prn[3].small == ["converged at 13.0k ± 1.0k steps (2/3 seeds)"]
    assert prn[4].text == "242.2 ± 7.9" and prn[4].small == ["~2M paper steps (≈1M real)"]
    assert prn[1].small == ["not converged in 21k steps (0/2 seeds)"]


def test_summary_rows_give_cost_score_and_the_papers_number_per_env_and_method(tmp_path):
    from mamba_rl.report.summary import summary_rows

    rows = {(row["env"], row["preset"]): row for row in summary_rows(load_sweep(write_sweep(tmp_path)))}
    assert set(rows) == set(BEST_SUB_MEANS)
    prn = rows[("PRN", "mamba")]
    totals = np.array([sum(seed) for seed in BEST_SUB_MEANS[("PRN", "mamba")]])
    assert (prn["method"], prn["seeds"], prn["checkpoint"], prn["episodes"]) == ("MAMBA", [0, 1, 2], "best", [4])
    assert prn["return_mean"] == pytest.approx(totals.mean()) and prn["return_std"] == pytest.approx(totals.std())
    assert prn["real_steps"] == pytest.approx(21_000)  # the seeds' last steps 20k, 21k, 22k
    assert prn["updates"] == 200 and prn["wall_clock_h"] == pytest.approx((3600 + 3660 + 3720) / 3 / 3600)
    assert prn["paper"] == 242.2 and rows[("Rooms-3", "dreamer-tune")]["method"] == "Dreamer-Tune"


def test_a_sweep_evaluated_at_latest_only_reports_latest(tmp_path):
    root = write_sweep(tmp_path)
    index = json.loads((root / "sweep_eval.json").read_text())
    for run in index["runs"]:
        del run["checkpoints"]["best"]
    (root / "sweep_eval.json").write_text(json.dumps(index))
    sweep = load_sweep(root)
    assert (sweep.checkpoints, sweep.main_checkpoint) == (["latest"], "latest")
    prn = next(row for row in paper_format_table(sweep).rows if row[0] == "PRN")
    assert prn[3].text == "213.0 ± 2.2"  # best - 5 in each of the 3 sub-episodes


def test_iqm_table_per_env_and_normalised_across_envs(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path))
    table = iqm_table(sweep, resamples=300)
    rooms = next(row for row in table.rows if row[0] == "Rooms-3")
    assert rooms[2].text == f"{np.mean([140.0, 147.0, 137.0]):.1f}"  # 3 seeds: the IQM is the plain mean
    pooled = table.rows[-1]
    assert pooled[0].text == "all envs, normalised"
    mamba = [sum(s) / 242.2 for s in BEST_SUB_MEANS[("PRN", "mamba")]] + [
        sum(s) / 156.2 for s in BEST_SUB_MEANS[("Rooms-3", "mamba")]]
    assert pooled[2].text == f"{interquartile_mean(mamba):.3f}"


def test_sub_episode_sentence_when_the_second_beats_the_first(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path))
    sentence = sub_episode_sentence(sweep, "PRN")
    assert sentence.startswith("PRN: yes, the 2nd sub-episode beats the 1st for every preset")
    assert "mamba 87.7 vs 45.0 (3/3 seeds)" in sentence
    comparison = sub_episode_comparison(sweep.group("PRN", "mamba"), "best")
    assert comparison["beats"] and comparison["first"] == pytest.approx(45.0)


def test_sub_episode_sentence_when_the_second_does_not_beat_the_first(tmp_path):
    no_gain = {key: value for key, value in BEST_SUB_MEANS.items() if key[1] == "dreamer-tune"}
    sweep = load_sweep(write_sweep(tmp_path, no_gain | {("PRN", "dreamer-tune"): [[50.0, 40.0, 1.0]] * 2}))
    assert sub_episode_sentence(sweep, "Rooms-3").startswith(
        "Rooms-3: no, the 2nd sub-episode does not beat the 1st for any preset")
    assert "dreamer-tune 62.0 vs 68.0 (0/2 seeds)" in sub_episode_sentence(sweep, "Rooms-3")
    mixed = load_sweep(write_sweep(tmp_path / "mixed"))
    assert sub_episode_sentence(mixed, "Rooms-3").startswith(
        "Rooms-3: the 2nd sub-episode beats the 1st for mamba but not for dreamer-tune")


def test_a_second_sub_episode_equal_to_the_first_as_printed_is_no_win(tmp_path):
    tie = {("PRN", "mamba"): [[0.41, 0.43, 0.0]] * 2, ("PRN", "dreamer-tune"): [[0.4, 0.6, 0.0]] * 2}
    sweep = load_sweep(write_sweep(tmp_path, tie))
    sentence = sub_episode_sentence(sweep, "PRN")
    assert "beats the 1st for dreamer-tune but not for mamba" in sentence and "mamba 0.4 vs 0.4 (0/2 seeds)" in sentence


def test_seed_band_interpolates_onto_the_common_range():
    grid, mean, low, high = seed_band([(np.array([0.0, 10.0]), np.array([0.0, 10.0])),
                                       (np.array([0.0, 5.0, 20.0]), np.array([0.0, 20.0, 20.0]))], points=11)
    assert grid[0] == 0.0 and grid[-1] == 10.0  # where both seeds have data
    assert mean[grid == 5.0][0] == pytest.approx((5.0 + 20.0) / 2)
    assert (low[grid == 5.0][0], high[grid == 5.0][0]) == (5.0, 20.0)
    assert seed_band([(np.array([0.0, 1.0]), np.array([1.0, 2.0])), (np.array([2.0, 3.0]), np.ones(2))]) is None


def _axes_fraction(axes, x: float) -> float:
    """Where data x lies across the axes' width (0: left edge, 1: right edge)."""
    return float(axes.transAxes.inverted().transform(axes.transData.transform((x, 0.0)))[0])


def _line(axes, preset: str):
    return next(line for line in axes.get_lines() if line.get_label().startswith(f"{preset} ("))


def test_runs_of_very_different_lengths_share_a_log_scaled_axis(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path))
    for run in sweep.group("PRN", "dreamer-tune").runs:  # 1000 times mamba's steps and 300 times its hours
        curve = run.record["curve"]
        curve["env_steps"] = [1000 * step for step in curve["env_steps"]]
        curve["wall_time_s"] = [300 * seconds for seconds in curve["wall_time_s"]]
    by_steps, by_time = learning_curve_figure(sweep, "PRN").axes
    assert by_steps.get_xscale() == by_time.get_xscale() == "symlog"
    assert by_steps.get_xlim() == (0.0, 20_000_000.0)  # from step 0 to where every long seed got
    assert "log scale" in by_steps.get_xlabel() and "log scale" in by_time.get_xlabel()
    for axes in (by_steps, by_time):
        short, long = _line(axes, "mamba"), _line(axes, "dreamer-tune")
        # mamba's 20k steps would be 0.1% of a linear axis to 20M; here they take a third of the width
        assert _axes_fraction(axes, short.get_xdata()[-1]) > 0.3
        assert _axes_fraction(axes, short.get_xdata()[0]) == pytest.approx(0.0, abs=1e-9)
        assert _axes_fraction(axes, long.get_xdata()[-1]) == pytest.approx(1.0, abs=0.01)


def test_runs_of_similar_lengths_keep_a_linear_axis(tmp_path):
    by_steps, by_time = learning_curve_figure(load_sweep(write_sweep(tmp_path)), "PRN").axes
    assert by_steps.get_xscale() == by_time.get_xscale() == "linear"
    assert "log" not in by_steps.get_xlabel()
    for axes in (by_steps, by_time):
        assert _axes_fraction(axes, _line(axes, "mamba").get_xdata()[-1]) > 0.9  # the same length as the other


def test_the_x_axis_turns_logarithmic_past_ten_times_the_shortest_range():
    assert x_scale([20_000.0, 200_000.0]) == ("linear", None)  # 10 times: still readable on a linear axis
    assert x_scale([20_000.0, 200_001.0, 50_000.0]) == ("symlog", 2_000.0)  # linear below a tenth of the shortest
    assert x_scale([20_000.0]) == ("linear", None)
    assert x_scale([0.0, 20_000.0]) == ("linear", None)  # a single evaluation at step 0 has no length to compare


# ----------------------------------------------------------------------------------------------
# the written report
# ----------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_report_writes_markdown_with_image_files(report):
    root, files = report
    assert files.markdown == root / "report.md" and files.html == root / "report.html"
    text = files.markdown.read_text(encoding="utf-8")
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert {"report_files/curves_PRN.png", "report_files/sub_episodes.png",
            "report_files/meta_episode_Rooms-3.png", "report_files/belief_Rooms-3_mamba.png",
            "report_files/policy_Rooms-3_mamba.png"} <= set(links)
    for link in links:
        assert (root / link).read_bytes().startswith(PNG_SIGNATURE)
    for expected in ("hash-PRN", "held-out seed 1000003", "4 episodes", "228.0 ± 2.2", "242.2 ± 7.9",
                     "PRN/mamba/seed_7", "no best checkpoint", "first evaluation within 5%", "twice",
                     "What the world model believes", "mamba seed 1 (best checkpoint)",
                     "Rooms-3, dreamer-tune: no belief picture", "Rooms-3, mamba seed 1 (best checkpoint): return",
                     "PRN, mamba: no trained-policy picture", "PRN/mamba/seed_1 holds no checkpoints"):
        assert expected in text, expected
    assert "not available yet" not in text and "Not in this report" not in text


@pytest.mark.slow
def test_report_html_is_self_contained(report):
    _, files = report
    page = files.html.read_text(encoding="utf-8")
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", page, flags=re.I)
    assert "<script" not in page.lower()
    images = re.findall(r"<img\b[^>]*>", page)
    assert len(images) >= 7  # 2 curves, the sub-episode bars, 2 scripted + 1 trained pictures, 1 belief
    for tag in images:
        source = re.search(r'src="([^"]*)"', tag).group(1)
        assert source.startswith("data:image/png;base64,")
        assert base64.b64decode(source.split(",", 1)[1], validate=True).startswith(PNG_SIGNATURE)
    assert "228.0 ± 2.2" in page and "Rooms-3: the 2nd sub-episode beats the 1st for mamba" in page


BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
# Appended to a copy of the page: after load, every image's decoded and laid-out size and the tables, as JSON in an
# attribute of <body> that --dump-dom prints.
RENDER_CHECK = """<script>
window.addEventListener("load", () => {
  const images = [...document.images].map(i => ({ok: i.complete && i.naturalWidth > 0,
                                                 width: i.getBoundingClientRect().width, alt: i.alt}));
  const tables = [...document.querySelectorAll("table")].map(t => ({rows: t.rows.length,
                                                                    width: t.getBoundingClientRect().width}));
  document.body.setAttribute("data-render-check", JSON.stringify({images, tables}));
});
</script>"""


@pytest.mark.slow
def test_report_renders_in_a_headless_browser(report, tmp_path):
    import html
    import shutil
    import subprocess

    browser = next((shutil.which(name) for name in BROWSERS if shutil.which(name)), None)
    if browser is None:
        pytest.skip("no Chromium on this machine (apt-get install chromium): the page is not opened in a browser")
    _, files = report
    page = files.html.read_text(encoding="utf-8").replace("</body>", RENDER_CHECK + "</body>")
    copy = tmp_path / "page.html"
    copy.write_text(page, encoding="utf-8")
    result = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=10000",
                             "--dump-dom", copy.as_uri()], capture_output=True, text=True, timeout=120)
    found = re.search(r'data-render-check="([^"]*)"', result.stdout)
    assert found, f"no render check in the dumped page (exit {result.returncode}): {result.stderr[-2000:]}"
    check = json.loads(html.unescape(found.group(1)))
    assert len(check["images"]) == len(re.findall(r"<img\b", files.html.read_text(encoding="utf-8"))) >= 7
    for image in check["images"]:
        assert image["ok"] and image["width"] > 100, image
    assert len(check["tables"]) >= 3 and all(t["rows"] >= 2 and t["width"] > 100 for t in check["tables"])


def test_cli_report_without_pictures(tmp_path, capsys):
    root = write_sweep(tmp_path / "sweep")
    assert main(["report", str(root), "--no-pictures", "--out", str(tmp_path / "out" / "r")]) == 0
    assert (tmp_path / "out" / "r.md").is_file() and (tmp_path / "out" / "r.html").is_file()
    summary = json.loads((tmp_path / "out" / "r_summary.json").read_text())
    assert {(row["env"], row["preset"]) for row in summary} == set(BEST_SUB_MEANS)
    assert "Not drawn (`--no-pictures`)" in (tmp_path / "out" / "r.md").read_text(encoding="utf-8")
    assert not list((tmp_path / "out" / "r_files").glob("meta_episode_*"))
    assert "r.html" in capsys.readouterr().out


def test_the_report_names_a_sweep_below_the_working_directory_by_its_relative_path(tmp_path, monkeypatch):
    root = write_sweep(tmp_path / "results" / "sweep")
    monkeypatch.chdir(tmp_path)
    assert main(["report", str(root), "--no-pictures", "--out", "r"]) == 0
    assert "Sweep directory: `results/sweep`" in (tmp_path / "r.md").read_text(encoding="utf-8")
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")  # a sweep outside the working directory keeps its absolute path
    assert main(["report", str(root), "--no-pictures", "--out", str(tmp_path / "r2")]) == 0
    assert f"Sweep directory: `{root.resolve()}`" in (tmp_path / "r2.md").read_text(encoding="utf-8")


def test_cli_report_of_an_unevaluated_sweep(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and f"mamba-rl evaluate-sweep {tmp_path}" in error
    assert not (tmp_path / "report.md").exists()


def test_a_group_that_evaluate_sweep_skipped_is_not_averaged(tmp_path):
    root = write_sweep(tmp_path)
    index = json.loads((root / "sweep_eval.json").read_text())
    index["groups"] = [g for g in index["groups"] if (g["env"], g["preset"]) != ("PRN", "dreamer-tune")]
    index["skipped"].append({"run_dir": "PRN/dreamer-tune", "reason": "runs scored on different task sets",
                             "kind": "group"})
    (root / "sweep_eval.json").write_text(json.dumps(index))
    sweep = load_sweep(root)
    assert sweep.group("PRN", "dreamer-tune") is None
    assert sweep.group("PRN", "mamba") is not None
    markdown = build_report(root, resamples=100, pictures=False).markdown.read_text(encoding="utf-8")
    assert "runs scored on different task sets" in markdown


def _split_sweeps(tmp_path: Path) -> tuple[Path, Path]:
    """The fixture's sweep as two, evaluated apart: PRN in one, Rooms-3 and PRN dreamer-tune's seed 1 in the
    other (one (env, preset) whose seeds come from both)."""
    first = {key: value for key, value in BEST_SUB_MEANS.items() if key[0] == "PRN"}
    second = {key: value for key, value in BEST_SUB_MEANS.items() if key[0] == "Rooms-3"}
    first[("PRN", "dreamer-tune")] = BEST_SUB_MEANS[("PRN", "dreamer-tune")][:1]
    root_a, root_b = write_sweep(tmp_path / "a", first), write_sweep(tmp_path / "b", second)
    # seed 1 of PRN / dreamer-tune, evaluated in sweep b
    record = _run_record("PRN", "dreamer-tune", 1, BEST_SUB_MEANS[("PRN", "dreamer-tune")][1])
    (root_b / record["run_dir"]).mkdir(parents=True)
    (root_b / record["run_dir"] / "eval_sweep.json").write_text(json.dumps(record))
    index = json.loads((root_b / "sweep_eval.json").read_text())
    index["runs"].append(record)
    index["groups"].append({"env": "PRN", "env_id": ENV_IDS["PRN"], "preset": "dreamer-tune", "seeds": [1]})
    index["created"] = "2024-05-02T12:00:00+00:00"
    (root_b / "sweep_eval.json").write_text(json.dumps(index))
    return root_a, root_b


def test_sweeps_evaluated_apart_give_the_table_of_the_whole(tmp_path):
    from mamba_rl.report.summary import summary_rows
    from mamba_rl.report.sweep_data import load_sweeps

    root_a, root_b = _split_sweeps(tmp_path)
    pooled = load_sweeps([root_a, root_b])
    whole = load_sweep(write_sweep(tmp_path / "whole"))
    assert pooled.envs == whole.envs and pooled.presets == whole.presets
    def cells(sweep):
        return [[getattr(cell, "text", cell) for cell in row] for row in paper_format_table(sweep).rows]

    assert cells(pooled) == cells(whole)
    assert summary_rows(pooled) == summary_rows(whole)  # PRN dreamer-tune: seed 0 from a, seed 1 from b
    runs = pooled.group("PRN", "dreamer-tune").runs
    assert [(run.seed, run.run_dir) for run in runs] == [(0, root_a / "PRN/dreamer-tune/seed_0"),
                                                          (1, root_b / "PRN/dreamer-tune/seed_1")]
    assert pooled.index["created"] == "2024-05-01T12:00:00+00:00 / 2024-05-02T12:00:00+00:00"
    assert pooled.index["episodes"] == EPISODES  # the sweeps agree
    assert [entry["run_dir"] for entry in pooled.skipped] == [str(root_a / "PRN/mamba/seed_7"),
                                                             str(root_b / "PRN/mamba/seed_7")]
    assert pooled.name == "a + b"


def test_cli_report_over_two_sweeps(tmp_path, capsys):
    root_a, root_b = _split_sweeps(tmp_path)
    assert main(["report", str(root_a), str(root_b), "--no-pictures"]) == 2  # no --out: it belongs to neither
    assert "--out" in capsys.readouterr().err and not (root_a / "report.md").exists()
    out = tmp_path / "table" / "paper"
    assert main(["report", str(root_a), str(root_b), "--no-pictures", "--out", str(out)]) == 0
    markdown = out.with_suffix(".md").read_text(encoding="utf-8")
    assert "# Sweep report: a + b" in markdown and str(root_b.resolve()) in markdown
    summary = json.loads((tmp_path / "table" / "paper_summary.json").read_text())
    assert {(row["env"], row["preset"]) for row in summary} == set(BEST_SUB_MEANS)


def test_two_sweeps_with_the_same_run_are_refused(tmp_path, capsys):
    root_a, _ = _split_sweeps(tmp_path)
    root_c = write_sweep(tmp_path / "c", {("PRN", "mamba"): BEST_SUB_MEANS[("PRN", "mamba")][:1]})
    assert main(["report", str(root_a), str(root_c), "--no-pictures", "--out", str(tmp_path / "r")]) == 2
    error = capsys.readouterr().err
    assert "PRN / mamba seed 0 is in both" in error and error.count("\n") == 1
    assert not (tmp_path / "r.md").exists()


def test_a_preset_built_on_mamba_is_compared_with_the_papers_mamba(tmp_path):
    from mamba_rl.report.summary import summary_rows

    sweep = load_sweep(write_sweep(tmp_path, {("PRN", "mamba-lean"): BEST_SUB_MEANS[("PRN", "mamba")],
                                              ("PRN", "rl2"): BEST_SUB_MEANS[("PRN", "dreamer-tune")]}))
    table = paper_format_table(sweep)
    assert table.header == ["env", "rl2 (ours)", "paper: RL2", "mamba-lean (ours)", "paper: MAMBA"]
    assert [getattr(cell, "text", cell) for cell in table.rows[0]][3:] == ["228.0 ± 2.2", "242.2 ± 7.9"]
    rows = {row["preset"]: row for row in summary_rows(sweep)}
    assert (rows["mamba-lean"]["method"], rows["mamba-lean"]["paper"]) == ("MAMBA", 242.2)
    assert (rows["rl2"]["method"], rows["rl2"]["paper"]) == ("RL2", 239.4)
    assert paper_number("PRN", "mamba-tiny").method == "MAMBA" and paper_number("PRN", "no-such-preset") is None
