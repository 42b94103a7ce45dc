"""The paper's own code's training update against mamba-rl's, alternating in one run: `mamba-rl bench --reference-dir`.

The reference side is `update_worker.py`, run under the reference's interpreter (torch, gym 0.23; `.venv-reference`
in the current directory, created on first use, unless one is given) on a patched copy of the checkout, once per
environment, driven over stdin / stdout. Each environment's reference config is its own section of the reference's
configs.yaml at the full world-model horizon (REFERENCE_SETUPS); mamba-rl's side is the same environment under a
preset (default `mamba`, the reference's settings). Rounds alternate (reference k updates, mamba-rl k updates, ...)
so that machine load hits both alike. Writes OUT/vs_reference.json: per environment the medians, every time, and
the ratio reference / mamba-rl.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from mamba_rl.config import make_config
from mamba_rl.reference_code.reference_checkout import child_environment, ensure_interpreter, prepare_reference_copy

WORKER = Path(__file__).resolve().with_name("update_worker.py")
# A pause before each side's turn: the other side's thread pools (OpenMP, XLA's) keep spinning for a while after
# their last op and would otherwise take CPU from the first update timed after them.
SETTLE_S = 1.0

# env id -> (configs.yaml section, the reference's task name, overrides); every one at the full world-model horizon
# (mamba-rl's bench times full-length batches): Rooms' `initial_wm_horizon` is otherwise 50 of 200 at the start of a
# run, and its `num_meta_episodes` is 1 in the reference's config where the project's Rooms-3 has 2 (a documented
# deviation).
REFERENCE_SETUPS = {
    "PRN": ("halfcircle", "halfcircle_prn", {}),
    "Rooms-3": ("rooms", "rooms_3", {"num_meta_episodes": 2, "initial_wm_horizon": 200}),
    "EscapeRoom": ("escaperoom", "escaperoom_barrier", {}),
}

# Applied on top of reference_checkout.PATCHES: (file, original, replacement, reason).
UPDATE_PATCHES = [
    ("envs/wrappers.py", "        self._random = np.random.RandomState()\n\n    def action_space(self):",
     "        self._random = np.random.RandomState()\n\n    @property\n    def action_space(self):",
     "OneHotAction.action_space lacks its @property (NormalizeActions' too, unused here), so that the Rooms "
     "agent cannot be built: `helper_env.action_space` is a bound method without .n or .shape"),
]


class ReferenceWorker:
    """update_worker.py running under the reference's interpreter on its own patched copy, driven line by line."""

    def __init__(self, python: str, reference_dir: Path, env_id: str, threads: int, log: Path):
        section, task, overrides = REFERENCE_SETUPS[env_id]
        self.log = log
        self.process: subprocess.Popen | None = None
        self._copy = tempfile.TemporaryDirectory(prefix="reference_src_")
        try:
            source = prepare_reference_copy(Path(reference_dir).resolve(), Path(self._copy.name) / "src",
                                            UPDATE_PATCHES)
            command = [python, str(WORKER), "--reference-src", str(source), "--section", section, "--task", task,
                       "--threads", str(threads), *[f"--set={key}={value!r}" for key, value in overrides.items()]]
            with log.open("w") as stderr:  # the reference's warnings go to the log, not the terminal
                self.process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                                stderr=stderr, text=True, env=child_environment(source, threads))
            self.info = {**json.loads(self._reply("READY ")),
                         "patches": [reason for *_, reason in UPDATE_PATCHES]}
        except BaseException:
            self.close()
            raise

    def _reply(self, prefix: str) -> str:
        for line in self.process.stdout:
            if line.startswith(prefix):
                return line[len(prefix):]
        tail = "\n".join(self.log.read_text().splitlines()[-25:])
        raise RuntimeError(f"the reference worker exited (code {self.process.wait()}) before printing {prefix!r}; "
                           f"the end of {self.log}:\n{tail}")

    def time_updates(self, count: int) -> list[float]:
        self.process.stdin.write(f"{count}\n")
        self.process.stdin.flush()
        return json.loads(self._reply("TIMES "))

    def close(self) -> None:
        if self.process is not None and self.process.poll() is None:
            try:
                self.process.stdin.write("quit\n")
                self.process.stdin.close()
                self.process.wait(timeout=60)
            except (OSError, subprocess.TimeoutExpired):  # a worker that no longer reads its input
                self.process.kill()
                self.process.wait()
        if self.process is not None:
            self.process.stdout.close()
        self._copy.cleanup()


def compare_with_reference(reference_dir: Path, env_ids: list[str], out: Path, preset: str = "mamba",
                           overrides: dict | None = None, rounds: int = 5, per_round: int = 2, threads: int = 2,
                           reference_python: str | None = None, copy_to: Path | None = None,
                           report: Callable[[str], None] | None = None) -> dict:
    """Time both updates on each of `env_ids`, alternating `per_round` updates of each for `rounds` rounds; write
    the result to OUT/vs_reference.json (and to `copy_to`) and return it. Progress goes to `report` (default: print).
    A ValueError for an environment without a reference setup, an interpreter without the reference's packages or a
    directory that is not a checkout of the paper's code."""
    report = report or (lambda line: print(line, flush=True))
    unknown = [env_id for env_id in env_ids if env_id not in REFERENCE_SETUPS]
    if unknown:
        raise ValueError(f"--env {unknown[0]}: no reference setup; choose from {', '.join(REFERENCE_SETUPS)}")
    # start-up time: JAX is loaded only once a timing starts
    import jax

    from mamba_rl.bench import update_timer  # likewise (it builds agents)

    python = ensure_interpreter(reference_python, Path.cwd() / ".venv-reference")
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for env_id in env_ids:
        report(f"{env_id}: starting the reference worker ({REFERENCE_SETUPS[env_id][0]} config) ...")
        worker = ReferenceWorker(python, reference_dir, env_id, threads, out / f"reference_{env_id}.log")
        try:
            config = make_config(preset, env_id, overrides or {})
            report(f"{env_id}: compiling mamba-rl's update ({preset}) ...")
            ours, ours_info = update_timer(config)
            ours()  # a second call: the first after compilation can still pay for allocation
            times = {"reference": [], "mamba_rl": []}
            for round_index in range(rounds):
                time.sleep(SETTLE_S)
                times["reference"] += worker.time_updates(per_round)
                time.sleep(SETTLE_S)
                for _ in range(per_round):
                    start = time.perf_counter()
                    jax.block_until_ready(ours())
                    times["mamba_rl"].append(time.perf_counter() - start)
                report(f"  round {round_index + 1}/{rounds}: reference {np.median(times['reference'][-per_round:]):.2f}"
                       f" s, mamba-rl {np.median(times['mamba_rl'][-per_round:]):.2f} s per update")
        finally:
            worker.close()
        reference_s, ours_s = float(np.median(times["reference"])), float(np.median(times["mamba_rl"]))
        row = {"env_id": env_id, "preset": preset, "reference_s_median": reference_s, "mamba_rl_s_median": ours_s,
               "ratio": reference_s / ours_s, "reference_s_all": times["reference"],
               "mamba_rl_s_all": times["mamba_rl"], "reference": worker.info, "mamba_rl": ours_info}
        rows.append(row)
        report(f"{env_id}: reference {reference_s:.2f} s, mamba-rl {ours_s:.2f} s per update (median of "
               f"{len(times['mamba_rl'])}): {row['ratio']:.2f}x")
    result = {"description": "seconds per training update, the paper's code (its Dreamer._train) against mamba-rl's "
                             "train_step, alternating in one run", "rounds": rounds, "per_round": per_round,
              "threads": threads, "settle_s": SETTLE_S, "rows": rows,
              "machine": {"platform": platform.platform(), "processor": cpu_name(), "jax": jax.__version__,
                          "cpu_count": os.cpu_count(), "date": time.strftime("%Y-%m-%d %H:%M")}}
    written = [out / "vs_reference.json", *([copy_to] if copy_to is not None else [])]
    for path in written:
        path.write_text(json.dumps(result, indent=2))
    report(f"written to {' and '.join(map(str, written))}")
    return result


def checkout_result_copy() -> Path | None:
    """benchmarks/results/throughput_vs_reference.json of the source checkout this package runs from (an editable
    install), where the measured result is kept; None for an installed package."""
    results = Path(__file__).resolve().parents[3] / "benchmarks" / "results"
    return results / "throughput_vs_reference.json" if results.is_dir() else None


def cpu_name() -> str:
    """The CPU model from /proc/cpuinfo (platform.processor() elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()
