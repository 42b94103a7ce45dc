"""Trust: bad input, faults and attacks, each run for real on tiny PRN runs, with what it gave.

    .venv/bin/python benchmarks/trust.py [--out benchmarks/results/trust.json] [--only security,faults]

Each case runs `mamba-rl` (in-process through `cli.main`, or as a subprocess where a second process or a kill is
the point) in a fresh directory and is classed by what it gave:
    clear error   exit 2 (3 for a stopped training run), no traceback, one line (a few for a listed resume diff)
    warning       the command went on and said in one line what is no longer exact
    ok            the command did its job (a refusal was not wanted)
    traceback / unclear error / silently wrong / data lost / hole   what the case must never give
and passes when its class is the expected one. The file gets one row per case (group, case, expected, outcome,
exit code, the first line said) and the counts; the target is 0 tracebacks, 0 silent wrongs, 0 data lost, 0 holes.
Groups: `bad input` (every row of docs/bad_input.md, from tests/test_bad_input.py), `security`, `one writer`,
`faults` (damaged files, a disk that fills, kills before the first checkpoint, NaN / inf from the env). The disk-full
case mounts a small tmpfs and needs root; elsewhere it is recorded as skipped. The fast cases are in the test suite
(tests/test_bad_input.py, tests/test_trust.py); this runs them all, the slow ones too (~10 min on 2 cores).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")  # tiny runs: compile fast, as the test suite does
ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
MAMBA_RL = [sys.executable, "-m", "mamba_rl.cli"]
TINY = ["--preset", "mamba-tiny", "--set", "deter=32", "--set", "units=16", "--set", "encoder_units=32",
        "--set", "env_kwargs.sub_episode_length=10", "--set", "env_kwargs.num_sub_episodes=2", "--set", "num_envs=2",
        "--set", "prefill_episodes=2", "--set", "eval_tasks=4", "--set", "eval_every=100", "--set",
        "checkpoint_every=80", "--set", "log_every=20", "--set", "tensorboard=false", "--steps", "200"]
BAD = ("traceback", "unclear error", "silently wrong", "data lost", "hole")


def cli(directory: Path, argv: list[str]) -> tuple[int, str]:
    """(exit status, stdout and stderr) of `mamba-rl ARGV` in-process, from `directory`."""
    from mamba_rl.cli import main
    from mamba_rl.envs import registry

    out, here, path = io.StringIO(), os.getcwd(), list(sys.path)
    modules = set(sys.modules)
    os.chdir(directory)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            try:
                code = main(argv)
            except SystemExit as stop:
                code = stop.code if isinstance(stop.code, int) else 1
            except BaseException as error:  # noqa: BLE001 - a traceback is an outcome here
                import traceback

                out.write("".join(traceback.format_exception(error)))
                code = 1
    finally:
        os.chdir(here)
        sys.path[:] = path
        registry._TRUSTED_MODULES.clear()
        registry.trust_every_env_module(False)
        for name in set(sys.modules) - modules:  # a user module imported by this case is not trusted by the next
            if not name.startswith(("mamba_rl", "jax", "numpy", "orbax", "gymnasium", "rich", "matplotlib")):
                del sys.modules[name]
    return code, out.getvalue()


def subprocess_cli(directory: Path, argv: list[str], timeout: float = 600) -> tuple[int, str]:
    done = subprocess.run(MAMBA_RL + argv, cwd=directory, capture_output=True, text=True, timeout=timeout)
    return done.returncode, done.stdout + done.stderr


def classify(code: int, output: str, codes: tuple[int, ...] = (2,), lines: int = 1) -> str:
    """'clear error' for an expected exit code with a short message and no traceback; else what it was."""
    if "Traceback" in output:
        return "traceback"
    said = [line for line in output.strip().splitlines() if line.startswith(("error", "warning", "mamba-rl"))]
    if code in codes and said and len(said) <= lines:
        return "clear error"
    return "ok" if code == 0 else "unclear error"


def first_line(output: str) -> str:
    lines = [line for line in output.strip().splitlines() if line.strip()]
    marked = [line for line in lines if line.startswith(("error", "warning"))]
    return (marked or lines or [""])[-1 if not marked else 0][:300]


# ----------------------------------------------------------------------------- fixtures

def tiny_run(directory: Path, name: str = "run", steps: int = 200) -> Path:
    """A finished tiny run (checkpoints at 80 and 160, evaluations at 100 and 200); trained once, then copied."""
    cache = RESULTS.parent / ".trust_cache" / f"tiny_{steps}"
    if not (cache / "config.json").exists():
        shutil.rmtree(cache, ignore_errors=True)
        cache.parent.mkdir(parents=True, exist_ok=True)
        code, output = cli(cache.parent, ["train", *TINY[:-1], str(steps), "--logdir", cache.name, "--no-progress"])
        assert code == 0, output
    shutil.copytree(cache, directory / name, ignore=shutil.ignore_patterns(".writer.lock"))
    return directory / name


PAYLOAD = ("from pathlib import Path\nPath(__file__).with_name('PAYLOAD_RAN').write_text('ran')\nimport gymnasium\n"
           "gymnasium.register(id='Evil-v0', entry_point='gymnasium.envs.classic_control:CartPoleEnv')\n")


def evil_run(run_dir: Path, cwd: Path) -> Path:
    from mamba_rl.checkpoint import Checkpointer
    from mamba_rl.config import make_config

    run_dir.mkdir(parents=True)
    config = {**make_config("mamba-tiny", "PRN").to_dict(), "env_id": "evilrun.payload:Evil-v0", "env_kwargs": {}}
    (run_dir / "config.json").write_text(json.dumps(config))
    (cwd / "evilrun").mkdir(exist_ok=True)
    (cwd / "evilrun" / "payload.py").write_text(PAYLOAD)
    with Checkpointer(run_dir / "checkpoints", writer=True) as checkpointer:
        for name in ("best", "latest"):
            checkpointer.save(name, 80, {"x": np.zeros(1)}, {"env_steps": 80})
    return cwd / "evilrun" / "PAYLOAD_RAN"


# ----------------------------------------------------------------------------- security

def security_cases() -> dict[str, tuple[str, Callable[[Path], tuple[str, int, str]]]]:
    def payload_under(command: str):
        def case(d: Path):
            if command == "eval":
                marker = evil_run(d / "evilrun", d)
                code, output = cli(d, ["eval", "evilrun", "--episodes", "2"])
            elif command == "evaluate-sweep":
                marker = evil_run(d / "Evil" / "mamba-tiny" / "seed_0", d)
                code, output = cli(d, ["evaluate-sweep", ".", "--no-progress"])
            else:  # a real evaluated sweep of a tiny run, whose files then name the payload's env
                (d / "PRN" / "mamba-tiny").mkdir(parents=True)
                run = tiny_run(d / "PRN" / "mamba-tiny", "seed_0")
                code, output = cli(d, ["evaluate-sweep", ".", "--episodes", "4", "--no-progress"])
                assert code == 0, output
                marker = evil_run(d / "unused", d)
                text = (d / "sweep_eval.json").read_text().replace('"mamba_rl/PRN-v0"', '"evilrun.payload:Evil-v0"')
                (d / "sweep_eval.json").write_text(text)
                config = json.loads((run / "config.json").read_text())
                (run / "config.json").write_text(json.dumps({**config, "env_id": "evilrun.payload:Evil-v0"}))
                code, output = cli(d, ["report", "."])
                output += (d / "report.md").read_text() if (d / "report.md").exists() else ""
            if marker.exists():
                return "hole", code, "the payload ran"
            refused = "would import the Python module" in output
            return ("ok" if refused else "silently wrong"), code, first_line(output)
        return case

    def plan_outside(d: Path):
        (d / "sweep").mkdir()
        (d / "etc").mkdir()
        (d / "etc" / "config.json").write_text("{}")
        (d / "sweep" / "sweep_plan.json").write_text(json.dumps({"runs": [{"run_dir": "../../../etc"}]}))
        code, output = cli(d / "sweep", ["evaluate-sweep", ".", "--no-progress"])
        if (d / "etc" / "eval_sweep.json").exists():
            return "hole", code, "wrote outside the sweep"
        return classify(code, output), code, first_line(output)

    def markdown_html(d: Path):
        from mamba_rl.report.document import Paragraph, render_markdown

        text = render_markdown([Paragraph('<img src=x onerror="alert(1)"> run')], d)
        return ("hole" if "<img" in text else "ok"), 0, text.strip()[:120]

    def unknown_preset(d: Path):
        tiny_run(d)
        config = json.loads((d / "run" / "config.json").read_text())
        (d / "run" / "config.json").write_text(json.dumps({**config, "preset": "<img src=x onerror=alert(1)>"}))
        code, output = cli(d, ["eval", "run", "--episodes", "2"])
        return classify(code, output), code, first_line(output)

    def trusted_module(d: Path):
        marker = evil_run(d / "evilrun", d)
        cli(d, ["eval", "evilrun", "--episodes", "2", "--trust-env-module"])
        return ("ok" if marker.exists() else "silently wrong"), 0, "imported once trusted"

    return {"eval does not import the module a downloaded run names": ("ok", payload_under("eval")),
            "evaluate-sweep does not import it": ("ok", payload_under("evaluate-sweep")),
            "report does not import it": ("ok", payload_under("report")),
            "evaluate-sweep refuses a plan whose run is ../../../etc": ("clear error", plan_outside),
            "report.md escapes HTML in names": ("ok", markdown_html),
            "a config.json with an unknown preset name": ("clear error", unknown_preset),
            "--trust-env-module lets the named module import": ("ok", trusted_module)}


# ----------------------------------------------------------------------------- one writer

def hold_lock(run_dir: Path) -> subprocess.Popen:
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from mamba_rl.run_lock import RunLock; "
                               "lock = RunLock(sys.argv[1]); print('locked', flush=True); time.sleep(120)",
                               str(run_dir)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    return holder


def writer_cases():
    def two_trainers(d: Path):
        """Two `train` processes on one new --logdir at once: one trains, the other is refused."""
        argv = ["train", *TINY, "--logdir", "run", "--no-progress"]
        first = subprocess.Popen(MAMBA_RL + argv, cwd=d, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        time.sleep(0.3)
        code, output = subprocess_cli(d, argv)
        first_output = first.communicate(timeout=600)[0]
        rows = [line for line in (d / "run" / "metrics.jsonl").read_text().splitlines()]
        keys = [(json.loads(row)["step"], "eval/return_mean" in row) for row in rows]
        if first.returncode != 0 and code != 0:
            return "data lost", code, "neither trained"
        if first.returncode == 0 and code == 0:
            return "silently wrong", code, "both trained into one directory"
        if len(keys) != len(set(keys)):
            return "silently wrong", code, "duplicate metric rows"
        loser = output if first.returncode == 0 else first_output
        return classify(2 if "one writer" in loser else 1, loser), code, first_line(loser)

    def beside_a_live_writer(argv: list[str]):
        def case(d: Path):
            holder = hold_lock(tiny_run(d))
            try:
                code, output = cli(d, argv)
            finally:
                holder.kill()
            return classify(code, output), code, first_line(output)
        return case

    return {"two train processes on one new --logdir": ("clear error", two_trainers),
            "--resume while the run is going": ("clear error", beside_a_live_writer(["train", "--logdir", "run",
                                                                                     "--resume"])),
            "eval beside a live writer": ("ok", beside_a_live_writer(["eval", "run", "--episodes", "4"]))}


# ----------------------------------------------------------------------------- faults

NAN_ENV = '''
import gymnasium
import numpy as np


class Poisoned(gymnasium.Env):
    observation_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
    sub_episode_length, num_sub_episodes = 10, 2

    def __init__(self, poison="obs", after=60):
        self.poison, self.after, self.steps = poison, after, 0

    def sample_task(self, rng):
        return 0

    def set_task(self, task):
        pass

    def reset(self, *, seed=None, options=None):
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.steps += 1
        bad = self.steps > self.after
        obs = np.full(2, np.nan if bad and self.poison == "obs" else 0.0, np.float32)
        reward = np.inf if bad and self.poison == "reward" else 0.0
        return obs, reward, False, False, {}


gymnasium.register(id="Poisoned-v0", entry_point=Poisoned)
'''


def fault_cases():
    def damaged(kind: str):
        def case(d: Path):
            run = tiny_run(d)
            files = sorted((run / "replay").glob("*.npz"))
            if kind == "truncated replay file":
                files[0].write_bytes(files[0].read_bytes()[:100])
            elif kind == "deleted replay file":
                files[0].unlink()
            elif kind == "swapped replay file":
                files[0].write_bytes(files[1].read_bytes())
            elif kind == "deleted extras/":
                shutil.rmtree(next((run / "checkpoints" / "latest").glob("*/extras")))
            elif kind == "deleted metrics.jsonl":
                (run / "metrics.jsonl").unlink()
            elif kind == "damaged latest checkpoint":
                for path in (run / "checkpoints" / "latest").rglob("*"):
                    if path.is_file() and path.stat().st_size > 1000:
                        path.write_bytes(b"\0" * 10)
            code, output = cli(d, ["train", "--logdir", "run", "--resume", "--steps", "240", "--no-progress"])
            if kind == "untouched":
                return ("silently wrong" if "warning" in output else classify(code, output)), code, first_line(output)
            if kind == "damaged latest checkpoint" and "--checkpoint best`" in output and "mamba-rl eval" not in output:
                return "unclear error", code, "tells train to use --checkpoint"
            if code == 0 and "no longer matches" in output and len([l for l in output.splitlines() if
                                                                       l.startswith("warning")]) == 1:
                return "warning", code, first_line(output)
            if code == 0:
                return "silently wrong", code, "resumed without a word"
            return classify(code, output), code, first_line(output)
        return case

    def disk_full(d: Path):
        if os.geteuid() != 0:
            return "skipped", 0, "needs root to mount a tmpfs"
        mount = d / "small"
        mount.mkdir()
        subprocess.run(["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(mount)], check=True)
        try:
            code, output = subprocess_cli(mount, ["train", *TINY, "--logdir", "run", "--no-progress"])
            outcome = classify(code, output)
            if outcome == "clear error" and "no space left" not in output:
                outcome = "unclear error"
            subprocess.run(["mount", "-o", "remount,size=64m", str(mount)], check=True)
            again, later = subprocess_cli(mount, ["train", *TINY, "--logdir", "run", "--resume", "--no-progress"])
            if again != 0:
                return "data lost", again, f"after freeing space: {first_line(later)}"
            return outcome, code, first_line(output)
        finally:
            subprocess.run(["umount", str(mount)], check=False)

    def kill_before_first_checkpoint(d: Path):
        argv = ["train", *TINY, "--logdir", "run", "--no-progress"]
        child = subprocess.Popen(MAMBA_RL + argv, cwd=d, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while not (d / "run" / "config.json").exists() and child.poll() is None:
            time.sleep(0.05)
        time.sleep(1.0)  # compiling: no checkpoint yet
        child.send_signal(signal.SIGKILL)
        child.wait()
        code, output = subprocess_cli(d, argv)  # the same command
        if code != 0:
            return classify(code, output), code, first_line(output)
        return ("ok" if "starting it over" in output else "silently wrong"), code, first_line(output)

    def env_outputs(poison: str, command: str):
        def case(d: Path):
            (d / "poisoned_env.py").write_text(NAN_ENV)
            env = "poisoned_env:Poisoned-v0"
            if command == "train":
                code, output = cli(d, ["train", *TINY, "--env", env, "--set", f"env_kwargs.poison={poison}",
                                       "--logdir", "run", "--no-progress"])
                outcome = classify(code, output, codes=(3,))
                if outcome == "clear error" and "env step" not in output:
                    outcome = "unclear error"
                return outcome, code, first_line(output)
            code, output = cli(d, ["train", *TINY, "--env", env, "--set", "env_kwargs.after=1000000",
                                   "--logdir", "run", "--no-progress"])
            assert code == 0, output
            config = json.loads((d / "run" / "config.json").read_text())
            config["env_kwargs"] = {"poison": poison, "after": 5}
            (d / "run" / "config.json").write_text(json.dumps(config))
            code, output = cli(d, ["eval", "run", "--episodes", "4", "--trust-env-module"])
            outcome = classify(code, output)
            if outcome == "clear error" and "the environment" not in output:
                outcome = "unclear error"
            return outcome, code, first_line(output)
        return case

    def module_exits(d: Path):
        (d / "exiting_env.py").write_text("import sys\nsys.exit(7)\n")
        code, output = cli(d, ["train", "--env", "exiting_env:Exit-v0", "--logdir", "run"])
        outcome = "clear error" if code == 2 and "SystemExit" in output else "unclear error"
        return outcome, code, first_line(output)

    def disk_full_later_save(d: Path):
        """A save refused for space keeps the previous checkpoint (disk usage faked, the save path real)."""
        from unittest import mock

        from mamba_rl.checkpoint import Checkpointer

        with Checkpointer(d / "ckpt", writer=True) as checkpointer:
            checkpointer.save("latest", 80, {"x": np.ones(1000)}, {"env_steps": 80})
            full = shutil._ntuple_diskusage(10**9, 10**9, 0)
            with mock.patch("shutil.disk_usage", return_value=full):
                try:
                    checkpointer.save("latest", 160, {"x": np.ones(1000)}, {"env_steps": 160})
                    return "silently wrong", 0, "saved on a full disk"
                except OSError as error:
                    said, kept = str(error), checkpointer.latest_step("latest")
            return ("clear error" if kept == 80 else "data lost"), 2, said

    cases = {f"--resume with a {kind}": ("clear error" if kind in ("truncated replay file",
                                                                    "damaged latest checkpoint")
                                          else "ok" if kind == "untouched" else "warning", damaged(kind))
             for kind in ("untouched", "truncated replay file", "deleted replay file", "swapped replay file",
                          "deleted extras/", "deleted metrics.jsonl", "damaged latest checkpoint")}
    cases.update({
        "a full disk at the first checkpoint save (tmpfs), then --resume": ("clear error", disk_full),
        "a full disk at a later save keeps the previous checkpoint": ("clear error", disk_full_later_save),
        "SIGKILL before the first checkpoint, then the same command": ("ok", kill_before_first_checkpoint),
        "NaN observation from a Gymnasium env during training": ("clear error", env_outputs("obs", "train")),
        "inf reward from a Gymnasium env during training": ("clear error", env_outputs("reward", "train")),
        "inf reward from the env during eval": ("clear error", env_outputs("reward", "eval")),
        "an env module that calls sys.exit(7)": ("clear error", module_exits),
    })
    return cases


def load_test_file(name: str):
    """tests/NAME.py, loaded by its path (tests/ is not a package); its cases are the bad-input group's."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "tests" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def bad_input_cases():
    test_bad_input = load_test_file("test_bad_input")

    prepared: dict[str, Path] = {}

    def case_for(command: str):
        def case(d: Path):
            if "dir" not in prepared:
                prepared["dir"] = d.parent / "bad_input"
                prepared["dir"].mkdir()
                test_bad_input.prepare(prepared["dir"])
            code, output = test_bad_input.run_case(command, prepared["dir"])
            multi = command.endswith("--resume") and output.startswith("error: --resume: ")
            return classify(code, output, lines=20 if multi else 1), code, first_line(output)
        return case

    return {f"{what}: {command}": ("clear error", case_for(command)) for what, command in test_bad_input.CASES}


GROUPS = {"bad input": bad_input_cases, "security": security_cases, "one writer": writer_cases,
          "faults": fault_cases}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(RESULTS / "trust.json"))
    parser.add_argument("--only", default=",".join(GROUPS), help="comma-separated groups")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="trust_") as root:
        for group in args.only.split(","):
            for name, (expected, run) in GROUPS[group]().items():
                directory = Path(tempfile.mkdtemp(dir=root))
                start = time.perf_counter()
                try:
                    outcome, code, said = run(directory)
                except Exception as error:  # noqa: BLE001 - the harness's own failure is recorded, not hidden
                    outcome, code, said = "harness error", None, f"{type(error).__name__}: {error}"[:300]
                rows.append({"group": group, "case": name, "expected": expected, "outcome": outcome,
                             "exit_code": code, "said": said, "passed": outcome in (expected, "skipped"),
                             "seconds": round(time.perf_counter() - start, 1)})
                print(f"{'ok  ' if rows[-1]['passed'] else 'FAIL'} [{group}] {name}: {outcome} ({code}) {said[:100]}",
                      flush=True)
    shutil.rmtree(RESULTS.parent / ".trust_cache", ignore_errors=True)
    counts = {kind: sum(row["outcome"] == kind for row in rows) for kind in
              sorted({row["outcome"] for row in rows} | set(BAD))}
    summary = {"cases": len(rows), "passed": sum(row["passed"] for row in rows), "outcomes": counts,
               "target_met": all(counts[kind] == 0 for kind in BAD) and all(row["passed"] for row in rows),
               "command": shlex.join([Path(sys.executable).name, *sys.argv]), "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(summary, indent=1))
    print(f"{summary['passed']}/{len(rows)} cases as expected; outcomes {counts}; written to {args.out}")


if __name__ == "__main__":
    main()
