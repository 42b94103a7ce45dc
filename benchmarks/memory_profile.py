"""Resident memory of a short training run, phase by phase: after building the trainer, around the update's
compilation, every 10 updates, around each evaluation and checkpoint, with the peak (VmHWM) so far and the replay's
own arrays (`MetaEpisodeReplay.nbytes`).

    .venv/bin/python benchmarks/memory_profile.py --preset mamba --steps 25000 --out results/memory_prn.json
    .venv/bin/python benchmarks/memory_profile.py --env VisualReacher --steps 6000 --set replay_capacity=3000 \
        --out results/memory_visual_reacher.json

Linux only (reads /proc/self/status). Writes the phases as JSON rows {phase, updates, rss_gb, peak_gb, replay_gb}.
"""

from __future__ import annotations

import argparse
import importlib
import json
import tempfile
from pathlib import Path

from mamba_rl.config import make_config, parse_overrides

dreamer_module = importlib.import_module("mamba_rl.runs.dreamer")
loop_module = importlib.import_module("mamba_rl.runs.loop")
ROWS: list[dict] = []
TRAINER = None  # the run being profiled, for its replay's size


def memory_gb() -> tuple[float, float]:
    status = dict(line.split(":", 1) for line in Path("/proc/self/status").read_text().splitlines() if ":" in line)
    return int(status["VmRSS"].split()[0]) / 1e6, int(status["VmHWM"].split()[0]) / 1e6


def record(phase: str, updates: int) -> None:
    rss, peak = memory_gb()
    replay_gb = TRAINER.learner.replay.nbytes / 1e9 if TRAINER is not None else 0.0
    ROWS.append({"phase": phase, "updates": updates, "rss_gb": round(rss, 3), "peak_gb": round(peak, 3),
                 "replay_gb": round(replay_gb, 4)})
    print(f"{phase:<24} updates {updates:>5}  RSS {rss:.2f} GB  peak {peak:.2f} GB  replay {replay_gb:.3f} GB",
          flush=True)


def instrument() -> None:
    """Wrap the trainer's phases so that each records the memory before and after itself."""
    trainer_class = dreamer_module.DreamerLearner
    for owner, name in ((trainer_class, "evaluate"), (loop_module.RunLoop, "save")):
        method = getattr(owner, name)

        def wrapped(self, *args, _method=method, _name=name, **kwargs):
            record(f"before {_name}", self.updates)
            result = _method(self, *args, **kwargs)
            record(f"after {_name}", self.updates)
            return result

        setattr(owner, name, wrapped)
    compile_ahead = dreamer_module.compile_ahead

    def compiling(fn, args, compiled, display):
        fresh = len(compiled)
        compile_ahead(fn, args, compiled, display)
        if len(compiled) > fresh:
            record("after compiling update", -1)

    dreamer_module.compile_ahead = compiling
    record_update = trainer_class.record_update

    def counting(self, metrics):
        record_update(self, metrics)
        if self.updates % 10 == 1:
            record("update", self.updates)

    trainer_class.record_update = counting


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="PRN")
    parser.add_argument("--preset", default="mamba")
    parser.add_argument("--steps", type=int, default=25_000)
    parser.add_argument("--out", default="results/memory_prn.json")
    parser.add_argument("--set", action="append", default=[], help="config override key=value")
    args = parser.parse_args()
    global TRAINER
    instrument()
    overrides = {"steps": args.steps, "eval_every": 5000, "checkpoint_every": 2500, "log_every": 2500,
                 **parse_overrides(args.set)}
    config = make_config(args.preset, args.env, overrides)
    trainer = TRAINER = loop_module.RunLoop.new(config, Path(tempfile.mkdtemp()) / "run", progress=False)
    record("trainer built", 0)
    try:
        trainer.train()
    finally:
        trainer.close()
    record("end", trainer.updates)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"env_id": args.env, "preset": args.preset, "steps": args.steps,
                               "replay_bytes_per_step": dreamer_module.replay_bytes_per_step(trainer.learner.env),
                               "overrides": overrides,
                               "peak_gb": max(r["peak_gb"] for r in ROWS), "rows": ROWS}, indent=2))
    print(f"peak {max(r['peak_gb'] for r in ROWS):.2f} GB; written to {out}")


if __name__ == "__main__":
    main()
