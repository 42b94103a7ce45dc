"""Tests for mamba_rl.sweep_eval (`mamba-rl evaluate-sweep`): steps to convergence, the per-run and per-sweep files
of a tiny 2-seed sweep trained and scored through the real command line, the cache, incomparable groups, skipped
runs and bad input. The sweep shares test_sweep's helpers and its persistent JAX compilation cache fixture."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest

from mamba_rl.cli import main
from mamba_rl.config import make_config, parse_overrides
from mamba_rl.evaluate import HELD_OUT_SEED, task_set_hash
from mamba_rl.run_setup import make_env
from mamba_rl.sweep_eval import (CONVERGENCE, curve_convergence, evaluation_noise, find_runs, group_runs, has_learned,
                                 is_reusable, read_curve, steps_to_convergence, trailing_mean)
from test_cli import TINY_SETTINGS
from test_sweep import SEEDS, file_times, read, run_dir, sweep_command, sweep_env  # noqa: F401 - a fixture

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

EPISODES = 8
STEPS_100 = [100, 200, 300, 400, 500, 600, 700]

RUN_KEYS = {"run_dir", "env_id", "env", "preset", "seed", "episodes", "held_out_seed", "task_set_hash",
            "num_sub_episodes", "checkpoints", "curve", "steps_to_convergence", "convergence", "final_env_steps",
            "config_steps"}
CHECKPOINT_KEYS = {"env_steps", "return_mean", "return_std", "sub_means", "sub_stds", "returns", "sub_returns"}
CURVE_KEYS = {"env_steps", "wall_time_s", "updates", "return_mean", "return_std", "sub_means"}
GROUP_KEYS = {"env", "env_id", "preset", "seeds", "task_set_hash", "best_mean", "best_std", "latest_mean",
              "latest_std", "steps_to_convergence_mean", "steps_to_convergence_std", "sub_means", "final_env_steps"}


# ----------------------------------------------------------------------------- steps to convergence

@pytest.mark.slow
def test_trailing_mean_averages_up_to_three_evaluations():
    assert trailing_mean([3.0, 6.0, 9.0, 12.0]) == [3.0, 4.5, 6.0, 9.0]


@pytest.mark.slow
def test_convergence_of_a_rising_curve():
    # smoothed [0, 3, 6, 10, 12, 12]: lo 0, hi 12, threshold 11.4, first reached at the 5th evaluation; the
    # changes [6, 6, 0, 0, 0] have a median absolute deviation of 0, so any rise is learning
    assert steps_to_convergence(STEPS_100[:6], [0, 6, 12, 12, 12, 12]) == 500


@pytest.mark.slow
def test_convergence_of_a_negative_return_curve():
    # smoothed [-50, -50, -36.67, -23.33, -10, -10, -10]: lo -50, hi -10, threshold -12
    assert steps_to_convergence(STEPS_100, [-50, -50, -10, -10, -10, -10, -10]) == 500
    # a dip below the start, then a rise: smoothed [-30, -45, -60, -63.33, -46.67, -20.67, -10.33, -10.67, -10,
    # -10.33], lo -63.33, hi -10.33, threshold -12.98; noise 3.15 (the plateau's wiggles), margin 10.9 < rise 19.67.
    # (This replaces [-30, -60, -90, -40, -10, -10], which ends 10 above its start after swings of 50: noise, not
    # learning, and no longer converged.)
    curve = [-30, -60, -90, -40, -10, -12, -9, -11, -10, -10]
    assert steps_to_convergence([100 * (i + 1) for i in range(10)], curve) == 700


@pytest.mark.slow
def test_convergence_does_not_change_when_returns_are_shifted_or_scaled():
    returns = [1.0, 4.0, 2.0, 8.0, 9.0, 9.5, 9.0]  # smoothed [1, 2.5, 2.33, 4.67, 6.33, 8.83, 9.17]: threshold 8.76
    # noise 1.83 (changes [3, -2, 6, 1, 0.5, -0.5]: median 0.75, MAD 1.75), margin 6.36 < rise 8.17
    assert steps_to_convergence(STEPS_100, returns) == 600
    assert steps_to_convergence(STEPS_100, [3 * r - 500 for r in returns]) == 600


STEPS_1K = [1000 * (i + 1) for i in range(12)]
FLAT = [50, 47, 53, 49, 55, 48, 52, 51, 54, 50, 53]  # noise around 50, no trend
RISING = [0, 2, -1, 1, 20, 40, 60, 58, 61, 59, 60, 62]  # noise around 0, a rise to 60, noise around 60


@pytest.mark.slow
def test_a_flat_noisy_curve_has_not_converged():
    # the definition before this one (final smoothed level against the smoothed minimum, nothing more) called it
    # converged at 5,000: smoothed [50, 48.5, 50, 49.67, 52.33, ...], lo 48.5, hi 52.33, threshold 52.14
    assert evaluation_noise(FLAT) == pytest.approx(4.72, abs=0.01)  # changes: median 1, MAD 4.5
    assert not has_learned(FLAT)  # rise 52.33 - 50 = 2.33 against a margin of 3 * 4.72 * 1.155 = 16.3
    assert steps_to_convergence(STEPS_1K[:len(FLAT)], FLAT) is None


@pytest.mark.slow
def test_a_rising_then_flat_curve_converges_where_it_reaches_its_plateau():
    # smoothed [0, 1, 0.33, 0.67, 6.67, 20.33, 40, 52.67, 59.67, 59.33, 60, 60.33]: lo 0, hi 60.33, threshold
    # 57.32, first reached at the 9th evaluation; noise 4.19 from the changes, the rise 60.33 well above 14.5
    assert has_learned(RISING)
    assert steps_to_convergence(STEPS_1K, RISING) == 9000


@pytest.mark.slow
@pytest.mark.parametrize("shift", [1000.0, -1000.0])
def test_shifting_every_return_keeps_the_verdict(shift):
    assert steps_to_convergence(STEPS_1K, [r + shift for r in RISING]) == 9000
    assert steps_to_convergence(STEPS_1K[:len(FLAT)], [r + shift for r in FLAT]) is None
    errors = [2.0] * len(RISING)  # standard errors do not move with the returns
    assert steps_to_convergence(STEPS_1K, [r + shift for r in RISING], standard_errors=errors) == 9000


@pytest.mark.slow
def test_the_standard_errors_set_a_floor_under_the_noise():
    steps = STEPS_1K[:6]
    stepped = [0.0, 0.0, 0.0, 5.0, 5.0, 5.0]  # changes [0, 0, 5, 0, 0]: no fluctuation of its own
    # smoothed [0, 0, 0, 1.67, 3.33, 5]: threshold 4.75, reached at the 6th evaluation
    assert evaluation_noise(stepped) == 0.0 and steps_to_convergence(steps, stepped) == 6000
    # evaluations whose means are known to +-1: the rise of 5 clears the margin of 3 * 1 * 1.155 = 3.5
    assert steps_to_convergence(steps, stepped, standard_errors=[1.0] * 6) == 6000
    # known to +-2 (the median of those known), margin 6.9: the rise of 5 is noise
    assert evaluation_noise(stepped, [2.0, None, 2.0, 1.0, 3.0, math.nan]) == 2.0
    assert steps_to_convergence(steps, stepped, standard_errors=[2.0] * 6) is None


@pytest.mark.slow
def test_two_evaluations_converge_only_with_standard_errors():
    # Before, [0, 10] converged on its own; but two evaluations (one change) cannot tell a rise from noise, [3.1,
    # 3.4] would have "converged" as well. Their standard errors can: +-0.5 gives a margin of 1.8.
    assert steps_to_convergence([150, 300], [0.0, 10.0]) is None
    assert steps_to_convergence([150, 300], [0.0, 10.0], standard_errors=[0.5, 0.5]) == 300  # threshold 4.75
    assert steps_to_convergence([150, 300], [0.0, 10.0], standard_errors=[4.0, 4.0]) is None  # margin 14.7


@pytest.mark.slow
def test_the_standard_errors_come_from_the_curves_std_and_the_eval_tasks():
    curve = {"env_steps": [150, 300], "return_mean": [0.0, 10.0], "return_std": [5.0, None]}
    assert curve_convergence(curve, eval_tasks=100) == 300  # standard error 0.5
    assert curve_convergence(curve, eval_tasks=4) is None  # 2.5: margin 9.2 against the rise of 5 (smoothed)
    assert curve_convergence(curve, eval_tasks=None) is None  # unknown: two evaluations cannot say
    assert curve_convergence({"env_steps": [], "return_mean": []}, 100) is None


@pytest.mark.slow
def test_a_curve_that_starts_at_its_final_level_has_not_converged():
    # Before, this converged at its first evaluation (smoothed [10, 5, 3.33, 0, 3.33, 6.67, 10], threshold 9.5):
    # a run that ends where it started learned nothing, so it has no step of convergence
    assert steps_to_convergence(STEPS_100, [10, 0, 0, 0, 10, 10, 10]) is None
    # nor does one that rose and fell back
    assert steps_to_convergence(STEPS_1K, RISING[:7] + [30, 10, 2, 0, 1]) is None


@pytest.mark.slow
@pytest.mark.parametrize("returns", [[5.0, 5.0, 5.0, 5.0], [-3.0, -3.0], [10.0, 8.0, 6.0], [7.0], []])
def test_no_convergence_without_improvement_or_evaluations(returns):
    assert steps_to_convergence(STEPS_100[:len(returns)], returns) is None
    assert steps_to_convergence(STEPS_100[:len(returns)], returns, standard_errors=[0.0] * len(returns)) is None


@pytest.mark.slow
def test_a_resumed_run_that_logs_steps_again_keeps_the_later_rows(tmp_path):
    rows = [{"step": 100, "eval/return_mean": 1.0, "eval/return_std": 0.5, "eval/sub1_mean": 0.4,
             "eval/sub2_mean": 0.6, "wall_time": 10.0, "train/updates": 3},
            {"step": 150, "train/loss": 2.0},  # a training row: not an evaluation
            {"step": 200, "eval/return_mean": 2.0, "eval/return_std": None, "eval/sub1_mean": 1.0,
             "eval/sub2_mean": 1.0, "wall_time": 20.0, "train/updates": 6},
            # resumed from its checkpoint at step 100: the evaluation at 200 is redone
            {"step": 200, "eval/return_mean": 3.0, "eval/return_std": 0.1, "eval/sub1_mean": 1.0,
             "eval/sub2_mean": 2.0, "wall_time": 25.0, "train/updates": 6}]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(row) + "\n" for row in rows))
    assert read_curve(tmp_path) == {"env_steps": [100, 200], "wall_time_s": [10.0, 25.0], "updates": [3, 6],
                                    "return_mean": [1.0, 3.0], "return_std": [0.5, 0.1],
                                    "sub_means": [[0.4, 0.6], [1.0, 2.0]]}
    assert read_curve(tmp_path / "absent") == {key: [] for key in CURVE_KEYS}


def synthetic_row(seed, best, latest, converged, task_set="aaaa", sub_means=(0.0, 0.0)):
    scored = {"best": {"return_mean": best, "sub_means": list(sub_means)}, "latest": {"return_mean": latest}}
    return {"run_dir": f"PRN/mamba/seed_{seed}", "env": "PRN", "env_id": "PRN", "preset": "mamba", "seed": seed,
            "task_set_hash": task_set, "num_sub_episodes": 2, "checkpoints": scored,
            "steps_to_convergence": converged, "final_env_steps": 1000 + seed}


@pytest.mark.slow
def test_groups_average_over_seeds_with_ddof_0():
    rows = [synthetic_row(2, 9.0, 3.0, None, sub_means=(4.0, 5.0)), synthetic_row(0, 0.0, 1.0, 100, sub_means=(
        0.0, 0.0)), synthetic_row(1, 3.0, 2.0, 300, sub_means=(2.0, 1.0))]
    (group,), skipped = group_runs(rows)
    assert skipped == [] and group["seeds"] == [0, 1, 2] and group["final_env_steps"] == [1000, 1001, 1002]
    assert group["best_mean"] == pytest.approx(4.0) and group["best_std"] == pytest.approx(math.sqrt(14.0))
    assert group["latest_mean"] == pytest.approx(2.0) and group["latest_std"] == pytest.approx(math.sqrt(2 / 3))
    assert group["sub_means"] == pytest.approx([2.0, 2.0])
    # over the 2 seeds that converged
    assert group["steps_to_convergence_mean"] == 200 and group["steps_to_convergence_std"] == 100
    assert group["converged_seeds"] == 2
    other = [synthetic_row(0, 1.0, 1.0, None), synthetic_row(1, 2.0, 2.0, None, task_set="bbbb")]
    groups, (skip,) = group_runs(rows + [{**row, "preset": "dreamer"} for row in other])
    assert [g["preset"] for g in groups] == ["mamba"] and groups[0]["steps_to_convergence_mean"] == 200
    assert skip["kind"] == "group" and "aaaa: PRN/mamba/seed_0" in skip["reason"] and "bbbb" in skip["reason"]


@pytest.mark.slow
def test_a_run_file_is_reused_only_for_the_same_episodes_and_checkpoint_steps():
    record = {key: None for key in ("run_dir", "env_id", "env", "preset", "seed", "task_set_hash",
                                    "num_sub_episodes", "curve", "steps_to_convergence", "convergence",
                                    "final_env_steps", "config_steps")}
    record.update(episodes=8, held_out_seed=HELD_OUT_SEED,
                  checkpoints={"best": {"env_steps": 150}, "latest": {"env_steps": 300}})
    on_disk = {"best": 150, "latest": 300}
    assert is_reusable(record, 8, ["best", "latest"], on_disk)
    assert is_reusable(record, 8, ["best"], {"best": 150, "latest": 450}), "latest is not asked for"
    assert not is_reusable(record, 9, ["best", "latest"], on_disk)
    assert not is_reusable(record, 8, ["best", "latest"], {"best": 150, "latest": 450}), "trained further"
    assert not is_reusable({**record, "held_out_seed": 7}, 8, ["best"], on_disk)
    assert not is_reusable({**record, "checkpoints": {"best": {"env_steps": 150}}}, 8, ["best", "latest"], on_disk)
    assert not is_reusable({k: v for k, v in record.items() if k != "curve"}, 8, ["best"], on_disk)
    assert not is_reusable(None, 8, ["best"], on_disk)


# ----------------------------------------------------------------------------- a tiny sweep, end to end

def cli_command(env, *arguments):
    """`mamba-rl ARGUMENTS` in a subprocess that shares the sweep's compilation cache."""
    result = subprocess.run([sys.executable, "-m", "mamba_rl.cli", *map(str, arguments)], capture_output=True,
                            text=True, env=env, timeout=600)
    result.report = f"exit {result.returncode}\nstdout:\n{result.stdout}\nstderr:\n{result.stderr[-4000:]}"
    return result


def evaluate_command(env, directory, *options, episodes=EPISODES):
    return cli_command(env, "evaluate-sweep", directory, "--episodes", episodes, "--no-progress", *options)


def run_files(out):
    return {seed: run_dir(out, seed) / "eval_sweep.json" for seed in SEEDS}


@pytest.fixture(scope="module")
def evaluated_sweep(tmp_path_factory, sweep_env):
    """A 2-seed sweep of 300 steps, then `evaluate-sweep` on it: the files as that first evaluation left them."""
    out = tmp_path_factory.mktemp("sweep_eval") / "sweep"
    trained = sweep_command(sweep_env, out, "--no-estimate")
    assert trained.returncode == 0, trained.report
    result = evaluate_command(sweep_env, out)
    assert result.returncode == 0, result.report
    return dict(out=out, result=result, summary=read(out / "sweep_eval.json"),
                runs={seed: read(path) for seed, path in run_files(out).items()},
                times={seed: path.stat().st_mtime_ns for seed, path in run_files(out).items()})


@pytest.mark.slow
def test_each_run_file_holds_every_episode_of_each_checkpoint(evaluated_sweep):
    config = make_config("mamba", "PRN", parse_overrides(TINY_SETTINGS))
    env = make_env(config, 2, HELD_OUT_SEED)
    expected_hash = task_set_hash(env.sample_tasks(EPISODES, HELD_OUT_SEED))
    env.close()
    for seed, record in evaluated_sweep["runs"].items():
        assert set(record) == RUN_KEYS
        assert record["run_dir"] == f"PRN/mamba/seed_{seed}" and record["seed"] == seed
        assert (record["env_id"], record["env"], record["preset"]) == ("PRN", "PRN", "mamba")
        assert record["episodes"] == EPISODES and record["held_out_seed"] == HELD_OUT_SEED
        assert record["task_set_hash"] == expected_hash and record["num_sub_episodes"] == 2
        assert record["config_steps"] == 300 and record["convergence"] == CONVERGENCE
        final = read(run_dir(evaluated_sweep["out"], seed) / "eval_final.json")
        assert record["final_env_steps"] == final["env_steps"] >= 300
        assert set(record["checkpoints"]) == {"best", "latest"}
        assert record["checkpoints"]["latest"]["env_steps"] == final["env_steps"]
        assert 0 < record["checkpoints"]["best"]["env_steps"] <= final["env_steps"]
        for scored in record["checkpoints"].values():
            assert set(scored) == CHECKPOINT_KEYS
            returns, sub_returns = np.array(scored["returns"]), np.array(scored["sub_returns"])
            assert returns.shape == (EPISODES,) and sub_returns.shape == (EPISODES, 2)
            np.testing.assert_allclose(sub_returns.sum(1), returns, rtol=1e-6, atol=1e-6)
            assert scored["return_mean"] == pytest.approx(returns.mean())
            assert scored["return_std"] == pytest.approx(returns.std())
            np.testing.assert_allclose(scored["sub_means"], sub_returns.mean(0))
            np.testing.assert_allclose(scored["sub_stds"], sub_returns.std(0))


@pytest.mark.slow
def test_the_curve_and_convergence_come_from_the_metrics(evaluated_sweep):
    for seed, record in evaluated_sweep["runs"].items():
        rows = [json.loads(line) for line in
                (run_dir(evaluated_sweep["out"], seed) / "metrics.jsonl").read_text().splitlines()]
        evals = [row for row in rows if "eval/return_mean" in row]
        curve = record["curve"]
        assert set(curve) == CURVE_KEYS
        assert curve["env_steps"] == [row["step"] for row in evals] and len(evals) >= 2  # every 150 steps, and 300
        assert curve["return_mean"] == [row["eval/return_mean"] for row in evals]
        assert curve["updates"] == [row["train/updates"] for row in evals]
        assert curve["sub_means"] == [[row["eval/sub1_mean"], row["eval/sub2_mean"]] for row in evals]
        assert all(t > 0 for t in curve["wall_time_s"])
        eval_tasks = read(run_dir(evaluated_sweep["out"], seed) / "config.json")["eval_tasks"]
        assert record["steps_to_convergence"] == curve_convergence(curve, eval_tasks)


@pytest.mark.slow
def test_the_sweep_file_lists_the_runs_and_averages_the_group(evaluated_sweep):
    summary, runs = evaluated_sweep["summary"], evaluated_sweep["runs"]
    assert {"created", "episodes", "held_out_seed", "convergence", "runs", "groups", "skipped"} <= set(summary)
    assert summary["episodes"] == EPISODES and summary["held_out_seed"] == HELD_OUT_SEED
    assert summary["skipped"] == []
    assert [row["seed"] for row in summary["runs"]] == SEEDS
    for row in summary["runs"]:
        record = runs[row["seed"]]
        assert row["path"] == f"PRN/mamba/seed_{row['seed']}/eval_sweep.json"
        assert set(row) == RUN_KEYS | {"path"}
        for name, scored in row["checkpoints"].items():
            assert set(scored) == CHECKPOINT_KEYS - {"returns", "sub_returns"}
            assert scored["return_mean"] == record["checkpoints"][name]["return_mean"]
    (group,) = summary["groups"]
    assert GROUP_KEYS <= set(group)
    assert (group["env"], group["env_id"], group["preset"], group["seeds"]) == ("PRN", "PRN", "mamba", SEEDS)
    assert group["task_set_hash"] == runs[0]["task_set_hash"]
    for name in ("best", "latest"):
        means = [runs[seed]["checkpoints"][name]["return_mean"] for seed in SEEDS]
        assert group[f"{name}_mean"] == pytest.approx(np.mean(means))
        assert group[f"{name}_std"] == pytest.approx(np.std(means))  # ddof=0
    np.testing.assert_allclose(group["sub_means"], np.mean([runs[s]["checkpoints"]["best"]["sub_means"]
                                                            for s in SEEDS], axis=0))
    assert group["final_env_steps"] == [runs[seed]["final_env_steps"] for seed in SEEDS]
    converged = [runs[seed]["steps_to_convergence"] for seed in SEEDS if runs[seed]["steps_to_convergence"]]
    expected = np.mean(converged) if converged else None
    assert group["steps_to_convergence_mean"] == (pytest.approx(expected) if converged else None)
    printed = evaluated_sweep["result"].stdout
    assert "evaluated" in printed and "steps to convergence" in printed and "PRN" in printed


@pytest.mark.slow
def test_a_second_run_reuses_the_files_and_force_evaluates_again(evaluated_sweep, sweep_env):
    out = evaluated_sweep["out"]
    sweep_file_time = (out / "sweep_eval.json").stat().st_mtime_ns
    again = evaluate_command(sweep_env, out)
    assert again.returncode == 0, again.report
    assert again.stdout.count("cached") == 2 and "evaluated" not in again.stdout
    assert {seed: path.stat().st_mtime_ns for seed, path in run_files(out).items()} == evaluated_sweep["times"]
    assert (out / "sweep_eval.json").stat().st_mtime_ns == sweep_file_time, "nothing changed, nothing written"

    forced = evaluate_command(sweep_env, out, "--force")
    assert forced.returncode == 0, forced.report
    assert forced.stdout.count("evaluated") == 2 and "cached" not in forced.stdout
    for seed, path in run_files(out).items():
        assert path.stat().st_mtime_ns != evaluated_sweep["times"][seed]
        record = read(path)
        for name, scored in record["checkpoints"].items():  # the same deterministic policy on the same tasks
            np.testing.assert_allclose(scored["returns"], evaluated_sweep["runs"][seed]["checkpoints"][name][
                "returns"], rtol=1e-5, atol=1e-5)
    assert not list(out.rglob("*.tmp")), "temporary files are renamed into place"


def copy_of(evaluated_sweep, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(evaluated_sweep["out"], out)
    return out


@pytest.mark.slow
def test_a_cached_run_file_gets_the_current_convergence_without_evaluating_again(evaluated_sweep, tmp_path, capsys):
    out = copy_of(evaluated_sweep, tmp_path)
    path = run_dir(out, 0) / "eval_sweep.json"
    record = read(path)
    # as an earlier mamba-rl wrote it: another definition, a step for a curve that may not have learned
    path.write_text(json.dumps({**record, "steps_to_convergence": 6000, "convergence": "an earlier definition"}))
    assert main(["evaluate-sweep", str(out), "--episodes", str(EPISODES), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert printed.count(": cached:") == 2 and ": evaluated:" not in printed, "recomputed, not evaluated again"
    assert read(path) == record
    row = next(row for row in read(out / "sweep_eval.json")["runs"] if row["seed"] == 0)
    assert (row["steps_to_convergence"], row["convergence"]) == (record["steps_to_convergence"], CONVERGENCE)


@pytest.mark.slow
def test_a_group_scored_on_different_task_sets_is_skipped(evaluated_sweep, tmp_path, capsys):
    out = copy_of(evaluated_sweep, tmp_path)
    path = run_dir(out, 1) / "eval_sweep.json"
    record = read(path)
    record["task_set_hash"] = "0123456789abcdef"  # as if seed 1 had been scored on other tasks
    path.write_text(json.dumps(record))
    assert main(["evaluate-sweep", str(out), "--episodes", str(EPISODES), "--no-progress"]) == 1
    summary = read(out / "sweep_eval.json")
    assert summary["groups"] == [] and len(summary["runs"]) == 2
    (skipped,) = summary["skipped"]
    assert skipped["run_dir"] == "PRN/mamba"
    for named in ("not comparable", "0123456789abcdef", evaluated_sweep["runs"][0]["task_set_hash"],
                  "PRN/mamba/seed_0", "PRN/mamba/seed_1"):
        assert named in skipped["reason"]
    assert "not comparable" in capsys.readouterr().out


@pytest.mark.slow
def test_runs_are_found_without_a_plan_and_one_with_no_checkpoint_is_skipped(evaluated_sweep, tmp_path, capsys):
    out = copy_of(evaluated_sweep, tmp_path)
    (out / "sweep_plan.json").unlink()
    started = run_dir(out, 2)
    started.mkdir()
    config = read(run_dir(out, 0) / "config.json")
    (started / "config.json").write_text(json.dumps({**config, "seed": 2}))  # stopped before its first checkpoint
    assert main(["evaluate-sweep", str(out), "--episodes", str(EPISODES), "--no-progress"]) == 1
    summary = read(out / "sweep_eval.json")
    assert [row["seed"] for row in summary["runs"]] == SEEDS
    assert summary["skipped"] == [{"run_dir": "PRN/mamba/seed_2", "reason": summary["skipped"][0]["reason"],
                                   "kind": "run"}]
    assert "no checkpoint" in summary["skipped"][0]["reason"]
    (group,) = summary["groups"]
    assert group["seeds"] == SEEDS, "the skipped run is not averaged"
    assert not (started / "eval_sweep.json").exists()
    assert "PRN/mamba/seed_2: skipped: no checkpoint" in capsys.readouterr().out


def test_runs_of_an_earlier_sweep_into_the_same_dir_are_found_after_the_plans(tmp_path):
    out = tmp_path / "sweep"
    for env, preset, seed in (("PRN", "mamba", 0), ("PRN", "mamba", 1), ("Rooms-3", "dreamer-tune", 0)):
        (out / env / preset / f"seed_{seed}").mkdir(parents=True)
        (out / env / preset / f"seed_{seed}" / "config.json").write_text("{}")
    # the last sweep into OUT planned Rooms-3 seeds 0 and 1 (seed 1 not started); PRN came from an earlier one
    plan = {"runs": [{"run_dir": str(tmp_path / "moved" / "Rooms-3" / "dreamer-tune" / f"seed_{seed}")}
                     for seed in (0, 1)]}
    (out / "sweep_plan.json").write_text(json.dumps(plan))
    found = [str(path.relative_to(out)) for path in find_runs(out)]
    assert found == ["Rooms-3/dreamer-tune/seed_0", "Rooms-3/dreamer-tune/seed_1", "PRN/mamba/seed_0",
                     "PRN/mamba/seed_1"]


@pytest.mark.slow
def test_one_run_directory_and_fewer_episodes(evaluated_sweep, sweep_env, tmp_path):
    out = copy_of(evaluated_sweep, tmp_path)
    directory = run_dir(out, 0)
    result = evaluate_command(sweep_env, directory, "--checkpoints", "best", episodes=3)
    assert result.returncode == 0, result.report
    record = read(directory / "eval_sweep.json")  # 3 episodes instead of 8: evaluated again
    assert record["episodes"] == 3 and list(record["checkpoints"]) == ["best"]
    assert len(record["checkpoints"]["best"]["sub_returns"]) == 3
    summary = read(directory / "sweep_eval.json")
    (row,) = summary["runs"]
    assert row["run_dir"] == "." and row["path"] == "eval_sweep.json"
    (group,) = summary["groups"]
    assert group["seeds"] == [0] and group["latest_mean"] is None and group["best_std"] == 0.0
    assert math.isclose(group["best_mean"], record["checkpoints"]["best"]["return_mean"])


@pytest.mark.slow
def test_mamba_rl_eval_writes_each_episodes_sub_returns(evaluated_sweep, sweep_env, tmp_path):
    output = tmp_path / "eval.json"
    result = cli_command(sweep_env, "eval", run_dir(evaluated_sweep["out"], 0), "--episodes", 3, "--output", output)
    assert result.returncode == 0, result.report
    evaluation = read(output)
    assert np.array(evaluation["sub_returns"]).shape == (3, 2)
    np.testing.assert_allclose(np.sum(evaluation["sub_returns"], 1), evaluation["returns"], rtol=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------- bad input

@pytest.mark.slow
def test_a_directory_with_no_runs_exits_2(tmp_path, capsys):
    assert main(["evaluate-sweep", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "holds no runs" in err and str(tmp_path) in err and "Traceback" not in err
    assert not (tmp_path / "sweep_eval.json").exists()


@pytest.mark.slow
def test_a_missing_directory_exits_2(tmp_path, capsys):
    assert main(["evaluate-sweep", str(tmp_path / "nowhere")]) == 2
    assert "no such directory" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("value", ["bset", "best,best", ","])
def test_bad_checkpoint_names_are_argparse_errors(tmp_path, capsys, value):
    with pytest.raises(SystemExit) as info:
        main(["evaluate-sweep", str(tmp_path), "--checkpoints", value])
    assert info.value.code == 2
    assert "--checkpoints" in capsys.readouterr().err
