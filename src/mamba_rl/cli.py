"""Command line: `mamba-rl train | eval | envs | bench | sweep | evaluate-sweep | report`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mamba_rl import sweep, sweep_eval
from mamba_rl.config import PRESETS, ConfigError, describe_fields, make_config, parse_overrides
from mamba_rl.report import command as report_command

EPILOG_TRAIN = """examples:
  mamba-rl train --env PRN --preset mamba --steps 100000 --logdir runs/prn
  mamba-rl train --env PRN --preset dreamer-tune --set batch_size=8 --set env_kwargs.goal_radius=0.5
  mamba-rl train --logdir runs/prn --resume --steps 200000     # continue a stopped run
  mamba-rl train --env PRN --seeds 0,1,2,3 --logdir runs/prn4   # 4 seeds in one process: runs/prn4/seed_N
  mamba-rl train --help-config                                 # every config field with its meaning
"""


def _train(args: argparse.Namespace) -> int:
    from mamba_rl.multi_seed import seed_run_dirs, train_seeds
    from mamba_rl.train import TrainingDiverged, train

    if args.help_config:
        print(describe_fields())
        return 0
    if args.logdir is None:
        raise SystemExit("mamba-rl train: --logdir DIR is required (where the run is written)")
    if args.seeds is not None and args.seed is not None:
        raise SystemExit("mamba-rl train: give --seed N (one run in LOGDIR) or --seeds A,B,... (LOGDIR/seed_N), "
                         "not both")
    overrides = parse_overrides(args.set or [])
    for name in ("steps", "seed"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    run_dirs = [Path(args.logdir)] if args.seeds is None else seed_run_dirs(args.logdir, args.seeds)
    if args.resume:
        for run_dir in run_dirs:
            if not (run_dir / "config.json").exists():
                raise SystemExit(f"mamba-rl train --resume: {run_dir} holds no run to resume (no config.json)")
        if set(overrides) - {"steps"}:
            raise SystemExit("mamba-rl train --resume keeps the run's saved config; only --steps may change")
        config = None if args.steps is None else args.steps  # the saved config, with an optional new budget
    else:
        config = make_config(args.preset, args.env, overrides)
    try:
        if args.seeds is None:
            summaries = [train(config, args.logdir, resume=args.resume, progress=not args.no_progress)]
        else:
            summaries = train_seeds(config, args.seeds, args.logdir, resume=args.resume,
                                    progress=not args.no_progress)
    except TrainingDiverged as error:
        print(f"error: {error}", file=sys.stderr)
        return 3
    for i, summary in enumerate(summaries):
        which = "" if args.seeds is None else f", seed {args.seeds[i]}"
        _print_summary(summary, f"final evaluation{which} ({summary['episodes']} held-out tasks)")
    if len(summaries) > 1:
        returns = [s["return_mean"] for s in summaries]
        print(f"mean over {len(returns)} seeds: {sum(returns) / len(returns):.2f} (seeds {min(returns):.2f} .. "
              f"{max(returns):.2f})")
    print(f"run written to {args.logdir}" if args.seeds is None else
          f"runs written to {', '.join(str(d) for d in run_dirs)}")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from mamba_rl.evaluate import HELD_OUT_SEED, evaluate_policy, load_policy

    policy = load_policy(args.run_dir, args.checkpoint)
    result = evaluate_policy(policy, args.episodes, HELD_OUT_SEED if args.seed is None else args.seed)
    summary = result.summary()
    _print_summary(summary, f"{args.run_dir} [{args.checkpoint}] on {args.episodes} held-out tasks")
    out = Path(args.output) if args.output else Path(args.run_dir) / f"eval_{args.checkpoint}.json"
    out.write_text(json.dumps({"checkpoint": args.checkpoint, "seed": args.seed, **summary,
                               "returns": result.returns.tolist(),  # [n]
                               "sub_returns": result.sub_returns.tolist()}, indent=2))  # [n][K]
    print(f"written to {out}")
    return 0


def _print_summary(summary: dict, title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column("return")
    table.add_column("mean", justify="right")
    table.add_column("std", justify="right")
    table.add_row("total", f"{summary['return_mean']:.2f}", f"{summary['return_std']:.2f}")
    k = 1
    while f"sub{k}_mean" in summary:
        table.add_row(f"sub-episode {k}", f"{summary[f'sub{k}_mean']:.2f}", f"{summary[f'sub{k}_std']:.2f}")
        k += 1
    Console().print(table)


def _envs(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from mamba_rl.envs.registry import list_envs

    if args.show is not None:
        return _show_meta_episode(args)
    if args.output is not None or args.seed is not None:
        raise ValueError("--output and --seed apply to --show ID only")
    rows = list_envs()
    if args.json:
        print(json.dumps(rows, indent=2, default=str))
        return 0
    table = Table(title="mamba-rl environments")
    table.add_column("id", no_wrap=True)
    table.add_column("alias", no_wrap=True)
    for column in ("observation", "action", "T x K", "description"):
        table.add_column(column)
    for row in rows:
        table.add_row(row["id"], row.get("alias", ""), str(row["observation_space"]), str(row["action_space"]),
                      f"{row['T']} x {row['K']}", row.get("description", ""))
    Console().print(table)
    print("Any registered Gymnasium id whose env implements sample_task(rng) / set_task(task) works too.")
    return 0


def _show_meta_episode(args: argparse.Namespace) -> int:
    """`envs --show ID`: the picture of the scripted policy's meta-episode on one held-out task."""
    from mamba_rl.envs.registry import canonical_id
    from mamba_rl.viz import plot_meta_episode, scripted_meta_episode
    from mamba_rl.viz.physics_pictures import draw_physics_meta_episode, has_physics_picture

    seed = 0 if args.seed is None else args.seed
    output = args.output or f"{args.show.replace('/', '_')}_meta_episode.png"
    if has_physics_picture(canonical_id(args.show)):
        episode = draw_physics_meta_episode(canonical_id(args.show), seed, output)
        path = episode["path"]
    else:
        episode = scripted_meta_episode(args.show, seed=seed)
        path = plot_meta_episode(episode, output)
    sub_returns = [round(float(r), 2) for r in episode["sub_episode_returns"]]
    if args.json:
        print(json.dumps({"id": args.show, "seed": episode["seed"], "path": str(path),
                          "return": round(episode["return"], 2), "sub_episode_returns": sub_returns}))
        return 0
    print(f"written to {path}")
    print(f"return {episode['return']:.2f} (sub-episodes: {', '.join(f'{r:.2f}' for r in sub_returns)})")
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.reference_dir:
        return _bench_against_reference(args)
    from mamba_rl.bench import run_throughput

    run_throughput(Path(args.output), repeats=args.repeats, overrides=parse_overrides(args.set or []),
                   preset=args.preset, seed_counts=args.seeds)
    return 0


def _bench_against_reference(args: argparse.Namespace) -> int:
    """The side-by-side timing lives in the source checkout's benchmarks/ (it drives the reference's code under its
    own interpreter): run it with this interpreter and the same options."""
    import subprocess

    script = Path(__file__).resolve().parents[2] / "benchmarks" / "throughput.py"
    if not script.exists():
        print(f"error: --reference-dir needs the project's source checkout ({script} is missing); run "
              "benchmarks/throughput.py --reference-dir PATH from a clone instead", file=sys.stderr)
        return 2
    if not (Path(args.reference_dir) / "dreamer.py").exists():
        print(f"error: --reference-dir {args.reference_dir}: no dreamer.py there; give a checkout of the paper's "
              "code (github zoharri/mamba)", file=sys.stderr)
        return 2
    command = [sys.executable, str(script), "--reference-dir", args.reference_dir, "--out", args.output,
               "--preset", args.preset, "--rounds", str(args.rounds)]
    command += [f"--env={env_id}" for env_id in args.env or ["PRN"]]
    command += [f"--set={pair}" for pair in args.set or []]
    if args.reference_python:
        command += ["--reference-python", args.reference_python]
    return subprocess.call(command)


def _sweep(args: argparse.Namespace) -> int:
    return sweep.run_command(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mamba-rl", description="Model-based meta-RL: MAMBA and baselines.")
    sub = parser.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train an agent on a meta-RL environment", epilog=EPILOG_TRAIN,
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Train MAMBA or a Dreamer baseline; writes config, replay, checkpoints, "
                                   "metrics.jsonl and TensorBoard events to --logdir, then prints the final "
                                   "held-out evaluation.")
    t.add_argument("--env", default="PRN", help="environment id (see `mamba-rl envs`; default PRN)")
    t.add_argument("--preset", default="mamba", help=f"one of: {', '.join(PRESETS)} (default mamba)")
    t.add_argument("--steps", type=_int, default=None, help="real environment steps (default 100000)")
    t.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    t.add_argument("--seeds", type=_seed_list, default=None, metavar="A,B,...",
                   help="train these seeds side by side in one process (one batched update), each an ordinary "
                        "run in LOGDIR/seed_N; with --resume, continues them")
    t.add_argument("--logdir", default=None, help="run directory to write (required)")
    t.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config field, repeatable (see --help-config); env_kwargs.NAME=VALUE "
                        "passes a constructor argument to the environment")
    t.add_argument("--resume", action="store_true",
                   help="continue the run in --logdir from its latest checkpoint and replay (its saved config "
                        "is kept; --steps may extend it)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar (for logs and CI)")
    t.add_argument("--help-config", action="store_true", help="list every config field and exit")
    t.set_defaults(func=_train)

    e = sub.add_parser("eval", help="evaluate a trained run on held-out tasks",
                       description="Evaluate a run's checkpoint on held-out tasks (deterministic policy) and print"
                                   " mean +- std of the total and per-sub-episode returns; writes a JSON file.")
    e.add_argument("run_dir", help="a run directory written by `mamba-rl train`")
    e.add_argument("--checkpoint", choices=("best", "latest"), default="best", help="which checkpoint (best)")
    e.add_argument("--episodes", type=_int, default=1000, help="held-out tasks, one meta-episode each (1000)")
    e.add_argument("--seed", type=int, default=None,
                   help="seed of the held-out task set (default: the fixed set used during training)")
    e.add_argument("--output", default=None, help="JSON file to write (default RUN_DIR/eval_CHECKPOINT.json)")
    e.set_defaults(func=_eval)

    v = sub.add_parser("envs", help="list the environments", description="List environment ids with their "
                       "observation and action spaces and sub-episode length x count (T x K).")
    v.add_argument("--json", action="store_true", help="print JSON instead of a table")
    v.add_argument("--show", metavar="ID", default=None,
                   help="save a picture of the scripted reference policy's meta-episode on one held-out task "
                        "of ID (PRN, PRN-Wind, EscapeRoom, Rooms-N or their mamba_rl/... ids); prints the "
                        "path and the returns")
    v.add_argument("--output", metavar="FILE", default=None,
                   help="PNG to write with --show (default ID_meta_episode.png, '/' replaced by '_')")
    v.add_argument("--seed", type=int, default=None, help="seed of the held-out task with --show (default 0)")
    v.set_defaults(func=_envs)

    b = sub.add_parser("bench", help="throughput benchmark (update time, collection speed, act latency)",
                       description="Measure seconds per training update on the PRN config, env steps/s while "
                                   "collecting with 10 envs, and act latency; writes JSON and a PNG.")
    b.add_argument("--output", default="results/throughput", help="output directory (results/throughput)")
    b.add_argument("--repeats", type=int, default=10, help="timed repeats per measurement (10)")
    b.add_argument("--set", action="append", metavar="KEY=VALUE", help="config override, repeatable")
    b.add_argument("--preset", default="mamba", help="config preset (default mamba)")
    b.add_argument("--seeds", type=_seed_list, default=None, metavar="S1,S2,...",
                   help="also time S seeds trained as one batched update for each count S (e.g. 1,4); the "
                        "per-seed speed-up is against the first count")
    b.add_argument("--reference-dir", default=None, metavar="PATH",
                   help="instead: time the paper's own code (a checkout of zoharri/mamba) against mamba-rl's update, "
                        "alternating in one run, and write the ratio (needs the source checkout's benchmarks/)")
    b.add_argument("--reference-python", default=None, metavar="PYTHON",
                   help="with --reference-dir: an interpreter with torch, numpy, ruamel.yaml, gym 0.23, opencv "
                        "(default: .venv-reference in the checkout, created on first use)")
    b.add_argument("--env", action="append", default=None, metavar="ID",
                   help="with --reference-dir: PRN, Rooms-3 or EscapeRoom, repeatable (default PRN)")
    b.add_argument("--rounds", type=int, default=5,
                   help="with --reference-dir: alternations of 2 updates per side (5)")
    b.set_defaults(func=_bench)

    sweep.add_parser(sub).set_defaults(func=_sweep)
    sweep_eval.add_parser(sub).set_defaults(func=sweep_eval.run_command)
    report_command.add_parser(sub).set_defaults(func=report_command.run_command)
    return parser


def _int(text: str) -> int:
    try:
        return int(float(text)) if "e" in text.lower() else int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer (e.g. 100000 or 1e5), got {text!r}") from None


def _seed_list(text: str) -> list[int]:
    try:
        seeds = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integer seeds (e.g. 0,1,2,3), got {text!r}") \
            from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected distinct seeds (e.g. 0,1,2,3), got {text!r}")
    return seeds


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from mamba_rl.checkpoint import CheckpointError

    try:
        return args.func(args)
    except (ConfigError, CheckpointError, FileNotFoundError, FileExistsError, ValueError, TypeError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
