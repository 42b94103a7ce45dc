#!/usr/bin/env bash
# Accelerator check, ~6 minutes plus $ROOMS3_SECONDS: the agent's numerical tests, the throughput benchmarks and
# the published `mamba` config learning Rooms-3 for as long as $ROOMS3_SECONDS allows (default 240; 0 skips it), on
# whatever JAX's default device is (a CUDA GPU when one is there), results as JSON under $OUT (default
# results/gpu_check).
#
#   On a CUDA machine with network:
#       python3 -m venv .venv-gpu && .venv-gpu/bin/pip install -e ".[test,cuda]"
#       PYTHON=.venv-gpu/bin/python benchmarks/gpu_check.sh
#   On one without network whose python3 already has JAX with CUDA, Flax, Optax, Orbax, rich and matplotlib:
#       put wheels of the missing pure-Python packages in .whl/ (gymnasium, farama-notifications, tensorboardX,
#       hypothesis where absent; docs/profiling.md has the pip download line), then benchmarks/gpu_check.sh
#
# Writes: devices.txt (JAX's devices, nvidia-smi), tests.log, throughput.json / throughput.png (`mamba-rl bench`),
# profile_PRN.json (benchmarks/profile_update.py), rooms3_mamba/ (the Rooms-3 run: metrics.jsonl, eval_final.json),
# summary.json (the headline numbers, with the Rooms-3 run's updates per second and its evaluation curve). Each step
# has its own time limit, so that a hung step costs its limit and not the whole check.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-results/gpu_check}
ROOMS3_SECONDS=${ROOMS3_SECONDS:-240}
PYTHON=${PYTHON:-python3}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 MUJOCO_GL=${MUJOCO_GL:-egl}

if ! "$PYTHON" -c "import mamba_rl" 2>/dev/null; then
    if [ -d .whl ]; then
        "$PYTHON" -m pip install -q --no-index --no-deps --no-compile --target /tmp/mamba_rl_site .whl/*.whl || exit 1
        export PYTHONPATH=/tmp/mamba_rl_site
    fi
    export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
fi

{ "$PYTHON" -c "import jax; print('jax', jax.__version__, jax.devices())"; nvidia-smi -L 2>/dev/null; } \
    | tee "$OUT/devices.txt"

# the pure-function tests of the agent: distributions, RSSM / world model, actor-critic, reference parity
timeout 180 "$PYTHON" -m pytest -q -x -p no:cacheprovider tests/test_dists.py tests/test_world_model.py \
    tests/test_actor_critic.py tests/test_reference_parity.py 2>&1 | tee "$OUT/tests.log"
tests_rc=${PIPESTATUS[0]}

timeout 200 "$PYTHON" -m mamba_rl.cli bench --output "$OUT" --repeats 10 --seeds 1,4 2>&1 | tail -n 20
bench_rc=${PIPESTATUS[0]}

timeout 200 "$PYTHON" benchmarks/profile_update.py --env PRN --preset mamba --rounds 5 \
    --out "$OUT/profile_PRN.json" 2>&1 | tail -n 12
profile_rc=${PIPESTATUS[0]}

# the published config on Rooms-3 (train ratio 0.1: one update per 20 real steps), stopped by max_hours at the next
# safe point; evaluations every 10k steps on 100 tasks so that a few minutes give a curve
rooms_rc=0
if [ "$ROOMS3_SECONDS" -gt 0 ]; then
    rm -rf "$OUT/rooms3_mamba"
    timeout $((ROOMS3_SECONDS + 240)) "$PYTHON" -m mamba_rl.cli train --env Rooms-3 --preset mamba --steps 3e6 \
        --set max_hours=$(awk "BEGIN {print $ROOMS3_SECONDS / 3600}") --set eval_every=10000 \
        --logdir "$OUT/rooms3_mamba" --no-progress 2>&1 | tail -n 8
    rooms_rc=${PIPESTATUS[0]}
fi

"$PYTHON" - "$OUT" "$tests_rc" "$bench_rc" "$profile_rc" "$rooms_rc" <<'EOF'
import json, sys
from pathlib import Path

out, tests_rc, bench_rc, profile_rc, rooms_rc = Path(sys.argv[1]), *map(int, sys.argv[2:])
summary = {"devices": (out / "devices.txt").read_text().strip(), "tests_rc": tests_rc, "bench_rc": bench_rc,
           "profile_rc": profile_rc, "rooms3_rc": rooms_rc}
if (out / "throughput.json").exists():
    bench = json.loads((out / "throughput.json").read_text())
    summary["update_s_median"] = bench["update"]["update_s_median"]
    summary["collect_env_steps_per_s"] = bench["collection"]["collect_env_steps_per_s_median"]
    summary["seeds"] = [{k: row[k] for k in ("seeds", "update_s_median", "per_seed_speedup")}
                        for row in bench.get("seeds", {}).get("rows", [])]
if (out / "profile_PRN.json").exists():
    profile = json.loads((out / "profile_PRN.json").read_text())
    summary["components_s"] = {name: row["median_s"] for name, row in profile["components"].items()}
if (out / "rooms3_mamba" / "metrics.jsonl").exists():
    rows = [json.loads(line) for line in (out / "rooms3_mamba" / "metrics.jsonl").read_text().splitlines() if line]
    trained = [row for row in rows if "train/updates" in row]
    if len(trained) >= 2:  # updates per second from the first logged row to the last (the compilation included)
        first, last = trained[0], trained[-1]
        summary["rooms3_updates_per_s"] = (last["train/updates"] - first["train/updates"]) / max(
            last["time"] - first["time"], 1e-9)
    summary["rooms3_curve"] = [{"env_steps": row["step"], "time_s": row["time"], "return_mean": row["eval/return_mean"]}
                               for row in rows if "eval/return_mean" in row]
(out / "summary.json").write_text(json.dumps(summary, indent=2))
print(json.dumps(summary, indent=2))
EOF
