"""Property-based tests of the command line and the config parser: any input either works or is refused with one
line that says what was wrong (exit status 2), never a traceback; every valid config round-trips through
config.json. No training runs here: `train` is replaced by a stand-in that checks the config it is given."""

from __future__ import annotations

import contextlib
import importlib
import io
import json
from pathlib import Path
from unittest import mock

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mamba_rl.cli import main
from mamba_rl.config import FIELDS, PRESETS, Config, ConfigError, config_from_dict, load_config_file, make_config, \
    parse_overrides, validate

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# argv tokens as a shell passes them: printable, no newline (a message quotes what it was given)
TOKEN = st.text(st.characters(blacklist_categories=("Cc", "Cs")), max_size=12)
NUMBER_TEXT = st.one_of(st.integers(-10**6, 10**25).map(str), st.floats().map(str),
                        st.sampled_from(["1e5", "1e400", "-1e3", "1.5e0", "nan", "inf", "0x10", "", " 7 "]))
FIELD = st.sampled_from(sorted(FIELDS) + ["env_kwargs.sub_episode_length", "env_kwargs.goal_radius", "env_kwargs.",
                                          "nope", "Steps", "baseline.lr", ""])
VALUE = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(), TOKEN,
                  st.lists(st.integers(), max_size=3), st.dictionaries(TOKEN, st.integers(-5, 5), max_size=3))


def one_line(message: str) -> bool:
    return bool(message.strip()) and "\n" not in message.strip()


def refused_in_one_line(call):
    """call() -> its result, or None when it raised ConfigError with a one-line message."""
    try:
        return call()
    except ConfigError as error:
        assert one_line(str(error)), str(error)
        return None


# ----------------------------------------------------------------------------- the config parser

@FUZZ
@given(pairs=st.lists(st.one_of(TOKEN, st.builds("{}={}".format, FIELD, st.one_of(TOKEN, NUMBER_TEXT))), max_size=4))
def test_parse_overrides_parses_or_refuses_in_one_line(pairs):
    parsed = refused_in_one_line(lambda: parse_overrides(pairs))
    if parsed is not None:
        assert set(parsed) <= set(FIELDS)
        for name in ("env_kwargs", "baseline"):
            assert isinstance(parsed.get(name, {}), dict)


@FUZZ
@given(preset=st.one_of(st.sampled_from(sorted(PRESETS)), TOKEN, VALUE),
       env_id=st.one_of(st.sampled_from(["PRN", "Rooms-3", "mamba_rl/EscapeRoom-v0", "my_module:Env-v0"]), VALUE),
       overrides=st.dictionaries(FIELD, VALUE, max_size=4))
def test_make_config_builds_a_config_that_round_trips_or_refuses_in_one_line(preset, env_id, overrides):
    config = refused_in_one_line(lambda: make_config(preset, env_id, overrides))
    if config is not None:
        saved = json.loads(json.dumps(config.to_dict(), indent=2))  # as config.json holds it
        assert config_from_dict(saved) == config


@FUZZ
@given(values=st.one_of(st.dictionaries(FIELD, VALUE, max_size=4), VALUE))
def test_config_from_dict_rebuilds_or_refuses_in_one_line(values):
    config = refused_in_one_line(lambda: config_from_dict(values))
    if config is not None:
        validate(config)
        assert config_from_dict(json.loads(json.dumps(config.to_dict()))) == config


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    """Config files and directories of every kind the fuzzed command lines point at."""
    root = tmp_path_factory.mktemp("fuzz")
    (root / "good.yaml").write_text("deter: 64\nsteps: 2e4\nenv_kwargs:\n  sub_episode_length: 30\n")
    (root / "bad.json").write_text("{deter: 64")
    (root / "list.yaml").write_text("- 1\n- 2\n")
    (root / "kwargs.yaml").write_text("env_kwargs: 5\n")
    (root / "keys.yaml").write_text("env_kwargs: {1: 2}\n")
    (root / "odd.yaml").write_text("env_id: 5\npreset: [1]\n")
    (root / "notes.txt").write_text("deter=64\n")
    (root / "a_file").write_text("")
    run = root / "saved_run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(make_config("mamba-tiny", "PRN").to_dict()))
    return root


CONFIG_FILES = st.sampled_from(["good.yaml", "bad.json", "list.yaml", "kwargs.yaml", "keys.yaml", "odd.yaml",
                                "notes.txt", "missing.yaml", "saved_run/config.json"])
LOGDIRS = st.sampled_from(["new_run"] * 3 + ["a_file", "a_file/run", "saved_run", "saved_run/config.json"])


@FUZZ
@given(data=st.data())
def test_train_command_lines_run_or_are_refused_in_one_line(files, data):
    options = data.draw(st.lists(st.one_of(
        st.tuples(st.just("--env"), st.one_of(st.sampled_from(["PRN", "Rooms-3", "mamba_rl/PRN-v0"]), TOKEN)),
        st.tuples(st.just("--preset"), st.one_of(st.sampled_from(sorted(PRESETS)), TOKEN)),
        st.tuples(st.sampled_from(["--steps", "--seed"]), st.one_of(st.integers(0, 10**6).map(str), NUMBER_TEXT)),
        st.tuples(st.just("--seeds"), st.one_of(st.sampled_from(["0,1", "1,1", "-1,2", "0,", ","]), TOKEN)),
        st.tuples(st.just("--set"), st.builds("{}={}".format, FIELD, st.one_of(TOKEN, NUMBER_TEXT))),
        st.tuples(st.just("--set"), st.sampled_from(["deter=64", "discount=0.9", "sampling=chunks", "tensorboard=no",
                                                     "env_kwargs.goal_radius=0.3", "steps=2e4", "env_kwargs={}"])),
        st.tuples(st.just("--config"), CONFIG_FILES.map(lambda name: str(files / name))),
        st.tuples(st.sampled_from(["--resume", "--no-progress"])),
        st.tuples(TOKEN)), max_size=5))
    argv = ["train"] + [token for option in options for token in option]
    if data.draw(st.sampled_from([True, True, True, False])):
        argv += ["--logdir", str(files / data.draw(LOGDIRS))]
    code, out, err, trained = run_cli(argv)
    assert "Traceback" not in err
    if code == 0:
        assert trained, "a valid command line trains"
        for config in trained:
            if isinstance(config, Config):
                validate(config)
    else:
        assert code == 2 and not trained, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 or is_resume_diff(lines), err


@FUZZ
@given(data=st.data())
def test_other_command_lines_are_refused_in_one_line(files, data):
    """eval on no run, envs with options that need --show, plot of nothing, and unknown commands or options."""
    eval_options = st.lists(st.one_of(
        st.tuples(st.sampled_from(["--episodes", "--seed"]), NUMBER_TEXT),
        st.tuples(st.just("--checkpoint"), st.sampled_from(["best", "latest", "worst", ""])),
        st.tuples(st.sampled_from(["--output", "--out"]), st.sampled_from(["x.json", "no_dir/x.json", "a_file"]).map(
            lambda name: str(files / name))),
        st.tuples(st.just("--show"))), max_size=4)
    argv = data.draw(st.one_of(
        st.builds(lambda where, options: ["eval", str(files / where)] + [t for o in options for t in o],
                  st.sampled_from(["nowhere", "a_file", "saved_run/config.json", ""]), eval_options),
        st.builds(lambda option, value: ["envs", option, value], st.sampled_from(["--seed", "--output", "--out"]),
                  st.one_of(NUMBER_TEXT, TOKEN)),
        st.builds(lambda where: ["plot", str(files / where)], st.sampled_from(["nowhere", "a_file", "saved_run"])),
        st.lists(TOKEN, min_size=1, max_size=3)))
    code, out, err, trained = run_cli(argv)
    assert code != 0 and not trained, (argv, out)
    assert "Traceback" not in err and one_line(err), err


def is_resume_diff(lines: list[str]) -> bool:
    """`--resume` with flags that differ from the saved config: a header, then one indented line per field."""
    return lines[0].startswith("error: --resume: ") and all(line.startswith("  ") for line in lines[1:])


def run_cli(argv: list[str]) -> tuple[int, str, str, list]:
    """main(argv) with `train` and `train_seeds` replaced: (exit status, stdout, stderr, the configs trained)."""
    trained = []

    def fake_train(config, run_dir, resume=False, progress=True):
        trained.append(config)
        return {"episodes": 1, "return_mean": 0.0, "return_std": 0.0}

    def fake_train_seeds(config, seeds, logdir, resume=False, progress=True):
        return [fake_train(config, logdir, resume) for _ in seeds]

    out, err = io.StringIO(), io.StringIO()
    with mock.patch.object(importlib.import_module("mamba_rl.runs.loop"), "train", fake_train), \
            mock.patch.object(importlib.import_module("mamba_rl.runs.loop"), "train_seeds", fake_train_seeds), \
            contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as stop:  # argparse: --help exits 0, bad usage 2
            code = stop.code
    return code, out.getvalue(), err.getvalue(), trained


def test_load_config_file_reads_every_kind_of_file_or_refuses_in_one_line(files):
    assert load_config_file(files / "good.yaml") == {"deter": 64, "steps": 20_000,
                                                     "env_kwargs": {"sub_episode_length": 30}}
    for name in ("bad.json", "list.yaml", "notes.txt", "missing.yaml"):
        assert refused_in_one_line(lambda: load_config_file(files / name)) is None, name
    for name in ("kwargs.yaml", "keys.yaml", "odd.yaml"):  # read, then refused when the config is built
        overrides = load_config_file(files / name)
        assert refused_in_one_line(lambda: make_config(overrides.pop("preset", "mamba"),
                                                       overrides.pop("env_id", "PRN"), overrides)) is None, name
