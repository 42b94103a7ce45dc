"""The command line for a new user: help without JAX, the envs list at 80 columns, the train --help examples, the
values --help-config shows, --config files, envs --show's output directory, own environments from the current
directory, and the refusal of a budget under which no update would run."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mamba_rl.cli import EPILOG_TRAIN, _print_summary, build_parser, main, short_space
from mamba_rl.config import make_config
from test_cli import TINY_SETTINGS, set_args

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


# ----------------------------------------------------------------------------- help without JAX

@pytest.mark.parametrize("argv", [["--help"], ["train", "--help"], ["eval", "--help"], ["plot", "--help"]])
def test_help_does_not_import_jax(argv):
    script = textwrap.dedent(f"""
        import sys
        from mamba_rl.cli import main
        try:
            main({argv!r})
        except SystemExit as stop:
            assert stop.code == 0, stop.code
        loaded = sorted(name for name in ("jax", "jaxlib", "flax", "orbax") if name in sys.modules)
        print("LOADED", loaded)
    """)
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "LOADED []" in result.stdout, result.stdout[-500:]


def test_the_package_names_train_the_function_without_loading_jax():
    result = subprocess.run([sys.executable, "-c", textwrap.dedent("""
        import sys, mamba_rl
        assert "jax" not in sys.modules
        import mamba_rl.runs.loop  # the loop's module, as cli.py imports it
        from mamba_rl import train, Config
        print(callable(train), type(train).__name__, Config.__name__)
    """)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["True", "function", "Config"]


# ----------------------------------------------------------------------------- envs at 80 columns

def test_envs_at_80_columns_keeps_every_id_on_one_line(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    assert main(["envs"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert max(len(line) for line in lines) <= 80
    assert main(["envs", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    for row in rows:
        assert any(row["id"] in line and f"alias {row['alias']}" in line for line in lines), row["id"]
        words = row["description"].split()
        assert all(any(word in line for line in lines) for word in words), row["description"]  # no word cut


def test_short_space_names_dtype_and_shape():
    assert short_space("Box(-inf, inf, (2,), float32)") == "float32[2]"
    assert short_space("Box(0, 255, (64, 64, 3), uint8)") == "uint8[64,64,3]"
    assert short_space("Discrete(5)") == "Discrete(5)"


# ----------------------------------------------------------------------------- train --help examples

def _examples() -> list[list[str]]:
    examples = []
    for line in EPILOG_TRAIN.splitlines()[1:]:
        command = line.split("#")[0].strip()
        if command:
            words = shlex.split(command)
            assert words[:2] == ["mamba-rl", "train"], line
            examples.append(words[1:])
    return examples


def test_every_train_help_example_parses_and_names_a_logdir():
    examples = _examples()
    assert len(examples) >= 6
    parser = build_parser()
    for words in examples:
        args = parser.parse_args(words)
        assert args.help_config or args.logdir, f"{' '.join(words)}: a training example needs --logdir"


def _runnable(words: list[str], root: Path) -> list[str]:
    """An example with its run directories under `root`, a tiny budget and tiny networks (and two of the seeds of
    a --seeds example: its cost grows with each seed, its code path does not)."""
    out, skip = [], False
    for i, word in enumerate(words):
        if skip:
            skip = False
            continue
        if word == "--steps":
            out += ["--steps", "300"]
            skip = True
        elif word == "--seeds":
            out += ["--seeds", ",".join(words[i + 1].split(",")[:2])]
            skip = True
        elif word.startswith("runs/"):
            out.append(str(root / word))
        else:
            out.append(word)
    if "--resume" in out:
        return out
    out += ["--no-progress"] + set_args(TINY_SETTINGS)
    return out if "--steps" in out else out + ["--steps", "300"]


@pytest.mark.slow
def test_train_help_examples_run_as_printed(tmp_path, monkeypatch, capsys):
    """Each example, in order (the resume and --config examples use the run the second one wrote), with a tiny
    budget and networks; the own-environment example with a mymodule.py in the current directory."""
    (tmp_path / "mymodule.py").write_text(_USER_ENV_SOURCE.format(env_name="MyEnv-v0"))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", list(sys.path))
    for words in _examples():
        argv = _runnable(words, tmp_path)
        assert main(argv) == 0, " ".join(argv)
        if "--help-config" not in argv:
            assert "final evaluation" in capsys.readouterr().out, " ".join(argv)
    assert (tmp_path / "runs" / "prn4" / "seed_1" / "eval_final.json").is_file()
    saved = json.loads((tmp_path / "runs" / "prn-seed1" / "config.json").read_text())
    assert saved["seed"] == 1 and saved["deter"] == 32


# ----------------------------------------------------------------------------- --help-config

def _help_config(*argv: str, capsys) -> dict[str, str]:
    assert main(["train", "--help-config", *argv]) == 0
    values = {}
    for line in capsys.readouterr().out.splitlines():
        if line.startswith("  ") and " = " in line and not line.startswith("      "):
            name, _, value = line.strip().partition(" = ")
            values[name] = value.split("   (generic default")[0]
    return values


def test_help_config_shows_the_values_of_the_env_and_preset(capsys):
    assert _help_config("--env", "PRN", capsys=capsys)["imag_horizon"] == "2"  # PRN's, not the generic 10
    assert _help_config(capsys=capsys)["imag_horizon"] == "2"  # --env defaults to PRN
    assert _help_config("--env", "PRN", "--preset", "dreamer-vanilla", capsys=capsys)["imag_horizon"] == "15"
    rooms = _help_config("--env", "Rooms-3", "--set", "batch_size=4", capsys=capsys)
    assert rooms["train_ratio"] == "0.1" and rooms["batch_size"] == "4"


def test_help_config_marks_values_that_differ_from_the_generic_default(capsys):
    assert main(["train", "--help-config", "--env", "PRN"]) == 0
    out = capsys.readouterr().out
    assert "imag_horizon = 2   (generic default 10)" in out
    assert "free_bits = 1.0\n" in out  # unchanged: no note


# ----------------------------------------------------------------------------- --config FILE

def test_config_file_yaml_then_set_on_top(tmp_path, capsys):
    path = tmp_path / "small.yaml"
    path.write_text("env_id: EscapeRoom\ndeter: 64\nsteps: 2e5\nbatch_size: 8\nenv_kwargs:\n  sub_episode_length: 30\n")
    values = _help_config("--config", str(path), "--set", "batch_size=4", capsys=capsys)
    assert values["env_id"] == "'EscapeRoom'" and values["deter"] == "64" and values["steps"] == "200000"
    assert values["batch_size"] == "4"  # --set wins over the file
    assert values["env_kwargs"] == "{'sub_episode_length': 30}"


def test_config_file_accepts_a_runs_own_config_json(tmp_path, capsys):
    saved = make_config("dreamer-tune", "Rooms-3", {"deter": 48, "seed": 5}).to_dict()
    path = tmp_path / "config.json"
    path.write_text(json.dumps(saved))
    values = _help_config("--config", str(path), "--set", "seed=6", capsys=capsys)
    assert values["preset"] == "'dreamer-tune'" and values["env_id"] == "'Rooms-3'"
    assert values["deter"] == "48" and values["seed"] == "6" and values["sampling"] == "'chunks'"


def test_config_file_with_an_unknown_field_is_refused(tmp_path, capsys):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"detr": 64}))
    code = main(["train", "--config", str(path), "--logdir", str(tmp_path / "run")])
    assert code == 2
    err = capsys.readouterr().err
    assert str(path) in err and "'detr'" in err and "deter" in err
    assert not (tmp_path / "run").exists()


# ----------------------------------------------------------------------------- a budget that trains

def test_a_budget_inside_the_prefill_is_refused_with_the_number_to_use(tmp_path, capsys):
    code = main(["train", "--env", "PRN", "--steps", "3000", "--logdir", str(tmp_path / "run"), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "--steps 3,000 ends inside the random prefill" in err and "9,000 steps" in err
    assert "Use --steps 12,000 or more" in err and "mamba-tiny" in err
    assert not (tmp_path / "run").exists()


def test_the_tiny_preset_trains_within_its_default_budget():
    from mamba_rl.runs.dreamer import planned_updates

    config = make_config("mamba-tiny", "PRN")
    assert config.env_kwargs == {"sub_episode_length": 30} and config.steps == 20_000
    updates = planned_updates(config, config.num_envs, 30 * 3, 3)
    assert updates == int(config.train_ratio * 20_000 / 3) >= 1000
    assert make_config("mamba-tiny", "Rooms-3").env_kwargs == {}  # short sub-episodes only where they fit
    assert make_config("mamba-tiny", "PRN", {"env_kwargs": {"goal_radius": 0.3}}).env_kwargs == {
        "sub_episode_length": 30, "goal_radius": 0.3}


# ----------------------------------------------------------------------------- envs --show output directory

def test_envs_show_writes_under_runs_pictures_by_default(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["envs", "--show", "PRN"]) == 0
    assert (tmp_path / "runs" / "pictures" / "PRN_meta_episode.png").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"]  # nothing in the current directory itself
    assert main(["envs", "--show", "PRN", "--out", str(tmp_path / "mine")]) == 0
    assert (tmp_path / "mine" / "PRN_meta_episode.png").is_file()
    assert f"written to {tmp_path / 'mine' / 'PRN_meta_episode.png'}" in capsys.readouterr().out
    assert main(["envs", "--show", "mamba_rl/Rooms3-v0", "--out", str(tmp_path / "ids")]) == 0  # named by alias
    assert main(["envs", "--show", "rooms-3", "--out", str(tmp_path / "ids")]) == 0
    assert sorted(p.name for p in (tmp_path / "ids").iterdir()) == ["Rooms-3_meta_episode.png"]


# ----------------------------------------------------------------------------- eval's title

def test_summary_title_keeps_its_brackets(capsys):
    _print_summary({"return_mean": 1.0, "return_std": 0.5, "sub1_mean": 1.0, "sub1_std": 0.5},
                   "runs/x [best] on 5 held-out tasks")
    assert "[best]" in capsys.readouterr().out


# ----------------------------------------------------------------------------- own environments

_USER_ENV_SOURCE = '''
import gymnasium
from mamba_rl.envs.families.prn.env import PointRobotNavigation
from mamba_rl.envs.core import GymnasiumAdapter


def make(**kwargs):
    return GymnasiumAdapter(PointRobotNavigation(**kwargs))


gymnasium.register(id="{env_name}", entry_point=make)
'''


def _user_module(tmp_path: Path, monkeypatch, name: str, source: str) -> None:
    (tmp_path / f"{name}.py").write_text(source)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])


def test_module_id_imports_from_the_current_directory_once_trusted(tmp_path, monkeypatch):
    from mamba_rl.envs import registry

    _user_module(tmp_path, monkeypatch, "cwd_env_ok", _USER_ENV_SOURCE.format(env_name="CwdEnvOk-v0"))
    with pytest.raises(registry.UntrustedEnvModuleError, match="not named on the command line"):
        registry.make_vector("cwd_env_ok:CwdEnvOk-v0", 2, 0, sub_episode_length=5, num_sub_episodes=2)
    monkeypatch.setattr(registry, "_TRUSTED_MODULES", {"cwd_env_ok"})  # what `--env cwd_env_ok:...` does
    env = registry.make_vector("cwd_env_ok:CwdEnvOk-v0", 2, 0, sub_episode_length=5, num_sub_episodes=2)
    assert env.num_envs == 2 and env.meta_episode_length == 10
    env.close()


def test_an_error_inside_the_users_module_is_shown_with_its_traceback(tmp_path, monkeypatch, capsys):
    _user_module(tmp_path, monkeypatch, "cwd_env_broken", "x = 1\nraise RuntimeError('boom in the user env')\n")
    code = main(["train", "--env", "cwd_env_broken:Broken-v0", "--logdir", str(tmp_path / "run")])
    assert code == 2
    err = capsys.readouterr().err
    assert "RuntimeError: boom in the user env" in err and "cwd_env_broken.py" in err and "line 2" in err
    assert "unknown environment id" not in err


def test_a_missing_dependency_of_the_users_module_is_named(tmp_path, monkeypatch, capsys):
    _user_module(tmp_path, monkeypatch, "cwd_env_needs", "import a_dependency_nobody_installed\n")
    code = main(["train", "--env", "cwd_env_needs:Needs-v0", "--logdir", str(tmp_path / "run")])
    assert code == 2
    err = capsys.readouterr().err
    assert "No module named 'a_dependency_nobody_installed'" in err and "cwd_env_needs.py" in err


def test_a_missing_module_names_the_current_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code = main(["train", "--env", "no_such_module_here:Env-v0", "--logdir", str(tmp_path / "run")])
    assert code == 2
    err = capsys.readouterr().err
    assert "no module named 'no_such_module_here'" in err and str(tmp_path) in err


def test_a_module_that_does_not_register_the_id_says_so(tmp_path, monkeypatch, capsys):
    _user_module(tmp_path, monkeypatch, "cwd_env_silent", "VALUE = 1\n")
    code = main(["train", "--env", "cwd_env_silent:Silent-v0", "--logdir", str(tmp_path / "run")])
    assert code == 2
    assert "did not register 'Silent-v0'" in capsys.readouterr().err


def test_the_resume_command_is_printed_as_the_program_was_started(tmp_path, monkeypatch):
    from mamba_rl.cli import invoked_as

    program = tmp_path / "venv" / "bin" / "mamba-rl"
    program.parent.mkdir(parents=True)
    program.write_text("#!/bin/sh\n")
    program.chmod(0o755)
    monkeypatch.setenv("PATH", "/usr/bin:/bin")  # the venv not activated
    assert invoked_as(str(program)) == str(program)
    monkeypatch.setenv("PATH", f"{program.parent}:/usr/bin:/bin")
    assert invoked_as(str(program)) == "mamba-rl"  # on the PATH: its plain name
    assert invoked_as("/usr/lib/python3/site-packages/pytest") == "mamba-rl"


def test_output_to_a_file_keeps_whole_lines_and_a_closed_pipe_is_no_traceback(tmp_path, monkeypatch):
    from mamba_rl.console import FILE_WIDTH, output_console

    monkeypatch.delenv("COLUMNS", raising=False)
    console = output_console()  # pytest's stdout is not a terminal
    assert console.width == FILE_WIDTH and console.soft_wrap
    line = "latest 1.11 (env step 6,000) " * 6  # ~170 characters: rich would cut it at 80 columns
    with console.capture() as captured:
        console.print(line)
    assert captured.get().rstrip("\n") == line  # one line, not cut
    script = Path(sys.executable).parent / "mamba-rl"
    command = [str(script)] if script.exists() else [sys.executable, "-m", "mamba_rl.cli"]
    done = subprocess.run(" ".join(command + ["envs"]) + " | head -n 1", shell=True, capture_output=True, text=True,
                          timeout=120)
    assert done.stdout.strip() == "mamba-rl environments" and "Traceback" not in done.stderr, done.stderr
