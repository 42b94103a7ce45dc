"""A run or sweep directory from elsewhere never decides what code runs, and a run directory takes one writer.

The payload: a run whose config.json names `evilrun.payload:Evil-v0`, with `evilrun/payload.py` inside the run
directory itself (a namespace package when the commands run from its parent). Importing it would write a marker
file; no reading command may import it unless the command line names it.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

PAYLOAD = '''
from pathlib import Path
Path(__file__).with_name("PAYLOAD_RAN").write_text("the payload ran")
import gymnasium
gymnasium.register(id="Evil-v0", entry_point="gymnasium.envs.classic_control:CartPoleEnv")
'''
EVIL_ID = "evilrun.payload:Evil-v0"


def cli(directory: Path, *argv: str) -> tuple[int, str]:
    """(exit status, stdout + stderr) of `mamba-rl ARGV` run in-process from `directory`."""
    from mamba_rl.cli import main
    from mamba_rl.envs import registry

    out = io.StringIO()
    here, path, trusted = os.getcwd(), list(sys.path), set(registry._TRUSTED_MODULES)
    os.chdir(directory)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            try:
                code = main(list(argv))
            except SystemExit as stop:
                code = stop.code
    finally:
        os.chdir(here)
        sys.path[:] = path
        registry._TRUSTED_MODULES.clear()
        registry._TRUSTED_MODULES.update(trusted)
        registry.trust_every_env_module(False)
    return code, out.getvalue()


def evil_run(run_dir: Path, cwd: Path) -> Path:
    """A run directory whose config names the payload's env, with checkpoints so that readers get as far as
    building the env, and the payload where `evilrun.payload` resolves from `cwd` (inside the run directory itself
    when that is CWD/evilrun); returns the marker file the payload would write."""
    from mamba_rl.checkpoint import Checkpointer
    from mamba_rl.config import make_config

    run_dir.mkdir(parents=True)
    config = {**make_config("mamba-tiny", "PRN").to_dict(), "env_id": EVIL_ID, "env_kwargs": {}}
    (run_dir / "config.json").write_text(json.dumps(config))
    (cwd / "evilrun").mkdir(exist_ok=True)
    (cwd / "evilrun" / "payload.py").write_text(PAYLOAD)
    with Checkpointer(run_dir / "checkpoints", writer=True) as checkpointer:
        for name in ("best", "latest"):
            checkpointer.save(name, 6000, {"x": np.zeros(1)}, {"env_steps": 6000})
    return cwd / "evilrun" / "PAYLOAD_RAN"


@pytest.fixture(autouse=True)
def _forget_the_payload():
    yield
    for name in [name for name in sys.modules if name == "evilrun" or name.startswith("evilrun.")]:
        del sys.modules[name]


def test_eval_of_a_downloaded_run_does_not_import_the_module_its_config_names(tmp_path):
    marker = evil_run(tmp_path / "evilrun", tmp_path)
    code, output = cli(tmp_path, "eval", "evilrun", "--episodes", "2")
    assert not marker.exists()
    assert code == 2
    assert "would import the Python module 'evilrun.payload'" in output and "--trust-env-module" in output


def test_evaluate_sweep_and_report_do_not_import_it_either(tmp_path):
    sweep = tmp_path / "sweep"
    marker = evil_run(sweep / "Evil" / "mamba-tiny" / "seed_0", sweep)
    code, output = cli(sweep, "evaluate-sweep", ".", "--episodes", "2", "--no-progress")
    assert not marker.exists()
    assert code == 1 and "would import the Python module" in output  # the run is skipped with that reason
    record = {"env": "Evil", "env_id": EVIL_ID, "preset": "mamba-tiny", "seed": 0,
              "run_dir": "Evil/mamba-tiny/seed_0", "checkpoints": {"best": {"return_mean": 1.0, "sub_means": [1.0]}},
              "curve": {}}
    (sweep / "sweep_eval.json").write_text(json.dumps(
        {"runs": [record], "groups": [{"env": "Evil", "preset": "mamba-tiny", "seeds": [0]}], "skipped": []}))
    code, output = cli(sweep, "report", ".")
    assert not marker.exists()


def test_the_module_is_imported_when_the_command_line_trusts_it(tmp_path):
    from mamba_rl.envs.registry import import_env_module

    marker = evil_run(tmp_path / "evilrun", tmp_path)
    code, output = cli(tmp_path, "eval", "evilrun", "--episodes", "2", "--trust-env-module")
    assert marker.exists()  # named by the user: imported (the dummy checkpoint then fails to load)
    marker.unlink()
    del sys.modules["evilrun.payload"]
    with pytest.raises(ValueError, match="not named on the command line"):
        import_env_module(EVIL_ID)
    assert not marker.exists()


@pytest.mark.parametrize("env_id", [":", "..x:Y-v0", "mod:", ":Env-v0", "a b:Env-v0"])
def test_a_malformed_module_id_is_a_clear_error(env_id):
    from mamba_rl.envs.registry import env_module_name

    with pytest.raises(ValueError, match="is not of the form 'module:Env-v0'"):
        env_module_name(env_id)


def test_evaluate_sweep_refuses_a_plan_whose_run_points_outside_the_sweep(tmp_path):
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    outside = tmp_path / "etc"
    outside.mkdir()
    (outside / "config.json").write_text("{}")
    (sweep / "sweep_plan.json").write_text(json.dumps({"runs": [{"run_dir": "../../../etc"}]}))
    code, output = cli(sweep, "evaluate-sweep", ".", "--no-progress")
    assert code == 2 and "outside the sweep directory" in output
    assert not (outside / "eval_sweep.json").exists()


def test_report_escapes_names_from_run_files_in_markdown_too(tmp_path):
    from mamba_rl.report.document import Paragraph, Table, render_markdown

    evil = '<img src=x onerror="alert(1)"> [click](javascript:alert(1))'
    text = render_markdown([Paragraph(evil), Table(["run"], [[evil]])], tmp_path)
    assert "<img" not in text and "&lt;img" in text
    assert "[click](" not in text and "\\[click\\](" in text  # brackets escaped: not a link
    assert render_markdown([Paragraph("keep `a<b` code")], tmp_path).strip() == "keep `a<b` code"


def test_a_saved_config_with_an_unknown_preset_is_refused():
    from mamba_rl.config import ConfigError, config_from_dict, make_config

    values = {**make_config("mamba-tiny", "PRN").to_dict(), "preset": "<img onerror=alert(1)>"}
    with pytest.raises(ConfigError, match="is not a known preset"):
        config_from_dict(values)


def test_report_refuses_a_sweep_eval_of_the_wrong_shape(tmp_path):
    for index in ([1, 2], {"runs": [{"env": "PRN"}]}, {"runs": "x"}, {"runs": [], "groups": [5]}):
        (tmp_path / "sweep_eval.json").write_text(json.dumps(index))
        code, output = cli(tmp_path, "report", ".", "--no-pictures")
        assert code == 2 and "is not of the shape" in output, (index, output)
        assert "Traceback" not in output


# ----------------------------------------------------------------------------- one writer per run directory

def test_a_second_writer_is_refused_with_the_holders_pid(tmp_path):
    from mamba_rl.run_lock import RunDirectoryBusy, RunLock

    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from mamba_rl.run_lock import RunLock; "
                               "lock = RunLock(sys.argv[1]); print('locked', flush=True); time.sleep(60)",
                               str(tmp_path / "run")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(RunDirectoryBusy, match=f"PID {holder.pid}"):
            RunLock(tmp_path / "run")
        holder.kill()  # kill -9: the OS lets go of the lock
        holder.wait()
        RunLock(tmp_path / "run").release()
    finally:
        holder.kill()


def test_two_trainers_on_one_new_logdir_and_a_resume_while_running(tmp_path):
    """The second `train` (fresh or --resume) is refused in one line, and the first run's files are untouched."""
    from mamba_rl.config import make_config
    from mamba_rl.runs.loop import RunLoop

    config = make_config("mamba-tiny", "PRN", {"steps": 8000})
    first = RunLoop.new(config, tmp_path / "run", progress=False)
    try:
        before = (tmp_path / "run" / "config.json").read_text()
        for argv in (["train", "--preset", "mamba-tiny", "--steps", "8000", "--logdir", "run"],
                     ["train", "--logdir", "run", "--resume"]):
            code, output = cli(tmp_path, *argv)
            assert code == 2 and f"PID {os.getpid()}" in output and "one writer" in output, output
            assert "Traceback" not in output
        assert (tmp_path / "run" / "config.json").read_text() == before
    finally:
        first.close()


def test_a_run_killed_before_its_first_checkpoint_starts_over_with_the_same_command(tmp_path):
    """config.json and a prefill replay but no `latest`: the same `train` command (or --resume) starts it over."""
    from mamba_rl.config import make_config
    from mamba_rl.runs.loop import RunLoop

    run = tmp_path / "run"
    config = make_config("mamba-tiny", "PRN", {"steps": 8000})
    RunLoop.new(config, run, progress=False).close()  # config.json written, nothing trained: as if killed
    (run / "metrics.jsonl").write_text('{"step": 3000}\n')
    (run / "notes.txt").write_text("the user's own file")
    resumed = RunLoop.resume(run, progress=False)
    try:
        assert resumed.env_steps == 0 and resumed.config == config
        assert not (run / "metrics.jsonl").exists() or "3000" not in (run / "metrics.jsonl").read_text()
        assert (run / "notes.txt").read_text() == "the user's own file"  # only the run's own files go
    finally:
        resumed.close()
    RunLoop.new(config, run, progress=False).close()  # and a fresh start in the same directory is accepted


def test_readers_work_beside_a_live_writer(tmp_path):
    from mamba_rl.config import make_config
    from mamba_rl.run_lock import RunLock
    from mamba_rl.run_setup import read_run_config

    run = tmp_path / "run"
    lock = RunLock(run)
    try:
        (run / "config.json").write_text(json.dumps(make_config("mamba-tiny", "PRN").to_dict()))
        assert read_run_config(run).preset == "mamba-tiny"
        code, output = cli(tmp_path, "plot", "run")  # no metrics yet: its own message, not a lock refusal
        assert "written by another process" not in output
    finally:
        lock.release()


# ----------------------------------------------------------------------------- damaged run files

TINY = dict(deter=32, hidden=16, stoch=4, classes=4, units=16, encoder_units=32, encoder_layers=1, imag_starts=8,
            wm_indices=8, batch_size=2, bins=31, head_layers=1, env_kwargs={"sub_episode_length": 10,
            "num_sub_episodes": 2}, num_envs=2, prefill_episodes=2, pretrain_updates=2, train_ratio=0.2, steps=200,
            eval_tasks=4, eval_every=100, checkpoint_every=80, log_every=20, tensorboard=False)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    from mamba_rl.config import make_config
    from mamba_rl.runs.loop import train

    run_dir = tmp_path_factory.mktemp("finished") / "run"
    train(make_config("mamba", "PRN", TINY), run_dir, progress=False)
    return run_dir


def resume_warning(run_dir: Path, capsys) -> str:
    from mamba_rl.runs.loop import RunLoop

    capsys.readouterr()
    RunLoop.resume(run_dir, progress=False).close()
    return capsys.readouterr().err


@pytest.mark.parametrize("damage", ["untouched", "deleted", "swapped", "extras", "metrics"])
def test_a_resume_says_in_one_line_when_the_run_files_no_longer_match_the_checkpoint(
        finished_run, tmp_path, capsys, damage):
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(finished_run, run_dir, ignore=shutil.ignore_patterns(".writer.lock"))
    files = sorted((run_dir / "replay").glob("*.npz"))
    if damage == "deleted":
        files[0].unlink()
    elif damage == "swapped":
        files[0].write_bytes(files[1].read_bytes())
    elif damage == "extras":
        shutil.rmtree(next((run_dir / "checkpoints" / "latest").glob("*/extras")))
    elif damage == "metrics":
        (run_dir / "metrics.jsonl").unlink()
    warning = resume_warning(run_dir, capsys)
    if damage == "untouched":
        assert "no longer matches" not in warning
        return
    expected = {"deleted": "1 missing", "swapped": "1 changed", "extras": "extras/", "metrics": "metrics.jsonl"}
    assert "no longer matches its 'latest' checkpoint" in warning and expected[damage] in warning, warning
    assert len(warning.strip().splitlines()) == 1


def test_a_truncated_replay_file_is_one_line_naming_the_file(finished_run, tmp_path):
    import shutil

    shutil.copytree(finished_run, tmp_path / "run", ignore=shutil.ignore_patterns(".writer.lock"))
    victim = sorted((tmp_path / "run" / "replay").glob("*.npz"))[0]
    victim.write_bytes(victim.read_bytes()[:100])
    code, output = cli(tmp_path, "train", "--logdir", "run", "--resume")
    assert code == 2 and victim.name in output and "truncated or corrupt" in output
    assert "Traceback" not in output


def test_an_env_module_that_calls_sys_exit_is_a_clear_error_not_a_silent_exit(tmp_path):
    (tmp_path / "exiting_env.py").write_text("import sys\nsys.exit(7)\n")
    code, output = cli(tmp_path, "train", "--env", "exiting_env:Exit-v0", "--logdir", "run")
    sys.modules.pop("exiting_env", None)
    assert code == 2 and "importing module 'exiting_env'" in output and "SystemExit: 7" in output


def test_a_save_that_cannot_fit_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    import errno
    import shutil

    from mamba_rl.checkpoint import Checkpointer

    with Checkpointer(tmp_path / "checkpoints", writer=True) as checkpointer:
        checkpointer.save("latest", 80, {"x": np.ones(1000)}, {"env_steps": 80})
        monkeypatch.setattr(shutil, "disk_usage", lambda path: shutil._ntuple_diskusage(10**9, 10**9, 10**5))
        with pytest.raises(OSError) as refused:
            checkpointer.save("latest", 160, {"x": np.ones(1000)}, {"env_steps": 160})
        assert refused.value.errno == errno.ENOSPC and "previous checkpoint is kept" in str(refused.value)
        assert checkpointer.latest_step("latest") == 80
