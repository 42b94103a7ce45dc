"""Run the paper's own PyTorch code (github zoharri/mamba) on PRN and record its learning curve on this machine.

    nice -n 10 .venv/bin/python calibration/reference_run.py --reference-dir /path/to/mamba \\
        --out results/reference_prn --steps 1000000 --eval-every 50000

The reference's `halfcircle` config (merged over `defaults`, with the rewrites of `dreamer.py: main`) is run
with its own agent (`dreamer.Dreamer`), world model, environment (`envs/point_robot.py: SparsePointEnv` behind
the wrappers of `dreamer.make_env`) and collector (`tools.simulate`), driven by a loop that mirrors
`dreamer.py: main`: 25 random prefill meta-episodes, then repeatedly 10 meta-episodes collected with the
training policy followed by `update_models(int(train_ratio * steps_taken / num_meta_episodes))`.
The envs run in-process (`parallel.Damy`) instead of in 20 worker processes: the same computation, without a
torch import per worker.

Every `--eval-every` real env steps (and once right after the prefill) the actor's mode is scored on the same
100 held-out tasks as the project's own evaluation (`mamba_rl.evaluate`, `HELD_OUT_SEED`), written once to
OUT/eval_tasks.json. Rows go to OUT/curve.json and to benchmarks/results/reference_prn_curve.json.
"Real env steps" are transitions stored in the replay (prefill included); the reference's own logger counts
every training step twice and is recorded beside them as `reference_logged_steps`.

If OUT/checkpoint.pt exists the run continues from it: agent weights, the three Adam states, the reward
normaliser, the replay (its episode files stay in OUT/train_eps, the order of the in-memory buffer is kept),
the counters, the python / numpy / torch RNGs and the replay sampler's RNG, and the curve so far.

`--diagnose` trains and collects nothing: it loads OUT/checkpoint.pt into the reference agent and writes the read-out
of `experiments/reward_readout/learning_diagnostics.py` (same selection, same keys, plus `source`, `real_env_steps`,
`updates`) to --diagnose-out, computed with the reference's own `preprocess`, encoder, `dynamics.observe` (posterior
sampled), reward head and value head (`.mode()`, the two-hot mean) over each whole meta-episode.

The outer part runs under the project's interpreter (it uses mamba_rl): it writes the evaluation tasks, makes sure
the reference's interpreter exists (`--python`, or `.venv-reference` created in the repository root), writes the
patched copy of the reference (OUT/reference_src; a temporary one for `--diagnose`), then runs this file under that
interpreter with `--driver` and the copy on its PYTHONPATH (`mamba_rl.reference_code.reference_checkout`: the
patches are its PATCHES; the other differences from the reference's own `main` are RUNTIME_CHANGES below). The
driver imports the package's `reference_checkout` by its bare name from that PYTHONPATH: mamba_rl is not installed
under the reference's interpreter.
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import os
import random
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_VENV = REPO_ROOT / ".venv-reference"
CURVE_COPY = REPO_ROOT / "benchmarks" / "results" / "reference_prn_curve.json"
NUM_EVAL_TASKS = 100
GOAL_RADIUS = 0.2  # PRN's goal radius, in the project and in the reference (`goal_radius: 2` / 10)

# What the driver does differently from `python dreamer.py --configs halfcircle` without editing the source.
RUNTIME_CHANGES = [
    "configs.yaml is read with ruamel's YAML(typ='safe'): `yaml.safe_load` is gone from ruamel.yaml >= 0.18",
    "device='cpu' (the config says cuda:0); `compile` stays True as configured (it has no effect: the "
    "modules' `_train` methods bypass the compiled forward)",
    "task='halfcircle_prn' (only the suite before '_' is read); seed: python random, numpy and torch are "
    "seeded with --seed (the reference seeds nothing); the replay sampler keeps the reference's seed 0",
    "envs run in-process (parallel.Damy) instead of parallel.Parallel worker processes",
    "wandb's Logger is replaced by a JSON-lines logger (OUT/reference_log.jsonl) with the same step counting",
    "torch's FutureWarnings about torch.cuda.amp are silenced (the code still calls it, disabled, on CPU)",
    "evaluation: 100 fixed held-out tasks (the project's) instead of 20 tasks sampled once at start, every "
    "--eval-every real steps instead of every 200 collected meta-episodes; no best_model.pt / final test",
]


# ---------------------------------------------------------------------------------------------------------
# outer part (the project's interpreter): evaluation tasks, interpreter, patched copy, the driver started
# ---------------------------------------------------------------------------------------------------------


def write_json_atomic(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def ensure_eval_tasks(out: Path) -> None:
    path = out / "eval_tasks.json"
    if path.exists():
        return
    # the outer part only: the driver, under the reference's interpreter, has no mamba_rl
    from mamba_rl.config import make_config
    from mamba_rl.evaluate import HELD_OUT_SEED  # likewise
    from mamba_rl.run_setup import make_env  # likewise

    env = make_env(make_config("mamba", "PRN"), NUM_EVAL_TASKS, HELD_OUT_SEED)
    tasks = env.sample_tasks(NUM_EVAL_TASKS, HELD_OUT_SEED)
    info = {"source": "mamba_rl.evaluate: make_env(make_config('mamba', 'PRN'), 100, HELD_OUT_SEED)"
                      ".sample_tasks(100, HELD_OUT_SEED)", "goal_radius": GOAL_RADIUS,
            "held_out_seed": int(HELD_OUT_SEED), "sub_episode_length": int(env.sub_episode_length),
            "goals": [[float(g) for g in t.goal] for t in tasks]}
    env.close()
    write_json_atomic(path, info)
    print(f"wrote {len(info['goals'])} held-out tasks to {path}")


def start_driver(args) -> None:
    """Run this file under the reference's interpreter with --driver, the patched copy on its PYTHONPATH: in place
    of this process for a training run (signals reach it directly), as a child beside a temporary copy for
    --diagnose (which may run beside a live run that uses OUT/reference_src)."""
    # the outer part only, as in ensure_eval_tasks
    from mamba_rl.reference_code.reference_checkout import (child_environment, ensure_interpreter,
                                                            prepare_reference_copy)

    python = ensure_interpreter(args.python, DEFAULT_VENV)
    reference_dir, out = Path(args.reference_dir).resolve(), Path(args.out).resolve()
    driver = [python, str(Path(__file__).resolve()), "--driver", *sys.argv[1:]]
    if args.diagnose:
        with tempfile.TemporaryDirectory(prefix="reference_src_") as tmp:
            src = prepare_reference_copy(reference_dir, Path(tmp) / "src")
            sys.exit(subprocess.run([*driver, "--reference-src", str(src)],
                                    env=child_environment(src, args.threads)).returncode)
    out.mkdir(parents=True, exist_ok=True)
    ensure_eval_tasks(out)
    src = prepare_reference_copy(reference_dir, out / "reference_src")
    os.execve(python, [*driver, "--reference-src", str(src)], child_environment(src, args.threads))


# ---------------------------------------------------------------------------------------------------------
# driver: runs under the reference's interpreter
# ---------------------------------------------------------------------------------------------------------


def reaches_as_far(rows: list[dict], saved: Path) -> bool:
    """Whether a curve reaches at least as many real env steps as the one saved at `saved` (a restarted run must not
    overwrite a longer curve of an earlier one; it is copied once it gets as far)."""
    try:
        saved_rows = json.loads(saved.read_text())["rows"]
        saved_steps = max((row["real_env_steps"] for row in saved_rows), default=0)
    except (OSError, ValueError, KeyError, TypeError):
        return True
    return max((row["real_env_steps"] for row in rows), default=0) >= saved_steps


def memory_gb() -> tuple[float, float]:
    """(current, peak) resident memory of this process in GB; the envs run inside it."""
    values = {}
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(("VmRSS:", "VmHWM:")):
                values[line.split(":")[0]] = int(line.split()[1]) / 1e6
    return values.get("VmRSS", float("nan")), values.get("VmHWM", float("nan"))


def load_reference(args):
    """The reference's modules, imported from the patched copy on PYTHONPATH, and the run's config."""
    # the package's helpers, on PYTHONPATH beside the copy: mamba_rl is not installed under this interpreter
    import reference_checkout

    dreamer, parallel, tools = reference_checkout.import_reference()
    config = reference_checkout.build_config(Path(args.reference_src), tools, args, Path(args.out).resolve())
    return reference_checkout, dreamer, parallel, tools, config


def agent_optimizers(agent) -> dict:
    behavior = agent._task_behavior
    return {"model": agent._wm._model_opt, "actor": behavior._actor_opt, "value": behavior._value_opt}


def restore_agent(agent, checkpoint: dict) -> None:
    """Weights, the three Adam states and grad scalers, the reward normaliser and the update counters."""
    agent.load_state_dict(checkpoint["agent"])
    for name, opt in agent_optimizers(agent).items():
        opt._opt.load_state_dict(checkpoint["optimizers"][name])
        opt._scaler.load_state_dict(checkpoint["scalers"][name])
    agent._task_behavior.reward_ema.values = checkpoint["reward_ema_values"]
    agent._task_behavior._updates = checkpoint["behavior_updates"]
    agent._update_count = checkpoint["agent_update_count"]


def run_driver(args) -> None:
    # the driver only: the project's interpreter, which runs the outer part (and the tests), has no torch
    import torch

    warnings.filterwarnings("ignore", category=FutureWarning, message=r".*torch\.cuda\.amp.*")
    torch.set_num_threads(args.threads)
    out = Path(args.out).resolve()
    if args.diagnose:
        run_diagnose(args, out)
        return
    out.mkdir(parents=True, exist_ok=True)
    reference_checkout, dreamer, parallel, tools, config = load_reference(args)
    checkpoint_path = out / "checkpoint.pt"
    resume = checkpoint_path.exists()
    checkpoint = torch.load(checkpoint_path, weights_only=False) if resume else None
    if resume and checkpoint["seed"] != args.seed:
        print(f"note: resuming a run made with --seed {checkpoint['seed']}; --seed {args.seed} is ignored")
        config.seed = checkpoint["seed"]
    if resume and checkpoint["prefill_episodes"] != config.prefill:
        config.prefill = checkpoint["prefill_episodes"]
    config.traindir.mkdir(parents=True, exist_ok=True)
    config.evaldir.mkdir(parents=True, exist_ok=True)

    num_sub, sub_length = config.num_meta_episodes, config.max_episode_length
    eval_info = json.loads((out / "eval_tasks.json").read_text())
    if eval_info["sub_episode_length"] != sub_length or abs(config.goal_radius / 10 - GOAL_RADIUS) > 1e-9:
        sys.exit("the reference's halfcircle config and the project's PRN disagree on the task layout")
    eval_tasks = [{"goal_pos": np.array(goal, dtype=np.float64), "goal_radius": config.goal_radius / 10}
                  for goal in eval_info["goals"]]

    if not resume:
        random.seed(config.seed)
        np.random.seed(config.seed)
        torch.manual_seed(config.seed)
        for stale in config.traindir.glob("*.npz"):  # from a run killed before its first checkpoint
            stale.unlink()
        (out / "reference_log.jsonl").unlink(missing_ok=True)

    logger = reference_checkout.JsonLinesLogger(checkpoint["logger_step"] if resume else 0, config.action_repeat,
                             out / "reference_log.jsonl")
    make = lambda mode: dreamer.make_env(config, mode)  # noqa: E731
    helper_env = make("eval")
    train_envs = [parallel.Damy(make("train")) for _ in range(config.envs)]
    eval_envs = [parallel.Damy(make("eval")) for _ in range(config.envs)]
    state2image = helper_env.state2image if hasattr(helper_env, "state2image") else None
    sample_task = helper_env.sample_task
    acts = helper_env.action_space

    session_start = time.time()
    if resume:
        train_eps = collections.OrderedDict()
        for name in checkpoint["replay_files"]:
            with np.load(config.traindir / name) as episode:
                train_eps[name.rsplit("-", 1)[0]] = {k: episode[k] for k in episode.keys()}
        known = set(checkpoint["saved_files"])
        orphans = [p for p in config.traindir.glob("*.npz") if p.name not in known]
        for path in orphans:  # collected after the last checkpoint: collected again now
            path.unlink()
        counters = checkpoint["counters"]
        curve = checkpoint["curve"]
        print(f"resuming at {counters['real_env_steps']:,} real env steps, {counters['updates']} updates, "
              f"{len(train_eps)} episodes in the replay, {len(curve)} curve rows"
              + (f"; removed {len(orphans)} episode files newer than the checkpoint" if orphans else ""))
    else:
        train_eps = tools.load_episodes(config.traindir, limit=config.dataset_size)
        counters = {"real_env_steps": 0, "updates": 0, "collected_episodes": 0, "elapsed_s": 0.0,
                    "prefill_env_steps": 0}
        curve = []
        random_agent = reference_checkout.random_agent(tools, acts, config.envs)
        print(f"prefill: {config.prefill} random meta-episodes")
        prefill_tasks = [sample_task() for _ in range(config.prefill)]
        # is_eval=True as in dreamer.py: main, which also trims the in-memory replay to its last episode
        _, steps_taken, _ = tools.simulate(
            random_agent, train_envs, prefill_tasks, train_eps, config.traindir, logger, is_eval=True,
            limit=config.dataset_size, state2image=state2image, num_meta_episodes=num_sub)
        logger.step += steps_taken * config.action_repeat
        counters["real_env_steps"] += steps_taken
        counters["prefill_env_steps"] = steps_taken
        print(f"prefill done: {steps_taken} real env steps, {len(train_eps)} episode(s) kept in memory")

    dataset_rng = np.random.RandomState(0)
    agent = reference_checkout.build_agent(dreamer, tools, config, logger, helper_env, train_eps, dataset_rng)
    behavior = agent._task_behavior
    optimizers = agent_optimizers(agent)

    if resume:
        restore_agent(agent, checkpoint)
        random.setstate(checkpoint["rng"]["python"])
        np.random.set_state(checkpoint["rng"]["numpy"])
        torch.set_rng_state(checkpoint["rng"]["torch"])
        dataset_rng.set_state(checkpoint["rng"]["replay_sampler"])
        saved_files = list(checkpoint["saved_files"])
        del checkpoint
    else:
        saved_files = sorted(p.name for p in config.traindir.glob("*.npz"))

    def elapsed() -> float:
        return counters["elapsed_s"] + time.time() - session_start

    def replay_files() -> list[str]:
        names = {p.name.rsplit("-", 1)[0]: p.name for p in config.traindir.glob("*.npz")}
        return [names[key] for key in train_eps]

    def save_checkpoint() -> None:
        nonlocal saved_files
        saved_files = sorted(p.name for p in config.traindir.glob("*.npz"))
        payload = {
            "agent": agent.state_dict(),
            "optimizers": {name: opt._opt.state_dict() for name, opt in optimizers.items()},
            "scalers": {name: opt._scaler.state_dict() for name, opt in optimizers.items()},
            "reward_ema_values": behavior.reward_ema.values,  # a plain attribute, not in the state_dict
            "behavior_updates": behavior._updates,
            "agent_update_count": agent._update_count,
            "rng": {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
                    "replay_sampler": dataset_rng.get_state()},
            "replay_files": replay_files(),
            "saved_files": saved_files,
            "logger_step": logger.step,
            "counters": {**counters, "elapsed_s": elapsed()},
            "curve": curve,
            "seed": config.seed,
            "prefill_episodes": config.prefill,
        }
        tmp = checkpoint_path.with_name(checkpoint_path.name + ".tmp")
        torch.save(payload, tmp)
        os.replace(tmp, checkpoint_path)

    def write_curve() -> None:
        data = {"description": "paper's reference code (zoharri/mamba), PRN `halfcircle` config, held-out return "
                               "on the project's 100 fixed tasks; real env steps include the prefill",
                "reference_dir": str(Path(args.reference_dir).resolve()), "seed": config.seed,
                "threads": args.threads, "prefill_episodes": config.prefill,
                "patches": [reason for *_, reason in reference_checkout.PATCHES], "runtime_changes": RUNTIME_CHANGES,
                "rows": curve}
        write_json_atomic(out / "curve.json", data)
        if not args.no_curve_copy and reaches_as_far(curve, CURVE_COPY):
            write_json_atomic(CURVE_COPY, data)

    eval_policy = functools.partial(agent, training=False)

    def evaluate() -> None:
        started = time.time()
        for old in config.evaldir.glob("*.npz"):
            old.unlink()
        completed, _, score = tools.simulate(
            eval_policy, eval_envs, eval_tasks, eval_eps, config.evaldir, logger, is_eval=True,
            state2image=state2image, num_meta_episodes=num_sub)
        logged = dict(logger.last_written)
        index_of = {id(task): i for i, task in enumerate(eval_tasks)}
        totals = np.zeros(len(eval_tasks))
        subs = np.zeros((len(eval_tasks), num_sub))
        for task, episode in completed:
            rewards = np.array([float(t["reward"]) for t in episode], dtype=np.float64)
            resets = np.flatnonzero([bool(t["meta_episode_reset"]) for t in episode])
            # transition 0 is the reset (reward 0); sub-episode j is transitions j*T+1 .. (j+1)*T
            assert len(rewards) == num_sub * sub_length + 1 and rewards[0] == 0.0, len(rewards)
            assert list(resets) == [sub_length * (j + 1) for j in range(num_sub)], resets
            i = index_of[id(task)]
            totals[i] = rewards.sum()
            subs[i] = rewards[1:].reshape(num_sub, sub_length).sum(1)
        assert len(completed) == len(eval_tasks)
        assert abs(totals.mean() - score) <= 1e-4 * max(1.0, abs(score)), (totals.mean(), score)
        row = {"real_env_steps": counters["real_env_steps"], "updates": counters["updates"],
               "wall_time_s": round(elapsed(), 1), "return_mean": float(totals.mean()),
               "return_std": float(totals.std()), "sub_returns": [float(v) for v in subs.mean(0)],
               "reference_logged_steps": int(logger.step), "reference_score": float(score),
               # the reference's own per-sub-episode split (tools.py: _simulator_helper_eval) is one step early
               "reference_logged_sub_returns": [logged.get(f"eval_return/episode{j}") for j in range(num_sub)],
               "collected_episodes": counters["collected_episodes"], "eval_time_s": round(time.time() - started, 1),
               "peak_rss_gb": round(memory_gb()[1], 2)}
        curve.append(row)
        write_json_atomic(out / "evals" / f"eval_{counters['real_env_steps']:08d}.json",
                          {"row": row, "goals": eval_info["goals"], "returns": totals.tolist(),
                           "sub_returns": subs.tolist()})
        print(f"[eval] {row['real_env_steps']:,} real steps, {row['updates']} updates: return "
              f"{row['return_mean']:.2f} +- {row['return_std']:.2f}, sub-episodes "
              + " / ".join(f"{v:.2f}" for v in row["sub_returns"])
              + f" (reference score {score:.2f}; {row['eval_time_s']:.0f} s)", flush=True)

    eval_eps = collections.OrderedDict()
    if not resume:
        save_checkpoint()  # the prefill is not redone after a kill during the first evaluation
    last_checkpoint_steps = counters["real_env_steps"]
    session_start_steps = counters["real_env_steps"]
    update_seconds: list[float] = []
    last_progress_steps = -1

    while True:
        steps_now = counters["real_env_steps"]
        last_eval = curve[-1]["real_env_steps"] if curve else None
        due = last_eval is None or steps_now >= (last_eval // args.eval_every + 1) * args.eval_every
        if due or (steps_now >= args.steps and last_eval != steps_now):
            evaluate()
            save_checkpoint()
            write_curve()
            last_checkpoint_steps = steps_now
        if steps_now >= args.steps:
            break

        collect_start = time.time()
        train_tasks = [sample_task() for _ in range(config.envs)]
        _, steps_taken, _ = tools.simulate(
            agent, train_envs, train_tasks, train_eps, config.traindir, logger, is_eval=False,
            limit=config.dataset_size, num_meta_episodes=num_sub)
        counters["collected_episodes"] += config.envs
        counters["real_env_steps"] += steps_taken
        logger.step += steps_taken * config.action_repeat
        collect_time = time.time() - collect_start

        num_updates = int(config.train_ratio * steps_taken / config.num_meta_episodes)
        update_start = time.time()
        agent.update_models(num_updates)
        if num_updates:
            update_seconds.append((time.time() - update_start) / num_updates)
        counters["updates"] += num_updates

        steps_now = counters["real_env_steps"]
        if steps_now - last_checkpoint_steps >= args.checkpoint_every:
            save_checkpoint()
            last_checkpoint_steps = steps_now
        if steps_now - last_progress_steps >= 2000:
            last_progress_steps = steps_now
            rate = (steps_now - session_start_steps) / max(time.time() - session_start, 1e-9)
            eta_h = (args.steps - steps_now) / max(rate, 1e-9) / 3600
            recent = update_seconds[-20:]
            rss, peak = memory_gb()
            print(f"[train] {steps_now:,}/{args.steps:,} real steps, {counters['updates']} updates, "
                  f"{np.mean(recent) if recent else float('nan'):.2f} s/update, collect {collect_time:.1f} s, "
                  f"{rate:.1f} steps/s, RSS {rss:.2f} GB (peak {peak:.2f}), ETA {eta_h:.1f} h", flush=True)

    print(f"done: {counters['real_env_steps']:,} real env steps, {counters['updates']} updates, "
          f"{elapsed() / 3600:.2f} h; curve in {out / 'curve.json'}")


# the selection of learning_diagnostics.diagnose: of the newest RECENT episode files, the first SEQUENCES with a reward
DIAGNOSE_RECENT, DIAGNOSE_SEQUENCES = 300, 16
DIAGNOSE_MEANS = ("real_reward_at_rewarded_steps", "predicted_reward_at_rewarded_steps", "predicted_reward_elsewhere",
                  "value_at_rewarded_steps", "value_elsewhere", "value_std_over_steps")


def run_diagnose(args, out: Path) -> None:
    """learning_diagnostics.py's read-out for the checkpoint in OUT: nothing is trained, collected or written to OUT
    (the patched copy is a temporary one: OUT/reference_src may be in use)."""
    import torch  # the driver only, as in run_driver

    checkpoint_path = out / "checkpoint.pt"
    if not checkpoint_path.exists():
        sys.exit(f"--diagnose: no checkpoint at {checkpoint_path}")
    checkpoint = torch.load(checkpoint_path, weights_only=False)
    # the episode files the checkpoint knows (a live run's newer files are left out), oldest first
    names = sorted(name for name in checkpoint["saved_files"] if (out / "train_eps" / name).exists())
    files = names[-DIAGNOSE_RECENT:]
    episodes = [dict(np.load(out / "train_eps" / name)) for name in files]
    with_reward = [e for e in episodes if e["reward"].max() > 0]
    rewarded = with_reward[:DIAGNOSE_SEQUENCES]
    report = {"run": str(out), "checkpoint": "latest", "recent_episodes": len(files),
              "recent_episodes_with_reward": len(with_reward), "sequences": len(rewarded), "rewarded_steps": 0,
              "steps": 0, **dict.fromkeys(DIAGNOSE_MEANS), "source": "reference",
              "real_env_steps": checkpoint["counters"]["real_env_steps"], "updates": checkpoint["counters"]["updates"]}
    if rewarded:
        reference_checkout, dreamer, _, tools, config = load_reference(args)
        logger = reference_checkout.JsonLinesLogger(checkpoint["logger_step"], config.action_repeat, Path(os.devnull))
        agent = reference_checkout.build_agent(dreamer, tools, config, logger, dreamer.make_env(config, "eval"), {},
                                               None)
        restore_agent(agent, checkpoint)
        wm, length = agent._wm, min(len(e["reward"]) for e in rewarded)
        data = wm.preprocess({key: np.stack([e[key][:length] for e in rewarded]) for key in rewarded[0]})
        torch.manual_seed(0)  # the posterior is sampled, as dynamics.observe does in training
        with torch.no_grad():
            post, _ = wm.dynamics.observe(wm.encoder(data), data["action"], data["is_first"])
            feat = wm.dynamics.get_feat(post)  # [B, T, F]
            predicted = wm.heads["reward"](feat).mode()[..., 0].numpy()
            value = agent._task_behavior.value(feat).mode()[..., 0].numpy()
        real = np.stack([e["reward"][:length] for e in rewarded])
        hit = real > 0
        means = (real[hit].mean(), predicted[hit].mean(), predicted[~hit].mean(), value[hit].mean(),
                 value[~hit].mean(), value.std())
        report.update(rewarded_steps=int(hit.sum()), steps=int(hit.size),
                      **{key: float(v) for key, v in zip(DIAGNOSE_MEANS, means)})
    else:
        print(f"--diagnose: none of the last {len(files)} replayed meta-episodes has a reward; counts 0, means null")
    print(json.dumps(report, indent=2))
    write_json_atomic(Path(args.diagnose_out).resolve() if args.diagnose_out else out / "diagnostics.json", report)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reference-dir", required=True, help="a checkout of github zoharri/mamba")
    parser.add_argument("--out", default="results/reference_prn")
    parser.add_argument("--steps", type=lambda s: int(float(s)), default=1_000_000, help="real env steps")
    parser.add_argument("--eval-every", type=lambda s: int(float(s)), default=50_000, help="real env steps")
    parser.add_argument("--python", default=None,
                        help="interpreter with torch, numpy, ruamel.yaml, gym 0.23, opencv (default: .venv-reference)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint-every", type=lambda s: int(float(s)), default=9_000, help="real env steps")
    parser.add_argument("--no-curve-copy", action="store_true",
                        help="do not copy the curve to benchmarks/results/reference_prn_curve.json")
    parser.add_argument("--prefill-episodes", type=int, default=None, help=argparse.SUPPRESS)  # smoke tests only
    parser.add_argument("--diagnose", action="store_true",
                        help="no training: learning_diagnostics.py's reward / value read-out for OUT/checkpoint.pt")
    parser.add_argument("--diagnose-out", default=None, help="JSON for --diagnose (default OUT/diagnostics.json)")
    parser.add_argument("--driver", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--reference-src", default=None, help=argparse.SUPPRESS)  # the driver's patched copy
    args = parser.parse_args()
    if args.driver:
        run_driver(args)
        return
    try:
        start_driver(args)
    except ValueError as error:  # not a checkout, a patch target moved, an interpreter without the packages
        sys.exit(f"error: {error}")


if __name__ == "__main__":
    main()
