"""Fingerprints of small fixed-seed runs, to show that a change to the run machinery changes no result.

    .venv/bin/python benchmarks/fingerprint_runs.py --out results/fingerprints_before.json   # on the old code
    .venv/bin/python benchmarks/fingerprint_runs.py --out results/fingerprints_after.json    # on the new code
    .venv/bin/python benchmarks/fingerprint_runs.py --compare results/fingerprints_before.json \
        results/fingerprints_after.json

Each case is trained through the command line (`mamba-rl train`, so the script does not depend on where the Python
names live): small networks on PRN under the presets `mamba`, `mamba-fast`, `rl2` and `varibad`, and a two-seed
`--seeds 0,1` run. A fingerprint holds, per run directory, the metrics.jsonl rows with the clock columns left out,
and a digest of every array of the `latest` and `best` checkpoints (state and extras) and of their metadata (the
clocks and the metrics file's byte count, which follows the clock columns' widths, left out). `--compare` prints
the first difference of each case, or that the two agree.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CLOCK_KEYS = {"time", "wall_time", "cpu_time", "train/steps_per_second"}  # wall-clock readings, never equal
METADATA_CLOCKS = {"wall_time", "cpu_time", "metrics_bytes"}
SMALL = ["deter=32", "hidden=16", "stoch=4", "classes=4", "units=16", "encoder_units=32", "encoder_layers=1",
         "imag_starts=8", "wm_indices=8", "batch_size=2", "bins=31", "head_layers=1",
         "env_kwargs.sub_episode_length=10", "env_kwargs.num_sub_episodes=2", "num_envs=2", "prefill_episodes=2",
         "pretrain_updates=2", "train_ratio=0.2", "eval_tasks=4", "eval_every=100", "checkpoint_every=100",
         "log_every=20", "tensorboard=false"]
BASELINE_SMALL = ["env_kwargs.sub_episode_length=10", "env_kwargs.num_sub_episodes=2", "eval_tasks=4",
                  "eval_every=2000", "checkpoint_every=2000", "log_every=500", "tensorboard=false",
                  "baseline.num_tasks=8", "baseline.num_minibatches=2"]
CASES = {
    "mamba": (["--preset", "mamba", "--steps", "300", "--seed", "3"], SMALL),
    "mamba-fast": (["--preset", "mamba-fast", "--steps", "300", "--seed", "3"],
                   [s for s in SMALL if not s.startswith("train_ratio")]),
    "rl2": (["--preset", "rl2", "--steps", "4000", "--seed", "3"], BASELINE_SMALL),
    "varibad": (["--preset", "varibad", "--steps", "4000", "--seed", "3"], BASELINE_SMALL),
    "two_seeds": (["--preset", "mamba", "--steps", "300", "--seeds", "0,1"], SMALL),
}


def digest(value) -> str:
    return hashlib.blake2b(json.dumps(value, sort_keys=True, default=str).encode(), digest_size=12).hexdigest()


def array_digests(tree, prefix: str = "") -> dict[str, str]:
    """{path: digest of dtype, shape and bytes} of every array in a nested dict / list restored without a
    template."""
    out = {}
    if isinstance(tree, dict):
        for key in sorted(tree):
            out.update(array_digests(tree[key], f"{prefix}/{key}"))
    elif isinstance(tree, (list, tuple)):
        for i, item in enumerate(tree):
            out.update(array_digests(item, f"{prefix}/{i}"))
    elif tree is None or not hasattr(tree, "dtype") and not isinstance(tree, (int, float, bool)):
        out[prefix] = repr(tree)  # an empty optimiser state and the like: no bytes to compare
    else:
        array = np.asarray(tree)
        out[prefix] = hashlib.blake2b(f"{array.dtype}{array.shape}".encode() + array.tobytes(),
                                      digest_size=12).hexdigest()
    return out


def checkpoint_fingerprint(directory: Path) -> dict:
    import orbax.checkpoint as ocp

    newest = max((p for p in directory.iterdir() if p.name.isdigit()), key=lambda p: int(p.name))
    handler = ocp.StandardCheckpointer()
    fingerprint = {}  # the save's number (how often it was saved) is not its content
    for item in ("state", "extras"):
        if (newest / item).is_dir():
            fingerprint[item] = array_digests(handler.restore(newest / item))
    record = json.loads((newest / "metadata" / "metadata").read_text())
    metadata = {k: v for k, v in record["metadata"].items() if k not in METADATA_CLOCKS}
    fingerprint["step"] = record["step"]
    fingerprint["metadata"] = digest(metadata)
    fingerprint["metadata_keys"] = sorted(metadata)
    return fingerprint


def run_fingerprint(run_dir: Path) -> dict:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line.strip()]
    rows = [{k: v for k, v in row.items() if k not in CLOCK_KEYS} for row in rows]
    final = json.loads((run_dir / "eval_final.json").read_text())
    return {"rows": rows, "eval_final": final,
            "checkpoints": {name: checkpoint_fingerprint(run_dir / "checkpoints" / name)
                            for name in ("latest", "best") if (run_dir / "checkpoints" / name).is_dir()}}


def fingerprint_case(name: str, workdir: Path) -> dict:
    flags, sets = CASES[name]
    logdir = workdir / name
    command = [str(Path(sys.executable).with_name("mamba-rl")), "train", "--env", "PRN", "--logdir", str(logdir),
               "--no-progress", *flags, *[arg for s in sets for arg in ("--set", s)]]
    start = time.time()
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{name}: {' '.join(command)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    runs = sorted(logdir.glob("seed_*")) if "--seeds" in flags else [logdir]
    print(f"{name}: trained in {time.time() - start:.0f} s", flush=True)
    return {run.name: run_fingerprint(run) for run in runs}


def first_difference(a, b, path: str = "") -> str | None:
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return f"{path}: keys differ ({sorted(set(a) ^ set(b))})"
        for key in a:
            found = first_difference(a[key], b[key], f"{path}/{key}")
            if found:
                return found
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path}: {len(a)} against {len(b)} entries"
        for i, (x, y) in enumerate(zip(a, b)):
            found = first_difference(x, y, f"{path}[{i}]")
            if found:
                return found
        return None
    return None if a == b else f"{path}: {a!r} against {b!r}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", help="fingerprint JSON to write")
    parser.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of: {', '.join(CASES)}")
    parser.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare two fingerprint files")
    args = parser.parse_args()
    if args.compare:
        a, b = (json.loads(Path(p).read_text()) for p in args.compare)
        same = True
        for name in sorted(set(a["cases"]) | set(b["cases"])):
            found = first_difference(a["cases"].get(name), b["cases"].get(name))
            same &= found is None
            print(f"{name}: {'identical' if found is None else 'DIFFERENT ' + found}")
        sys.exit(0 if same else 1)
    if not args.out:
        parser.error("--out FILE (or --compare A B)")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as workdir:
        cases = {name: fingerprint_case(name, Path(workdir)) for name in args.cases.split(",")}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"commit": commit, "cases": cases}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
