"""Tests for the command line (mamba_rl.cli): envs, help texts, an end-to-end train + eval, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mamba_rl.cli import main

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

TINY_SETTINGS = [
    "deter=32", "hidden=16", "stoch=4", "classes=4", "units=16", "encoder_units=32", "encoder_layers=1",
    "imag_starts=8", "wm_indices=8", "batch_size=2", "bins=31", "head_layers=1",
    "env_kwargs.sub_episode_length=10", "env_kwargs.num_sub_episodes=2", "num_envs=2", "prefill_episodes=2",
    "pretrain_updates=2", "train_ratio=0.1", "eval_tasks=4", "eval_every=150", "checkpoint_every=150",
    "log_every=150", "tensorboard=false",
]


def set_args(settings):
    out = []
    for s in settings:
        out += ["--set", s]
    return out


# ----------------------------------------------------------------------------- envs / help

def test_envs_lists_prn(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    assert main(["envs"]) == 0
    out = capsys.readouterr().out
    assert "mamba_rl/PRN-v0" in out and "PRN" in out
    assert "100 x 3" in out


def test_envs_json(capsys):
    assert main(["envs", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    prn = [r for r in rows if r["id"] == "mamba_rl/PRN-v0"]
    assert len(prn) == 1
    assert prn[0]["alias"] == "PRN" and prn[0]["T"] == 100 and prn[0]["K"] == 3


def test_envs_table_shows_full_id_at_80_columns(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    assert main(["envs"]) == 0
    assert "mamba_rl/PRN-v0" in capsys.readouterr().out


def test_help_in_a_real_subprocess():
    script = Path(sys.executable).parent / "mamba-rl"
    command = [str(script)] if script.exists() else [sys.executable, "-m", "mamba_rl.cli"]
    result = subprocess.run(command + ["--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    for word in ("train", "eval", "envs"):
        assert word in result.stdout


def test_train_help_mentions_the_options(capsys):
    with pytest.raises(SystemExit) as info:
        main(["train", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for option in ("--env", "--preset", "--steps", "--seed", "--logdir", "--set", "--resume", "--no-progress",
                   "--help-config"):
        assert option in out, option
    assert "dreamer-vanilla" in out  # the preset names are listed


def test_help_config_lists_fields(capsys):
    assert main(["train", "--help-config"]) == 0
    out = capsys.readouterr().out
    assert "free_bits = 1.0" in out and "wm_horizon_steps" in out


# ----------------------------------------------------------------------------- end to end

@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("cli") / "run"
    code = main(["train", "--env", "PRN", "--steps", "300", "--seed", "1", "--logdir", str(run_dir),
                 "--no-progress"] + set_args(TINY_SETTINGS))
    return run_dir, code


@pytest.mark.slow
def test_cli_train_writes_a_run(cli_run):
    run_dir, code = cli_run
    assert code == 0
    config = json.loads((run_dir / "config.json").read_text())
    assert config["steps"] == 300 and config["seed"] == 1 and config["deter"] == 32
    assert config["env_kwargs"] == {"sub_episode_length": 10, "num_sub_episodes": 2}
    assert config["tensorboard"] is False
    final = json.loads((run_dir / "eval_final.json").read_text())
    assert final["env_steps"] >= 300 and final["episodes"] == 4
    assert (run_dir / "checkpoints" / "latest").is_dir() and (run_dir / "checkpoints" / "best").is_dir()
    assert list((run_dir / "replay").glob("*.npz"))
    assert not (run_dir / "tb").exists()


@pytest.mark.slow
def test_cli_eval_writes_summary(cli_run, capsys):
    run_dir, code = cli_run
    assert code == 0
    capsys.readouterr()
    assert main(["eval", str(run_dir), "--episodes", "5"]) == 0
    out = capsys.readouterr().out
    assert "written to" in out
    result = json.loads((run_dir / "eval_best.json").read_text())
    assert result["checkpoint"] == "best" and result["episodes"] == 5
    final = json.loads((run_dir / "eval_final.json").read_text())  # the best is from this evaluation or an earlier one
    assert 0 < result["checkpoint_env_steps"] <= final["env_steps"] and result["checkpoint_updates"] >= 0
    for key in ("return_mean", "return_std", "sub1_mean", "sub1_std", "sub2_mean", "sub2_std"):
        assert np.isfinite(result[key]), key
    assert "sub3_mean" not in result  # K = 2
    returns = np.asarray(result["returns"])
    assert returns.shape == (5,)
    assert result["return_mean"] == pytest.approx(returns.mean(), abs=1e-9)
    assert result["return_std"] == pytest.approx(returns.std(), abs=1e-9)
    assert result["return_mean"] == pytest.approx(result["sub1_mean"] + result["sub2_mean"], abs=1e-6)


@pytest.mark.slow
def test_cli_eval_with_sampled_actions_keeps_the_mode_file(cli_run, capsys):
    run_dir, code = cli_run
    assert code == 0
    assert main(["eval", str(run_dir), "--episodes", "4", "--seed", "3"]) == 0
    mode = json.loads((run_dir / "eval_best.json").read_text())
    assert main(["eval", str(run_dir), "--episodes", "4", "--seed", "3", "--sample-actions"]) == 0
    sampled = json.loads((run_dir / "eval_best_sampled.json").read_text())
    assert mode["actions"] == "mode" and sampled["actions"] == "sampled"
    assert json.loads((run_dir / "eval_best.json").read_text()) == mode  # not overwritten
    assert sampled["task_set_hash"] == mode["task_set_hash"]  # the same tasks, other actions
    assert sampled["returns"] != mode["returns"]


def _capture_resumed_steps(monkeypatch):
    """Replaces RunLoop.train so that a resume only reports the step budget it would train to."""
    from mamba_rl.runs.loop import RunLoop

    seen = []

    def fake_train(self):
        seen.append((self.config.steps, self.env_steps))
        return [{"episodes": 0, "return_mean": 0.0, "return_std": 0.0}]

    monkeypatch.setattr(RunLoop, "train", fake_train)
    return seen


@pytest.mark.slow
def test_cli_resume_with_steps_extends_the_budget(cli_run, monkeypatch):
    run_dir, _ = cli_run
    seen = _capture_resumed_steps(monkeypatch)
    assert main(["train", "--logdir", str(run_dir), "--resume", "--steps", "400", "--no-progress"]) == 0
    steps, env_steps = seen[0]
    assert steps == 400 and env_steps >= 300


@pytest.mark.slow
def test_cli_resume_without_steps_keeps_the_saved_budget(cli_run, monkeypatch):
    run_dir, _ = cli_run
    saved_steps = json.loads((run_dir / "config.json").read_text())["steps"]  # an earlier resume may extend it
    seen = _capture_resumed_steps(monkeypatch)
    assert main(["train", "--logdir", str(run_dir), "--resume", "--no-progress"]) == 0
    assert len(seen) == 1 and seen[0][1] >= 300  # the resume itself worked
    assert seen[0][0] == saved_steps >= 300


@pytest.mark.slow
def test_cli_train_into_existing_run_dir_is_refused(cli_run, capsys):
    run_dir, _ = cli_run
    capsys.readouterr()
    code = main(["train", "--steps", "300", "--logdir", str(run_dir), "--no-progress"] + set_args(TINY_SETTINGS))
    assert code == 2
    assert "already holds a run" in capsys.readouterr().err


# ----------------------------------------------------------------------------- bad input

def test_unknown_env_id_exits_2_listing_known_ids(tmp_path, capsys):
    code = main(["train", "--env", "NoSuchEnv-v9", "--logdir", str(tmp_path / "run"), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "NoSuchEnv-v9" in err and "PRN" in err and "mamba_rl/PRN-v0" in err
    assert "Traceback" not in err


def test_unknown_preset_exits_2_naming_it(tmp_path, capsys):
    code = main(["train", "--preset", "mambo", "--logdir", str(tmp_path / "run"), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "mambo" in err and "dreamer-tune" in err
    assert not (tmp_path / "run").exists()


def test_unknown_set_field_exits_2_naming_it(tmp_path, capsys):
    code = main(["train", "--set", "stepz=3", "--logdir", str(tmp_path / "run"), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "stepz" in err and "steps" in err


def test_invalid_set_value_exits_2_naming_the_field(tmp_path, capsys):
    code = main(["train", "--set", "discount=1.5", "--logdir", str(tmp_path / "run"), "--no-progress"])
    assert code == 2
    assert "discount" in capsys.readouterr().err


def test_eval_on_a_directory_without_a_run(tmp_path, capsys):
    code = main(["eval", str(tmp_path), "--episodes", "2"])
    assert code == 2
    err = capsys.readouterr().err
    assert "not a mamba-rl run directory" in err and str(tmp_path) in err
    assert "Traceback" not in err


def test_bad_steps_value_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["train", "--steps", "lots", "--logdir", "x"])
    assert info.value.code == 2
    assert "expected an integer" in capsys.readouterr().err


def test_eval_on_a_sweep_directory_names_its_runs_and_the_sweep_command(tmp_path, capsys):
    for preset in ("mamba", "rl2"):
        run = tmp_path / "sweep" / "PRN" / preset / "seed_0"
        run.mkdir(parents=True)
        (run / "config.json").write_text("{}")
    (tmp_path / "sweep" / "sweep_plan.json").write_text("{}")
    assert main(["eval", str(tmp_path / "sweep" / "PRN" / "rl2")]) == 2
    err = capsys.readouterr().err
    assert "holds 1 run (seed_0/)" in err and f"evaluate-sweep {tmp_path / 'sweep'}`" in err
    assert main(["eval", str(tmp_path / "sweep")]) == 2
    assert "holds 2 runs (PRN/mamba/seed_0/, PRN/rl2/seed_0/)" in capsys.readouterr().err
