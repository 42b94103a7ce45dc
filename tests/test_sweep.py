"""Tests for mamba_rl.sweep (`mamba-rl sweep`: the plan, the run statuses, resume, the backends, bad input) and for
the frozen held-out task set's `task_set_hash` in the evaluation results.

The sweeps that train run the real command in a subprocess, all sharing one persistent JAX compilation cache, so
that only the first tiny run pays for compiling the update (on 2 busy cores about a minute; the next ones take
seconds)."""

from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mamba_rl.cli import main
from mamba_rl.config import make_config, parse_overrides
from mamba_rl.evaluate import HELD_OUT_SEED, task_set_hash
from mamba_rl.run_setup import make_env
from mamba_rl.sweep import env_dir_name, parse_seeds, plan_sweep
from test_cli import TINY_SETTINGS, set_args

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

STEPS = 300
MORE_STEPS = 450
SEEDS = [0, 1]


@pytest.fixture(scope="module")
def sweep_env(tmp_path_factory):
    env = dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="200",
               JAX_COMPILATION_CACHE_DIR=str(tmp_path_factory.mktemp("jax_cache")),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    env.pop("RAY_ADDRESS", None)
    return env


def sweep_command(env, out, *options, seeds="2", steps=STEPS, timeout=900):
    command = [sys.executable, "-m", "mamba_rl.cli", "sweep", "--env", "PRN", "--seeds", seeds, "--steps",
               str(steps), "--out", str(out), "--no-progress", *options, *set_args(TINY_SETTINGS)]
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=timeout)
    result.report = f"exit {result.returncode}\nstdout:\n{result.stdout}\nstderr:\n{result.stderr[-4000:]}"
    return result


def read(path: Path):
    return json.loads(path.read_text())


def run_dir(out: Path, seed: int, preset: str = "mamba") -> Path:
    return out / "PRN" / preset / f"seed_{seed}"


def file_times(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def sequential_sweep(tmp_path_factory, sweep_env):
    """Two seeds, sequential backend, with the estimate; the plan and status files as this first sweep left them."""
    out = tmp_path_factory.mktemp("sweep") / "seq"
    result = sweep_command(sweep_env, out)
    assert result.returncode == 0, result.report
    return dict(out=out, result=result, plan=read(out / "sweep_plan.json"), status=read(out / "sweep_status.json"))


# ----------------------------------------------------------------------------- the sequential backend end to end

@pytest.mark.slow
def test_each_combination_is_an_ordinary_run_with_a_final_evaluation(sequential_sweep):
    out = sequential_sweep["out"]
    assert sorted(str(p.relative_to(out)) for p in out.glob("*/*/seed_*")) == ["PRN/mamba/seed_0",
                                                                               "PRN/mamba/seed_1"]
    hashes = set()
    for seed in SEEDS:
        directory = run_dir(out, seed)
        config = read(directory / "config.json")
        assert config["seed"] == seed and config["steps"] == STEPS and config["deter"] == 32
        final = read(directory / "eval_final.json")
        assert final["env_steps"] >= STEPS and final["episodes"] == 4
        assert (directory / "checkpoints" / "latest").is_dir()
        hashes.add(final["task_set_hash"])
    assert len(hashes) == 1, "every run is scored on the same held-out tasks"


@pytest.mark.slow
def test_the_plan_lists_every_run_with_its_estimate(sequential_sweep):
    plan, out = sequential_sweep["plan"], sequential_sweep["out"]
    assert [(r["env"], r["preset"], r["seed"], r["status"]) for r in plan["runs"]] == [
        ("PRN", "mamba", 0, "new"), ("PRN", "mamba", 1, "new")]
    assert [r["run_dir"] for r in plan["runs"]] == [str(run_dir(out, s)) for s in SEEDS]
    assert all(r["steps"] == STEPS and r["estimate_s"] > 0 for r in plan["runs"])
    assert plan["estimate"]["total_s"] == pytest.approx(sum(r["estimate_s"] for r in plan["runs"]))
    (measured,) = plan["estimate"]["measured"]
    assert measured["env"] == "PRN" and measured["update_s"] > 0 and measured["step_call_s"] > 0
    assert measured["sequence_length"] == 21  # 2 sub-episodes of 10 steps, plus the first observation
    printed = sequential_sweep["result"].stdout
    assert "PRN" in printed and "estimated" in printed and "2 of 2 runs to train" in printed
    assert printed.index("2 of 2 runs to train") < printed.index("timing one update")  # the plan comes at once


@pytest.mark.slow
def test_the_status_file_records_each_run_before_and_after(sequential_sweep):
    status = sequential_sweep["status"]
    assert status["finished"] is not None and status["wall_s"] > 0
    for row, seed in zip(status["runs"], SEEDS):
        assert row["seed"] == seed and row["status_before"] == "new" and row["status_after"] == "done"
        assert row["wall_s"] > 0 and row["estimate_s"] > 0
        assert row["task_set_hash"] == read(run_dir(sequential_sweep["out"], seed) / "eval_final.json")[
            "task_set_hash"]


@pytest.mark.slow
def test_the_same_sweep_again_redoes_nothing(sequential_sweep, sweep_env):
    out = sequential_sweep["out"]
    before = file_times(out / "PRN")
    result = sweep_command(sweep_env, out)
    assert result.returncode == 0, result.report
    assert "nothing to train" in result.stdout
    assert file_times(out / "PRN") == before, "no run directory file was written or added"
    status = read(out / "sweep_status.json")
    first = {row["seed"]: row for row in sequential_sweep["status"]["runs"]}
    for row in status["runs"]:
        assert row["status_before"] == row["status_after"] == "done" and row["wall_s"] == 0
        assert row["earlier"]["wall_s"] == first[row["seed"]]["wall_s"]  # the first sweep's measurement is kept


@pytest.mark.slow
def test_a_run_sweeping_to_more_steps_is_resumed_not_restarted(sequential_sweep, sweep_env, tmp_path):
    out = tmp_path / "more"
    shutil.copytree(sequential_sweep["out"], out)
    directory = run_dir(out, 0)
    final_before = read(directory / "eval_final.json")
    replay_before = {p.name: p.stat().st_mtime_ns for p in (directory / "replay").glob("*.npz")}
    metrics_before = (directory / "metrics.jsonl").read_text()
    other_seed = file_times(run_dir(out, 1))
    result = sweep_command(sweep_env, out, "--no-estimate", seeds="1", steps=MORE_STEPS)  # seed 0
    assert result.returncode == 0, result.report
    (planned,) = read(out / "sweep_plan.json")["runs"]
    assert planned["status"] == "extended" and planned["env_steps"] >= STEPS and planned["steps"] == MORE_STEPS
    final = read(directory / "eval_final.json")
    assert final["env_steps"] >= MORE_STEPS and final["updates"] > final_before["updates"]
    assert read(directory / "config.json")["steps"] == MORE_STEPS
    replay_after = {p.name: p.stat().st_mtime_ns for p in (directory / "replay").glob("*.npz")}
    assert replay_before.items() <= replay_after.items() and len(replay_after) > len(replay_before)
    metrics = (directory / "metrics.jsonl").read_text()
    assert metrics.startswith(metrics_before) and len(metrics) > len(metrics_before), "appended, not restarted"
    assert [r["step"] for r in map(json.loads, metrics.splitlines())][-1] >= MORE_STEPS
    assert file_times(run_dir(out, 1)) == other_seed, "seed 1 is not in this sweep"


@pytest.mark.slow
def test_plan_reads_each_status_from_the_run_directory(sequential_sweep, tmp_path):
    out = tmp_path / "states"
    shutil.copytree(sequential_sweep["out"], out)
    overrides = parse_overrides(TINY_SETTINGS)
    (run_dir(out, 1) / "eval_final.json").unlink()  # stopped after its last checkpoint, before the final evaluation
    stopped_early = run_dir(out, 2)
    stopped_early.mkdir()
    config = read(run_dir(out, 0) / "config.json")
    (stopped_early / "config.json").write_text(json.dumps({**config, "seed": 2}))  # and no checkpoint yet
    runs = {r.seed: r for r in plan_sweep(["PRN"], ["mamba"], [0, 1, 2, 3], STEPS, out, overrides)}
    assert runs[0].status == "done" and runs[0].env_steps >= STEPS
    assert runs[1].status == "interrupted" and runs[1].env_steps >= STEPS and runs[1].target_steps == STEPS
    assert runs[2].status == "new" and "before its first checkpoint" in runs[2].reason  # trained from the start
    assert runs[3].status == "new" and runs[3].env_steps == 0
    longer = {r.seed: r for r in plan_sweep(["mamba_rl/PRN-v0"], ["mamba"], [0], MORE_STEPS, out, overrides)}
    assert longer[0].status == "extended" and longer[0].target_steps == MORE_STEPS  # the alias is the same env
    other = plan_sweep(["PRN"], ["mamba"], [0], STEPS, out, {**overrides, "batch_size": 3})
    assert other[0].status == "blocked" and "batch_size" in other[0].reason


# ----------------------------------------------------------------------------- the other backends

@pytest.mark.slow
def test_seeds_backend_gives_the_same_layout(sequential_sweep, sweep_env, tmp_path):
    out = tmp_path / "seeds"
    result = sweep_command(sweep_env, out, "--backend", "seeds", "--no-estimate")
    assert result.returncode == 0, result.report
    assert "seeds 0, 1 together" in result.stdout
    for seed in SEEDS:
        sequential = sorted(p.name for p in run_dir(sequential_sweep["out"], seed).iterdir())
        assert sorted(p.name for p in run_dir(out, seed).iterdir()) == sequential
        assert read(run_dir(out, seed) / "config.json")["seed"] == seed
        assert read(run_dir(out, seed) / "eval_final.json")["env_steps"] >= STEPS
    rows = read(out / "sweep_status.json")["runs"]
    assert [(r["status_after"], r["trained_with"]) for r in rows] == [("done", SEEDS), ("done", SEEDS)]


@pytest.mark.slow
def test_pool_backend_with_two_workers(sweep_env, tmp_path, sequential_sweep):
    out = tmp_path / "pool"
    result = sweep_command(sweep_env, out, "--backend", "pool", "--workers", "2", "--no-estimate")
    assert result.returncode == 0, result.report
    for seed in SEEDS:
        assert read(run_dir(out, seed) / "eval_final.json")["env_steps"] >= STEPS
    rows = read(out / "sweep_status.json")["runs"]
    assert all(r["status_after"] == "done" and r["wall_s"] > 0 for r in rows)


@pytest.mark.slow
def test_ray_backend_on_a_local_instance(sweep_env, tmp_path, sequential_sweep):
    pytest.importorskip("ray", reason="Ray is missing: the test extra brings it (pip install -e '.[test]')")
    out = tmp_path / "ray"
    result = sweep_command(sweep_env, out, "--backend", "ray", "--ray", "auto", "--ray-cpus", "1", "--no-estimate")
    assert result.returncode == 0, result.report
    for seed in SEEDS:
        assert read(run_dir(out, seed) / "eval_final.json")["env_steps"] >= STEPS
    assert all(r["status_after"] == "done" for r in read(out / "sweep_status.json")["runs"])


# ----------------------------------------------------------------------------- failures and bad input

def sweep_args(out, *options, seeds="2"):
    return ["sweep", "--env", "PRN", "--seeds", seeds, "--steps", str(STEPS), "--out", str(out), "--no-estimate",
            "--no-progress", *options, *set_args(TINY_SETTINGS)]


@pytest.mark.slow
def test_a_failing_run_is_reported_and_the_others_go_on(tmp_path, monkeypatch, capsys):
    trained = []

    def fake_train(config, run_dir, resume=False, progress=True):
        trained.append(Path(run_dir).name)
        if config.seed == 0:
            raise RuntimeError("a first line\nthe last line of the error")
        return {"return_mean": 1.5}

    monkeypatch.setattr(importlib.import_module("mamba_rl.runs.loop"), "train", fake_train)
    assert main(sweep_args(tmp_path / "out", seeds="3")) == 1
    assert trained == ["seed_0", "seed_1", "seed_2"]
    rows = {r["seed"]: r for r in read(tmp_path / "out" / "sweep_status.json")["runs"]}
    assert rows[0]["status_after"] == "failed" and rows[0]["error"] == "the last line of the error"
    assert "RuntimeError" in rows[0]["traceback"]
    assert rows[1]["status_after"] == rows[2]["status_after"] == "done" and rows[1]["return_mean"] == 1.5
    assert "the last line of the error" in capsys.readouterr().out


@pytest.mark.parametrize("options, named", [
    (["--env", "NoSuchEnv-v9"], ["NoSuchEnv-v9", "mamba_rl/PRN-v0"]),
    (["--preset", "mambo"], ["mambo", "dreamer-tune"]),
    (["--set", "stepz=3"], ["stepz", "steps"]),
    (["--set", "seed=3"], ["seed", "--seeds"]),
    (["--env", "PRN", "mamba_rl/PRN-v0"], ["same environment"]),
    (["--preset", "mamba", "mamba"], ["--preset", "more than once"]),
])
@pytest.mark.slow
def test_bad_input_exits_2_naming_it(tmp_path, capsys, options, named):
    code = main(sweep_args(tmp_path / "out") + options)  # a later --env / --preset replaces the earlier one
    assert code == 2
    err = capsys.readouterr().err
    for word in named:
        assert word in err
    assert "Traceback" not in err and not (tmp_path / "out").exists()


@pytest.mark.parametrize("options, named", [
    (["--steps", "0"], "--steps"), (["--steps", "many"], "--steps"), (["--workers", "0"], "--workers"),
    (["--seeds", "0"], "--seeds"), (["--seeds", "1,1"], "--seeds"), (["--backend", "slurm"], "--backend"),
])
@pytest.mark.slow
def test_bad_option_values_are_argparse_errors(tmp_path, capsys, options, named):
    with pytest.raises(SystemExit) as info:
        main(sweep_args(tmp_path / "out") + options)
    assert info.value.code == 2
    assert named in capsys.readouterr().err


@pytest.mark.slow
def test_missing_steps_is_an_argparse_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["sweep", "--env", "PRN", "--seeds", "2", "--out", str(tmp_path)])
    assert info.value.code == 2
    assert "--steps" in capsys.readouterr().err


@pytest.mark.slow
def test_ray_backend_without_ray_names_the_extra(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    assert main(sweep_args(tmp_path / "out", "--backend", "ray")) == 2
    assert "pip install 'mamba-rl[cluster]'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_dry_run_prints_the_plan_and_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    assert main(sweep_args(tmp_path / "out", "--dry-run", "--preset", "mamba", "dreamer-tune")) == 0
    out = capsys.readouterr().out
    assert "4 of 4 runs to train" in out and "dreamer-tune" in out and "new" in out
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_env_directory_names():
    assert env_dir_name("mamba_rl/PRN-v0") == env_dir_name("PRN") == "PRN"
    assert env_dir_name("mamba_rl/Rooms3-v0") == env_dir_name("Rooms-3") == "Rooms-3"
    assert env_dir_name("my_pkg.envs:Thing/Env-v1") == "my_pkg.envs_Thing_Env-v1"


@pytest.mark.slow
def test_seed_counts_and_lists():
    assert parse_seeds("4") == [0, 1, 2, 3]
    assert parse_seeds("0,2") == [0, 2]
    assert parse_seeds("3,") == [3]


# ----------------------------------------------------------------------------- the frozen held-out task set

def held_out_tasks(count: int, seed: int = HELD_OUT_SEED, env_id: str = "PRN"):
    env = make_env(make_config("mamba", env_id, {}), 2, seed)
    try:
        return env.sample_tasks(count, seed)
    finally:
        env.close()


@pytest.mark.slow
def test_task_set_hash_is_stable_and_tells_task_sets_apart():
    first = task_set_hash(held_out_tasks(20))
    assert len(first) == 16 and int(first, 16) >= 0
    assert task_set_hash(held_out_tasks(20)) == first, "the same seed draws the same tasks"
    assert task_set_hash(held_out_tasks(20, seed=HELD_OUT_SEED + 1)) != first
    assert task_set_hash(held_out_tasks(19)) != first
    assert task_set_hash(held_out_tasks(20)[::-1]) != first, "the order is part of the set"
    assert task_set_hash(held_out_tasks(20, env_id="Rooms-3")) != task_set_hash(held_out_tasks(20, env_id="Rooms-2"))


@pytest.mark.slow
def test_task_set_hash_of_plain_python_tasks():
    tasks = [{"goal": np.array([0.5, 1.0], np.float32), "speed": 2.0}]
    assert task_set_hash(tasks) == task_set_hash([{"goal": np.array([0.5, 1.0], np.float32), "speed": 2.0}])
    assert task_set_hash(tasks) != task_set_hash([{"goal": np.array([0.5, 1.0], np.float32), "speed": 2.5}])
    assert task_set_hash(tasks) != task_set_hash([{"goal": np.array([0.5, 1.0], np.float64), "speed": 2.0}])


@pytest.mark.slow
def test_eval_json_carries_the_task_set_hash_and_sub_episode_returns(sequential_sweep, sweep_env, tmp_path):
    directory = run_dir(sequential_sweep["out"], 0)
    output = tmp_path / "eval.json"
    command = [sys.executable, "-m", "mamba_rl.cli", "eval", str(directory), "--episodes", "4", "--output",
               str(output)]
    result = subprocess.run(command, capture_output=True, text=True, env=sweep_env, timeout=600)
    assert result.returncode == 0, result.stderr[-4000:]
    evaluation = read(output)
    config = make_config("mamba", "PRN", parse_overrides(TINY_SETTINGS))
    env = make_env(config, 4, HELD_OUT_SEED)
    expected = task_set_hash(env.sample_tasks(4, HELD_OUT_SEED))
    env.close()
    assert evaluation["task_set_hash"] == expected
    # the training's evaluations used the same 4 held-out tasks (eval_tasks=4)
    assert read(directory / "eval_final.json")["task_set_hash"] == expected
    for key in ("sub1_mean", "sub1_std", "sub2_mean", "sub2_std"):
        assert np.isfinite(evaluation[key]), key
