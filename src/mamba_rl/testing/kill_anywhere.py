"""Kill anywhere: SIGKILL a tiny MAMBA training at random moments, resume it each time, check nothing was lost.

    python -m mamba_rl.testing.kill_anywhere --kills 10 --seed 0 --out results/kill_anywhere \\
        [--result benchmarks/results/kill_anywhere.json]

OUT holds the runs, their logs and OUT/result.json; --result is a copy of the result (by default
benchmarks/results/kill_anywhere.json under the current directory, where a source checkout keeps the measured one).
`kill_anywhere(...)` is the same from Python (tests/test_kill_anywhere.py runs a small one).

The run is `mamba-rl train` (the CLI's `main`) in a subprocess, on PRN with tiny networks and frequent
checkpoints, evaluations and replay writes. The subprocess is the CLI started through this module (`_child`), which
wraps a few methods to note, in a small memory-mapped file, the phase the run is in (collection, update,
checkpoint write, replay-file write, evaluation, ...) and its counters; the harness reads it to aim each kill at
a phase (targets cycle through `TARGETS` in a seeded random order; the kill comes after a random number of
entries into it and a random delay) and to record where the kill landed.

After each kill, before resuming: `latest` loads (its state and extras, its metadata's step equal to the saved
step) whatever temporary Orbax directories the kill left; every replay file loads, with the length its name says,
one file per index, a whole meta-episode each. Each resume (`--resume`) must start from that checkpoint's env steps
and updates: the updates since the checkpoint are redone (the work lost is at most the time since it), none
before it. At the end: the run finished; metrics.jsonl reads without a cut line, its training rows every
`log_every` steps and its evaluation rows in strictly increasing steps, no step twice; no temporary directory left;
and, against the same run never killed (`reference`), metrics.jsonl is the same row for row (clock columns aside)
and the replay files are the same bytes: nothing lost, nothing duplicated.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import mmap
import os
import random
import re
import shutil
import signal
import struct
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Callable

SETTINGS = [
    "deter=32", "hidden=16", "stoch=4", "classes=4", "units=16", "encoder_units=32", "encoder_layers=1",
    "imag_starts=8", "wm_indices=8", "batch_size=2", "bins=31", "head_layers=1", "env_kwargs.sub_episode_length=10",
    "env_kwargs.num_sub_episodes=2", "num_envs=2", "prefill_episodes=2", "pretrain_updates=2", "train_ratio=0.2",
    "eval_tasks=4", "eval_every=60", "checkpoint_every=30", "log_every=10", "tensorboard=false",
]
LOG_EVERY = 10
PREFILL_STEPS = 40  # 2 meta-episodes of 20 steps, one per env
CLOCK_KEYS = {"time", "wall_time", "cpu_time", "train/steps_per_second"}
PHASES = ("startup", "resume-load", "collection", "update", "compile", "checkpoint", "replay-write", "evaluation",
          "metrics-write", "final")
TARGETS = ("collection", "update", "checkpoint", "replay-write", "evaluation")
MAX_DELAY_S = {"collection": 0.002, "update": 0.05, "checkpoint": 0.3, "replay-write": 0.0, "evaluation": 0.3}
_BOARD = struct.Struct(f"<iqq{len(PHASES)}i")  # phase, updates, env steps, entries per phase
SESSION_TIMEOUT_S = 600
# The replay's file names, `<index>-<length>.npz`, stated here rather than taken from the replay: the checks do not
# trust the code they check.
EPISODE_FILE = re.compile(r"^(?P<index>\d{8,})-(?P<length>\d+)\.npz$")
DEFAULT_RESULT = Path("benchmarks") / "results" / "kill_anywhere.json"


# ----------------------------------------------------------------------------- the child: the CLI, instrumented

class PhaseBoard:
    """The phase and counters of the run, in a memory-mapped file the harness reads (a store, not a syscall)."""

    def __init__(self, path: str | Path, create: bool = False):
        if create:
            Path(path).write_bytes(bytes(_BOARD.size))
        self._file = open(path, "r+b")
        self._map = mmap.mmap(self._file.fileno(), _BOARD.size)
        self.entries = [0] * len(PHASES)

    def read(self) -> dict[str, Any]:
        phase, updates, env_steps, *entries = _BOARD.unpack(self._map[:_BOARD.size])
        return {"phase": PHASES[phase], "updates": updates, "env_steps": env_steps,
                "entries": dict(zip(PHASES, entries))}

    def write(self, phase: str, updates: int | None = None, env_steps: int | None = None, enter: bool = True):
        current = self.read()
        index = PHASES.index(phase)
        if enter:
            self.entries[index] += 1
        self._map[:_BOARD.size] = _BOARD.pack(
            index, current["updates"] if updates is None else updates,
            current["env_steps"] if env_steps is None else env_steps, *self.entries)

    def close(self) -> None:
        self._map.close()
        self._file.close()


def _instrument(board: PhaseBoard, resumed: bool) -> None:
    # in the child only: the harness itself loads no JAX until its checks
    from mamba_rl import replay
    from mamba_rl.checkpoint import Checkpointer  # likewise
    from mamba_rl.logger import RunLogger  # likewise
    from mamba_rl.runs import dreamer, loop  # likewise

    def wrap(owner, name: str, phase: str | None, nested: bool = True, after: Callable | None = None) -> None:
        """`phase` (None: unchanged) while owner.name runs; `nested`: the phase before it again afterwards."""
        original = getattr(owner, name)

        def wrapped(*args, **kwargs):
            previous = board.read()["phase"]
            if phase is not None:
                board.write(phase)
            try:
                return original(*args, **kwargs)
            finally:
                if nested and phase is not None:
                    board.write(previous, enter=False)
                if after is not None:
                    after(*args)

        setattr(owner, name, wrapped)

    def counters(trainer, *_):
        board.write(board.read()["phase"], trainer.updates, trainer.env_steps, enter=False)

    def started(trainer, *_):
        counters(trainer)
        if resumed:
            print(f"resumed at env step {trainer.env_steps} updates {trainer.updates}", flush=True)

    wrap(loop.RunLoop, "_restore", "resume-load")
    wrap(dreamer.DreamerLearner, "start", "startup", after=started)
    wrap(dreamer.DreamerLearner, "collect", "collection", nested=False, after=counters)
    wrap(dreamer.DreamerLearner, "sample_batch", "update", nested=False)
    wrap(dreamer.DreamerLearner, "record_update", None, after=counters)
    wrap(dreamer, "compile_ahead", "compile", nested=True)
    wrap(dreamer.DreamerLearner, "evaluate", "evaluation", nested=True)
    wrap(loop.RunLoop, "finish", "final", nested=True)
    wrap(Checkpointer, "save", "checkpoint", nested=True)
    wrap(replay, "_write_episode_atomically", "replay-write", nested=True)
    wrap(RunLogger, "log", "metrics-write", nested=True)


def _child(board_path: str, argv: list[str]) -> int:
    board = PhaseBoard(board_path)
    board.write("startup")
    _instrument(board, resumed="--resume" in argv)
    from mamba_rl.cli import main  # the child only: the harness process never runs the CLI itself

    return main(argv)


# ----------------------------------------------------------------------------- checks on the run directory

def train_argv(run_dir: Path, steps: int) -> list[str]:
    return ["train", "--env", "PRN", "--steps", str(steps), "--logdir", str(run_dir), "--no-progress"] + [
        arg for setting in SETTINGS for arg in ("--set", setting)]


def _child_env(out: Path) -> dict[str, str]:
    """One compilation cache for every session (unless one is set): a resume compiles nothing compiled before."""
    env = {"JAX_COMPILATION_CACHE_DIR": str(out / "jax_cache"), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
           "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0", **os.environ}
    env["PYTHONUNBUFFERED"] = "1"
    return env


def temporary_paths(run_dir: Path) -> list[str]:
    """Orbax's half-written checkpoint directories and the replay's half-written files."""
    found = [p for p in (run_dir / "checkpoints").rglob("*") if "tmp" in p.name] if (run_dir / "checkpoints").is_dir() \
        else []
    found += list((run_dir / "replay").glob("*.tmp")) if (run_dir / "replay").is_dir() else []
    return sorted(str(p.relative_to(run_dir)) for p in found)


def has_checkpoint(run_dir: Path) -> bool:
    """A finished `latest` save is on disk, from the names alone (opening an Orbax manager here could interfere
    with the writer's save in progress)."""
    return any(p.name.isdigit() for p in (run_dir / "checkpoints" / "latest").glob("*"))


def check_checkpoint(run_dir: Path) -> dict[str, Any]:
    """`latest` restores (state onto the agent's template, extras, metadata) and its step is the state's."""
    # start-up time: JAX is loaded at the first check, not when the harness (or its child) starts
    from mamba_rl.checkpoint import Checkpointer
    from mamba_rl.dreamer.agent import DreamerAgent  # likewise
    from mamba_rl.run_setup import make_env, read_run_config  # likewise

    config = read_run_config(run_dir)
    env = make_env(config, config.num_envs, config.seed)
    agent = DreamerAgent(config, env.obs_dim, env.action_dim, env.discrete, env.image_shape)
    env.close()
    with Checkpointer(run_dir / "checkpoints") as checkpointer:
        step = checkpointer.latest_step("latest")
        _, meta = checkpointer.restore("latest", agent.init_state())
        extras = checkpointer.restore_extras("latest")
    problems = []
    if meta["env_steps"] != step:
        problems.append(f"latest: metadata env_steps {meta['env_steps']} != saved step {step}")
    if extras is None or "env" not in extras:
        problems.append("latest: no collection state saved with it")
    return {"step": step, "updates": int(meta["updates"]), "replay_next_index": int(meta["replay_next_index"]),
            "problems": problems}


def check_replay(run_dir: Path) -> dict[str, Any]:
    """Every episode file loads whole: one per index, the length its name says, one meta-episode from first to
    last step; and the replay loads as a resumed run loads it."""
    import numpy as np  # start-up time, as in check_checkpoint

    from mamba_rl.replay import MetaEpisodeReplay  # likewise

    problems, indices = [], []
    for path in sorted((run_dir / "replay").iterdir()):
        match = EPISODE_FILE.match(path.name)
        if match is None:
            continue
        indices.append(int(match["index"]))
        try:
            with np.load(path) as contents:
                arrays = {key: contents[key] for key in contents.files}
        except Exception as error:  # noqa: BLE001 - any unreadable file is the finding
            problems.append(f"{path.name}: does not load ({type(error).__name__}: {error})")
            continue
        lengths = {len(array) for array in arrays.values()}
        if lengths != {int(match["length"])}:
            problems.append(f"{path.name}: arrays of lengths {sorted(lengths)}, the name says {match['length']}")
        elif not (arrays["is_first"][0] and arrays["is_last"][-1] and not arrays["is_last"][:-1].any()):
            problems.append(f"{path.name}: not one whole meta-episode")
    if len(set(indices)) != len(indices):
        problems.append(f"an index has two files: {sorted(indices)}")
    if indices and sorted(indices) != list(range(min(indices), max(indices) + 1)):
        problems.append(f"indices not contiguous: {sorted(indices)}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a temporary file from the kill is skipped with a warning
        MetaEpisodeReplay.load(run_dir / "replay")
    return {"files": len(indices), "problems": problems}


def metric_rows(run_dir: Path) -> tuple[list[dict], list[str]]:
    """The rows of metrics.jsonl without the clock columns, and the problems of the file itself."""
    from mamba_rl.logger import read_metrics  # start-up time, as in check_checkpoint

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rows = read_metrics(run_dir)
    problems = [str(w.message) for w in caught]
    return [{k: v for k, v in row.items() if k not in CLOCK_KEYS} for row in rows], problems


def check_metrics(rows: list[dict]) -> list[str]:
    """Training rows every LOG_EVERY steps (2 envs step 2 at a time, so each multiple is hit), evaluation rows in
    strictly increasing steps: a row logged twice or one missing breaks one of them."""
    problems = []
    train_steps = [row["step"] for row in rows if "train/replay_episodes" in row]
    eval_steps = [row["step"] for row in rows if "eval/return_mean" in row]
    gaps = sorted({b - a for a, b in zip(train_steps, train_steps[1:])})
    if gaps and gaps != [LOG_EVERY]:
        problems.append(f"training rows {LOG_EVERY} steps apart expected, found gaps {gaps}")
    if any(b <= a for a, b in zip(eval_steps, eval_steps[1:])):
        problems.append(f"evaluation rows not strictly increasing: {eval_steps}")
    return problems


def replay_digest(run_dir: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((run_dir / "replay").glob("*.npz"))}


# ----------------------------------------------------------------------------- the harness

def _start(run_dir: Path, steps: int, board_path: Path, resume: bool, log_path: Path) -> subprocess.Popen:
    argv = train_argv(run_dir, steps) + (["--resume"] if resume else [])
    with open(log_path, "a") as log:
        log.write(f"\n$ {' '.join(argv)}\n")
        log.flush()
        return subprocess.Popen([sys.executable, "-m", "mamba_rl.testing.kill_anywhere", "_child", str(board_path),
                                 *argv], stdout=log, stderr=subprocess.STDOUT, env=_child_env(log_path.parent))


def _wait_for(process: subprocess.Popen, board: PhaseBoard, run_dir: Path, target: str, entries: int,
              not_before: int, timeout_s: float) -> bool:
    """Poll until the run has entered `target` `entries` more times, counted from env step `not_before` on and once
    a checkpoint exists (one to resume from); False when the run ended or the time ran out first."""
    deadline, start = time.monotonic() + timeout_s, None
    while time.monotonic() < deadline:
        if process.poll() is not None:
            return False
        if start is None and board.read()["env_steps"] >= not_before and has_checkpoint(run_dir):
            start = board.read()["entries"][target]
        if start is not None and board.read()["entries"][target] >= start + entries:
            return True
        time.sleep(0.0002)
    return False


def reference_run(out: Path, steps: int) -> Path:
    """The same run never killed."""
    run_dir = out / "reference"
    shutil.rmtree(run_dir, ignore_errors=True)
    board = out / "reference.board"
    PhaseBoard(board, create=True).close()
    process = _start(run_dir, steps, board, resume=False, log_path=out / "reference.log")
    if process.wait(timeout=SESSION_TIMEOUT_S * 2) != 0:
        raise RuntimeError(f"the reference run failed: see {out / 'reference.log'}")
    return run_dir


def kill_anywhere(out: str | Path, kills: int = 10, seed: int = 0, steps: int = 400, reference: bool = True,
                  report: Callable[[str], None] = print) -> dict[str, Any]:
    """Train into OUT/run, SIGKILLed `kills` times and resumed each time; returns (and writes to OUT/result.json)
    every kill's record, the final checks and `ok`."""
    out = Path(out).absolute()
    out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(seed)
    started = time.monotonic()
    reference_dir = None
    if reference:
        report("the reference run (never killed) ...")
        reference_dir = reference_run(out, steps)
        report(f"  done in {time.monotonic() - started:.0f} s")
    run_dir, board_path, log_path = out / "run", out / "run.board", out / "run.log"
    shutil.rmtree(run_dir, ignore_errors=True)
    log_path.unlink(missing_ok=True)
    targets: list[str] = []
    while len(targets) < kills:
        targets += rng.sample(TARGETS, len(TARGETS))
    # kill k waits for its target from an env step drawn in the k-th of `kills` equal parts of the run from the
    # end of the prefill to 3/4 of it (leaving the last kills time to come)
    first, last = PREFILL_STEPS, max(PREFILL_STEPS, int(0.75 * steps))
    not_before = [int(first + (k + rng.random()) / kills * (last - first)) for k in range(kills)]
    records: list[dict[str, Any]] = []
    resume, exit_code = False, None
    for number, target in enumerate(targets[:kills], start=1):
        board = PhaseBoard(board_path, create=True)
        process = _start(run_dir, steps, board_path, resume, log_path)
        entries, delay = rng.randint(1, 2), rng.uniform(0.0, MAX_DELAY_S[target])
        reached = _wait_for(process, board, run_dir, target, entries, not_before[number - 1], SESSION_TIMEOUT_S)
        if not reached:  # the run ended (or stalled) before the target came round: no kill this time
            process.kill()
            exit_code = process.wait()
            board.close()
            if exit_code == 0:
                report(f"kill {number}: the run finished before reaching {target}")
                break
            raise RuntimeError(f"the run exited {exit_code} before kill {number}: see {log_path}")
        time.sleep(delay)
        at_kill = board.read()
        process.send_signal(signal.SIGKILL)
        process.wait()
        landed = board.read()
        board.close()
        left = temporary_paths(run_dir)
        checkpoint, replay = check_checkpoint(run_dir), check_replay(run_dir)
        record = {"kill": number, "target": target, "not_before": not_before[number - 1], "entries": entries,
                  "delay_s": round(delay, 4), "landed": landed["phase"], "env_steps_at_kill": at_kill["env_steps"],
                  "updates_at_kill": at_kill["updates"], "checkpoint_env_steps": checkpoint["step"],
                  "checkpoint_updates": checkpoint["updates"], "temporary_left": left,
                  "replay_files": replay["files"], "problems": checkpoint["problems"] + replay["problems"]}
        records.append(record)
        report(f"kill {number}: aimed at {target}, landed in {landed['phase']} at env step {at_kill['env_steps']} "
               f"(update {at_kill['updates']}); latest at {checkpoint['step']} (update {checkpoint['updates']}); "
               f"left {left or 'nothing'}")
        resume = True
        record["resume_from"] = (checkpoint["step"], checkpoint["updates"])  # checked against the next session
    if exit_code != 0:  # the last session: run to the end
        board = PhaseBoard(board_path, create=True)
        process = _start(run_dir, steps, board_path, resume, log_path)
        exit_code = process.wait(timeout=SESSION_TIMEOUT_S * 2)
        board.close()
    # each resume started from its checkpoint (the sessions print where they start)
    resumed_from = _resumed_starts(log_path)
    if len(resumed_from) < len(records):
        records[-1]["problems"].append(f"{len(records)} kills but {len(resumed_from)} resumed sessions in {log_path}")
    for record, start in zip(records, resumed_from):
        steps_back, updates_back = record.pop("resume_from")
        record["resumed_env_steps"], record["resumed_updates"] = start
        record["updates_redone"] = record["updates_at_kill"] - start[1]
        if start != (steps_back, updates_back):
            record["problems"].append(f"resumed at {start}, the checkpoint holds {(steps_back, updates_back)}")
    final: dict[str, Any] = {"exit_code": exit_code, "finished": (run_dir / "eval_final.json").exists(),
                             "temporary_left": temporary_paths(run_dir)}
    rows, file_problems = metric_rows(run_dir)
    final["metrics_rows"] = len(rows)
    final_problems = file_problems + check_metrics(rows) + check_replay(run_dir)["problems"]
    if exit_code != 0 or not final["finished"]:
        final_problems.append(f"the run did not finish (exit {exit_code}): see {log_path}")
    if final["temporary_left"]:
        final_problems.append(f"temporary files left at the end: {final['temporary_left']}")
    if reference_dir is not None:
        reference_rows, _ = metric_rows(reference_dir)
        final["metrics_equal_reference"] = rows == reference_rows
        final["replay_equal_reference"] = replay_digest(run_dir) == replay_digest(reference_dir)
        if not final["metrics_equal_reference"]:
            final_problems.append("metrics.jsonl differs from the run never killed")
        if not final["replay_equal_reference"]:
            final_problems.append("the replay files differ from the run never killed")
    final["problems"] = final_problems
    problems = [p for r in records for p in r["problems"]] + final_problems
    result = {"kills": records, "final": final, "steps": steps, "seed": seed, "kills_made": len(records),
              "landed": sorted({r["landed"] for r in records}), "wall_s": round(time.monotonic() - started, 1),
              "ok": not problems, "problems": problems}
    (out / "result.json").write_text(json.dumps(result, indent=2))
    return result


def _resumed_starts(log_path: Path) -> list[tuple[int, int]]:
    """(env steps, updates) each resumed session started from, as its child printed them."""
    starts = []
    for line in log_path.read_text().splitlines():
        if line.startswith("resumed at env step "):
            words = line.split()
            starts.append((int(words[4]), int(words[6])))
    return starts


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_child":
        return _child(argv[1], argv[2:])
    parser = argparse.ArgumentParser(prog="python -m mamba_rl.testing.kill_anywhere",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=400, help="env steps of the run (2 envs, 20-step meta-episodes)")
    parser.add_argument("--no-reference", action="store_true", help="skip the comparison with a run never killed")
    parser.add_argument("--out", type=Path, default=Path("results/kill_anywhere"),
                        help="the runs, their logs and result.json (default results/kill_anywhere)")
    parser.add_argument("--result", type=Path, default=DEFAULT_RESULT,
                        help=f"a copy of result.json (default {DEFAULT_RESULT}, under the current directory)")
    args = parser.parse_args(argv)
    result = kill_anywhere(args.out, args.kills, args.seed, args.steps, reference=not args.no_reference)
    args.result.parent.mkdir(parents=True, exist_ok=True)
    args.result.write_text(json.dumps(result, indent=2))
    print(json.dumps({k: result[k] for k in ("kills_made", "landed", "wall_s", "ok", "problems")}, indent=2))
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
