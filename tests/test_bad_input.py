"""Every kind of bad input listed in docs/bad_input.md gets its one clear line and exit status 2, no traceback; the
table there is rendered from CASES below (`python tests/test_bad_input.py` rewrites it) and checked against it."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shlex
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "bad_input.md"

# (what is wrong, the command line, run in a directory that `prepare` fills)
CASES: list[tuple[str, str]] = [
    ("no command", "mamba-rl"),
    ("an unknown command", "mamba-rl trian"),
    ("an unknown option", "mamba-rl train --stepz 100 --logdir runs/new"),
    ("an option without its value", "mamba-rl train --logdir"),
    ("no --logdir", "mamba-rl train --env PRN"),
    ("--steps not a number", "mamba-rl train --steps lots --logdir runs/new"),
    ("--steps not a whole number", "mamba-rl train --steps 1.5 --logdir runs/new"),
    ("--steps beyond any number", "mamba-rl train --steps 1e400 --logdir runs/new"),
    ("--steps zero", "mamba-rl train --steps 0 --logdir runs/new"),
    ("a budget that ends inside the random prefill", "mamba-rl train --steps 3000 --logdir runs/new"),
    ("a negative seed", "mamba-rl train --seed -1 --logdir runs/new"),
    ("--seed and --seeds together", "mamba-rl train --seed 1 --seeds 0,1 --logdir runs/new"),
    ("a seed twice in --seeds", "mamba-rl train --seeds 0,0 --logdir runs/new"),
    ("an unknown preset", "mamba-rl train --preset mambo --logdir runs/new"),
    ("an unknown environment id", "mamba-rl train --env NoSuchEnv-v9 --logdir runs/new"),
    ("a misspelt environment id", "mamba-rl train --env PNR --logdir runs/new"),
    ("an environment module that is not there", "mamba-rl train --env no_such_module:Env-v0 --logdir runs/new"),
    ("an own env that says no sub-episode length (and has no TimeLimit)",
     "mamba-rl train --env bad_input_env:BadInputNoLengths-v0 --logdir runs/own"),
    ("an own env with a TimeLimit that says no sub-episode count",
     "mamba-rl train --env bad_input_env:BadInputNoCount-v0 --logdir runs/own"),
    ("an argument the environment does not take", "mamba-rl train --set env_kwargs.speed=2 --logdir runs/new"),
    ("an unknown config field", "mamba-rl train --set stepz=100 --logdir runs/new"),
    ("--set without '='", "mamba-rl train --set deter --logdir runs/new"),
    ("a text value for a number field", "mamba-rl train --set batch_size=eight --logdir runs/new"),
    ("a yes/no field given something else", "mamba-rl train --set tensorboard=maybe --logdir runs/new"),
    ("a value out of its range", "mamba-rl train --set discount=1.5 --logdir runs/new"),
    ("a value that is not finite", "mamba-rl train --set model_lr=nan --logdir runs/new"),
    ("a value outside its choices", "mamba-rl train --set sampling=random --logdir runs/new"),
    ("a mapping field set as a whole", "mamba-rl train --set env_kwargs=5 --logdir runs/new"),
    ("--config: no such file", "mamba-rl train --config missing.yaml --logdir runs/new"),
    ("--config: not JSON or YAML", "mamba-rl train --config notes.txt --logdir runs/new"),
    ("--config: broken JSON", "mamba-rl train --config bad.json --logdir runs/new"),
    ("--config: not a mapping of fields", "mamba-rl train --config list.yaml --logdir runs/new"),
    ("--logdir that is a file", "mamba-rl train --logdir a_file"),
    ("--logdir inside a file", "mamba-rl train --logdir a_file/run"),
    ("a run directory in use, without --resume", "mamba-rl train --logdir runs/done"),
    ("--resume of a directory without a run", "mamba-rl train --logdir runs/none --resume"),
    ("--resume with a flag that differs from the saved config",
     "mamba-rl train --preset mamba-tiny --set deter=64 --logdir runs/done --resume"),
    ("--resume with --steps below the steps already done", "mamba-rl train --logdir runs/done --resume --steps 5000"),
    ("--resume of a run whose config.json is damaged", "mamba-rl train --logdir runs/damaged --resume"),
    ("eval of a directory without a run", "mamba-rl eval empty"),
    ("eval --episodes 0", "mamba-rl eval runs/done --episodes 0"),
    ("eval --output into a directory that does not exist", "mamba-rl eval runs/done --output missing/eval.json"),
    ("eval --output that is a directory", "mamba-rl eval runs/done --output empty"),
    ("eval --checkpoint that is not best or latest", "mamba-rl eval runs/done --checkpoint worst"),
    ("eval --out without --show", "mamba-rl eval runs/done --out pictures"),
    ("envs --seed without --show", "mamba-rl envs --seed 3"),
    ("envs --show of an env without a scripted policy", "mamba-rl envs --show NoSuchEnv"),
    ("plot of a directory without metrics", "mamba-rl plot empty"),
    ("an empty --env", "mamba-rl train --env '' --logdir runs/new"),
    ("--env that is only a colon", "mamba-rl train --env : --logdir runs/new"),
    ("--env whose module is not a Python name", "mamba-rl train --env ..x:Y-v0 --logdir runs/new"),
    ("--set steps beside --steps", "mamba-rl train --steps 8000 --set steps=-3 --logdir runs/new"),
    ("--set env_id beside --env", "mamba-rl train --env PRN --set env_id= --logdir runs/new"),
    ("a sub-episode length that is not a whole number",
     "mamba-rl train --set env_kwargs.sub_episode_length=1.5 --logdir runs/new"),
    ("an environment argument of the wrong type", "mamba-rl train --set env_kwargs.goal_radius=abc --logdir runs/new"),
    ("one two-hot bin", "mamba-rl train --set bins=1 --logdir runs/new"),
    ("a replay smaller than one meta-episode", "mamba-rl train --set replay_capacity=100 --logdir runs/new"),
    ("--config nested absurdly deep", "mamba-rl train --config deep.json --logdir runs/new"),
    ("a --logdir name longer than the file system allows", f"mamba-rl train --logdir runs/{'x' * 300}"),
    ("eval --episodes beyond what can be drawn", "mamba-rl eval runs/done --episodes 1e12"),
    ("a saved run that names a module env", "mamba-rl eval runs/module"),
    ("evaluate-sweep of a plan whose run lies outside it", "mamba-rl evaluate-sweep escaping"),
    ("report of a sweep_eval.json of the wrong shape", "mamba-rl report wrong_shape"),
    ("bench --repeats 0", "mamba-rl bench --repeats 0"),
]

OWN_ENV_MODULE = '''
import gymnasium
import numpy as np


class Corridor(gymnasium.Env):
    observation_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gymnasium.spaces.Discrete(2)

    def sample_task(self, rng):
        return 0

    def set_task(self, task):
        pass


gymnasium.register(id="BadInputNoLengths-v0", entry_point=Corridor)
gymnasium.register(id="BadInputNoCount-v0", entry_point=Corridor, max_episode_steps=50)
'''


def prepare(directory: Path) -> None:
    """The files and run directories the cases point at."""
    from mamba_rl.checkpoint import Checkpointer
    from mamba_rl.config import make_config

    (directory / "a_file").write_text("")
    (directory / "empty").mkdir()
    (directory / "notes.txt").write_text("deter=64\n")
    (directory / "bad.json").write_text("{deter: 64")
    (directory / "list.yaml").write_text("- deter\n- 64\n")
    (directory / "bad_input_env.py").write_text(OWN_ENV_MODULE)
    done = directory / "runs" / "done"
    done.mkdir(parents=True)
    config = make_config("mamba-tiny", "PRN", {"steps": 8000, "deter": 32})
    (done / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
    with Checkpointer(done / "checkpoints") as checkpointer:  # only its step is read before these refusals
        checkpointer.save("latest", 6000, {"x": np.zeros(1)}, {"env_steps": 6000})
    (directory / "deep.json").write_text('{"deter": ' + "[" * 100_000 + "]" * 100_000 + "}")
    module_run = directory / "runs" / "module"
    module_run.mkdir()
    (module_run / "config.json").write_text(json.dumps({**config.to_dict(), "env_id": "saved_run_env:Saved-v0"}))
    (directory / "saved_run_env.py").write_text("raise SystemExit('a saved run decided what code runs')\n")
    (directory / "escaping").mkdir()
    (directory / "escaping" / "sweep_plan.json").write_text(json.dumps({"runs": [{"run_dir": "../../runs/done"}]}))
    (directory / "wrong_shape").mkdir()
    (directory / "wrong_shape" / "sweep_eval.json").write_text("[1, 2]")
    (directory / "runs" / "damaged").mkdir()
    (directory / "runs" / "damaged" / "config.json").write_text('{"steps": 8000,')


def run_case(command: str, directory: Path) -> tuple[int, str]:
    """(exit status, stderr) of the command line run in-process in `directory`; its path reads <cwd> there."""
    from mamba_rl.cli import main

    out, err = io.StringIO(), io.StringIO()
    here, path = os.getcwd(), list(sys.path)
    os.chdir(directory)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(shlex.split(command)[1:])
            except SystemExit as stop:
                code = stop.code
    finally:
        os.chdir(here)
        sys.path[:] = path
    return code, err.getvalue().replace(str(directory.resolve()), "<cwd>").replace(str(directory), "<cwd>")


def run_all() -> dict[str, tuple[int, str]]:
    with tempfile.TemporaryDirectory(prefix="bad_input_") as name:
        directory = Path(name)
        prepare(directory)
        return {command: run_case(command, directory) for _, command in CASES}


LONGEST = 300  # characters of a message the table shows


def code_span(text: str) -> str:
    return f"`` {text.replace('|', chr(92) + '|')} ``"


def render(outcomes: dict[str, tuple[int, str]]) -> str:
    rows = []
    for i, (what, command) in enumerate(CASES, 1):
        code, err = outcomes[command]
        lines = err.strip().splitlines()
        shown = [code_span(line if len(line) <= LONGEST else line[:LONGEST]) + (" ..." if len(line) > LONGEST else "")
                 for line in lines]
        rows.append(f"| {i} | {what} | {code_span(command)} | {code} | {'<br>'.join(shown)} |")
    return "\n".join([
        "# Bad input and what it is told",
        "",
        "Each kind of bad input below is refused before any work starts, with the one line shown (exit status 2, no",
        "traceback); a `--resume` whose flags differ from the run's saved config adds one line per differing field.",
        "Messages longer than 300 characters are cut here (`...`); `<cwd>` is the current directory. The commands run",
        "in a directory holding `a_file` (a file), `empty/` (an empty directory), `notes.txt`, `bad.json` (broken",
        "JSON), `list.yaml` (a YAML list), `bad_input_env.py` (registers two Gymnasium envs that say neither their",
        "sub-episode length nor their count, the second with a TimeLimit of 50 steps), `runs/done` (a `mamba-tiny`",
        "PRN run with `deter=32` and a budget of 8,000 steps, checkpointed at 6,000), `runs/damaged` (a run whose",
        "`config.json` is cut short), `runs/module` (a run whose config names `saved_run_env:Saved-v0`, beside a",
        "`saved_run_env.py` that is never imported), `deep.json` (a config nested 100,000 deep), `escaping/` (a sweep",
        "plan whose run is `../../runs/done`) and `wrong_shape/` (a `sweep_eval.json` holding a list). The table is",
        "generated from the cases in `tests/test_bad_input.py`",
        "(`python tests/test_bad_input.py` rewrites it), and the test suite checks that each command still gets",
        "exactly the message shown.",
        "",
        "An interrupted command (Ctrl-C or SIGTERM) exits 130: training first saves its `latest` checkpoint and prints",
        "`interrupted at step N; resume with: <the command line with --resume>`.",
        "",
        "| # | bad input | command | exit | message |",
        "|---|---|---|---|---|",
        *rows,
        "",
    ])


@pytest.fixture(scope="module")
def outcomes() -> dict[str, tuple[int, str]]:
    return run_all()


@pytest.mark.parametrize("what, command", CASES, ids=[what for what, _ in CASES])
def test_each_bad_input_is_refused_in_one_line_with_exit_status_2(outcomes, what, command):
    code, err = outcomes[command]
    lines = err.strip().splitlines()
    assert code == 2 and "Traceback" not in err, err
    assert len(lines) == 1 or (command.endswith("--resume") and lines[0].startswith("error: --resume: ") and
                               all(line.startswith("  ") for line in lines[1:])), err


def test_the_table_in_docs_shows_each_case_with_the_message_it_gets(outcomes):
    assert len(CASES) >= 25 and len({command for _, command in CASES}) == len(CASES)
    assert DOC.read_text() == render(outcomes), "the messages changed: run `python tests/test_bad_input.py`"


if __name__ == "__main__":
    DOC.write_text(render(run_all()))
    print(f"written to {DOC}")
