"""Command line: `mamba-rl train | eval | plot | envs | bench | sweep | evaluate-sweep | report`.

Parsing (and `--help`) imports no JAX: each command imports what it needs when it runs."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import errno
import json
import os
import re
import shlex
import shutil
import signal
import sys
import textwrap
import threading
from pathlib import Path

from mamba_rl import sweep, sweep_eval
from mamba_rl.config import (BUDGET_FIELDS, FIELDS, MAPPING_FIELDS, PRESETS, ConfigError, describe_fields,
                             load_config_file, make_config, parse_overrides, unknown_field_message, validate)
from mamba_rl.console import output_console
from mamba_rl.report import command as report_command
from mamba_rl.runs.agents import agent_of

EVAL_EPISODES = 1000  # `eval`'s held-out tasks by default: the paper's protocol
MAX_EVAL_EPISODES = 100_000  # ~1 h of PRN evaluation here; the task set is drawn whole, so 1e12 would not fit
DEFAULT_PICTURES_DIR = "runs/pictures"  # where `envs --show` writes unless told (runs/ is where runs go)

EPILOG_TRAIN = """examples:
  mamba-rl train --env PRN --preset mamba-tiny --logdir runs/quick   # a first run: minutes on a laptop CPU
  mamba-rl train --env PRN --preset mamba --steps 100000 --logdir runs/prn
  mamba-rl train --env PRN --preset dreamer-tune --set batch_size=8 --set env_kwargs.goal_radius=0.5 --logdir runs/tune
  mamba-rl train --logdir runs/prn --resume --steps 200000     # continue a stopped run
  mamba-rl train --env PRN --seeds 0,1,2,3 --logdir runs/prn4   # 4 seeds in one process: runs/prn4/seed_N
  mamba-rl train --config runs/prn/config.json --set seed=1 --logdir runs/prn-seed1   # a saved config, changed
  mamba-rl train --env mymodule:MyEnv-v0 --logdir runs/mine    # your env: mymodule.py in this directory
  mamba-rl train --help-config --env PRN --preset mamba        # every config field, with this run's values
"""


def _train(args: argparse.Namespace) -> int:
    from mamba_rl.runs.directory import check_run_dir, seed_run_dirs  # the CLI starts without JAX
    from mamba_rl.runs.learner import TrainingDiverged  # the CLI starts without JAX
    from mamba_rl.runs.loop import train, train_seeds  # the CLI starts without JAX

    if args.help_config:
        return _print_help_config(args)
    if args.logdir is None:
        raise ValueError("--logdir DIR is required (where the run is written)")
    if args.seeds is not None and args.seed is not None:
        raise ValueError("give --seed N (one run in LOGDIR) or --seeds A,B,... (LOGDIR/seed_N), not both")
    if args.wandb:
        from mamba_rl.logger import WANDB_INSTALL_HINT, wandb_available  # numpy: the CLI starts without it

        if not wandb_available():
            print(f"error: --wandb {args.wandb} needs Weights & Biases: {WANDB_INSTALL_HINT}", file=sys.stderr)
            return 2
    overrides = _overrides(args)
    run_dirs = [Path(args.logdir)] if args.seeds is None else seed_run_dirs(args.logdir, args.seeds)
    for run_dir in run_dirs:
        check_run_dir(run_dir)
    # resumed: the saved config, with an optional new budget
    config = _resumed_budget(args, overrides, run_dirs) if args.resume else _requested_config(args, overrides)
    progress = "lines" if args.no_progress else True
    try:
        if args.seeds is None:
            summaries = [train(config, args.logdir, resume=args.resume, progress=progress)]
        else:
            summaries = train_seeds(config, args.seeds, args.logdir, resume=args.resume, progress=progress)
    except TrainingDiverged as error:
        print(f"error: {error}", file=sys.stderr)
        return 3
    _print_final_evaluations(args, summaries, run_dirs)
    return 0


def _print_help_config(args: argparse.Namespace) -> int:
    """`train --help-config`: every config field with the value this run would get."""
    config = _requested_config(args, _overrides(args))
    print(f"config fields with the values of --env {config.env_id} --preset {config.preset}"
          f"{' and the given --config / --set' if args.config or args.set else ''}:")
    print(describe_fields(config))
    own = agent_of(config.agent).describe_hyperparameters(config)
    if own is not None:
        print(f"\n{config.agent} hyperparameters (set as baseline.NAME=VALUE; of the fields above it reads only "
              f"the run ones: env, seed, steps, evaluation, checkpoints, logging):")
        print(own)
    return 0


def _print_final_evaluations(args: argparse.Namespace, summaries: list[dict], run_dirs: list[Path]) -> None:
    for i, summary in enumerate(summaries):
        which = "" if args.seeds is None else f", seed {args.seeds[i]}"
        _print_summary(summary, f"final evaluation{which} ({summary['episodes']} held-out tasks)")
    if len(summaries) > 1:
        returns = [s["return_mean"] for s in summaries]
        print(f"mean over {len(returns)} seeds: {sum(returns) / len(returns):.2f} (seeds {min(returns):.2f} .. "
              f"{max(returns):.2f})")
    print(f"run written to {args.logdir}" if args.seeds is None else
          f"runs written to {', '.join(str(d) for d in run_dirs)}")
    if summaries and summaries[0]["episodes"] != EVAL_EPISODES:  # why `eval` will print another number
        print(f"(the final evaluation above is on {summaries[0]['episodes']:,} held-out tasks, eval_tasks; "
              f"`mamba-rl eval` scores {EVAL_EPISODES:,} by default, so its mean differs)")


def _overrides(args: argparse.Namespace) -> dict:
    """The config fields the command line gives: --config FILE, then --set on top, then --steps / --seed /
    --wandb."""
    overrides = load_config_file(args.config) if args.config else {}
    try:
        set_values = parse_overrides(args.set or [])
    except ConfigError as error:
        raise _baseline_hint(error, getattr(args, "preset", None)) from None
    for key, flag in (("env_id", "env"), ("preset", "preset"), ("steps", "steps"), ("seed", "seed"),
                      ("wandb", "wandb")):
        if key in set_values and getattr(args, flag, None) is not None:
            raise ConfigError(f"--set {key}=... and --{flag} both set {key}; give it once (--{flag} is the usual way)")
    for key, value in set_values.items():
        if key in MAPPING_FIELDS:  # env_kwargs / baseline: --set on top of the --config file's, key by key
            base = overrides.get(key, {})
            overrides[key] = {**base, **value} if isinstance(base, dict) else base  # not a mapping: make_config says
        else:
            overrides[key] = value
    for name in ("steps", "seed", "wandb"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    return overrides


def _requested_config(args: argparse.Namespace, overrides: dict):
    """The Config a fresh run of these arguments gets: --env and --preset, else the --config file's env_id and
    preset, else PRN and mamba; then the file's fields and the overrides (`_overrides(args)`)."""
    overrides = dict(overrides)
    env_id = _first_given(args.env, overrides.pop("env_id", None), "PRN")  # --env "" is an error, not PRN
    preset = _first_given(args.preset, overrides.pop("preset", None), "mamba")
    config = make_config(preset, env_id, overrides)
    agent_of(config.agent).check_fields(config, given=overrides)  # e.g. --set deter=64 with --preset rl2
    return config


def _baseline_hint(error: ConfigError, preset: str | None) -> ConfigError:
    """An unknown field under a baseline preset is most likely one of its own hyperparameters: say how to set it."""
    agent = agent_of(PRESETS[preset].get("agent", "dreamer")) if preset in PRESETS else None
    unknown = re.match(r"unknown config field '([^']+)'", str(error))
    if agent is None or not agent.reads_baseline or unknown is None:
        return error
    return ConfigError(f"unknown config field {unknown[1]!r}: with --preset {preset}, {agent.name}'s own "
                       f"hyperparameters are set as baseline.NAME=VALUE, e.g. --set baseline.{unknown[1]}=... "
                       f"(`mamba-rl train --preset {preset} --help-config` lists them)")


def _first_given(*values):
    return next(value for value in values if value is not None)


def _resumed_budget(args: argparse.Namespace, overrides: dict, run_dirs: list[Path]) -> dict:
    """--resume: each config value the command line gives (--env, --preset, --config, --set, --seed, --wandb) must
    equal the one each run was saved with (a flag left out keeps it), so the run's own command line is accepted;
    only the budget (--steps, max_hours) may change. Returns the budget's changes ({}: keep the saved one)."""

    from mamba_rl.envs.registry import canonical_id  # the CLI starts without JAX
    from mamba_rl.run_setup import read_run_config  # the CLI starts without JAX

    given = dict(overrides)
    env_id, preset = args.env or given.pop("env_id", None), args.preset or given.pop("preset", None)
    for name in ("env_id", "preset") + (("seed",) if args.seeds is not None else ()):  # --seeds: each run's own
        given.pop(name, None)
    budget = {name: given.pop(name) for name in BUDGET_FIELDS if name in given}
    if preset is not None and (not isinstance(preset, str) or preset not in PRESETS):
        raise ConfigError(f"unknown preset {preset!r}; choose one of: {', '.join(PRESETS)}")
    for key in given:
        if key not in FIELDS:
            raise ConfigError(unknown_field_message(str(key)))
    for run_dir in run_dirs:
        if not (run_dir / "config.json").is_file():
            raise FileNotFoundError(f"--resume: {run_dir} holds no run to resume (no config.json); leave out "
                                    f"--resume to start a new run there")
        saved = read_run_config(run_dir)
        merged = {key: {**getattr(saved, key), **value} if key in MAPPING_FIELDS and isinstance(value, dict) else
                  value for key, value in given.items()}
        validate(dataclasses.replace(saved, **merged, **budget))
        differ = []
        if env_id is not None and canonical_id(str(env_id)) != canonical_id(saved.env_id):
            differ.append(f"env_id: saved {saved.env_id!r}, given {env_id!r}")
        if preset is not None and preset != saved.preset:
            differ.append(f"preset: saved {saved.preset!r}, given {preset!r}")
        for key, value in given.items():
            if key in MAPPING_FIELDS:
                old = getattr(saved, key)
                differ += [f"{key}.{name}: saved {repr(old[name]) if name in old else '(not set)'}, given {item!r}"
                           for name, item in value.items() if name not in old or old[name] != item]
            elif value != getattr(saved, key):
                differ.append(f"{key}: saved {getattr(saved, key)!r}, given {value!r}")
        if differ:
            raise ConfigError(f"--resume: {run_dir} keeps the config it was saved with (only --steps and "
                              f"--set max_hours=H may change) and "
                              f"these flags differ from it; drop or correct them:\n" +
                              "\n".join(f"  {line}" for line in differ))
    return budget


def _eval(args: argparse.Namespace) -> int:
    from mamba_rl.evaluate import HELD_OUT_SEED, Policy, evaluate_policy  # the CLI starts without JAX
    from mamba_rl.load import load_checkpoint  # the CLI starts without JAX

    # rich: the CLI starts without it
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    if args.out is not None and not args.show:
        raise ValueError("--out applies to --show only")
    if not 1 <= args.episodes <= MAX_EVAL_EPISODES:
        raise ValueError(f"--episodes must be in 1 .. {MAX_EVAL_EPISODES:,} (held-out tasks, one meta-episode each; "
                         f"the paper's protocol takes 1,000), got {args.episodes:,}")
    suffix = "_sampled" if args.sample_actions else ""  # never over the mode's file, which sweeps and reports read
    out = Path(args.output) if args.output else Path(args.run_dir) / f"eval_{args.checkpoint}{suffix}.json"
    if args.output and not out.parent.is_dir():  # checked before the evaluation, not after it
        raise FileNotFoundError(f"--output {out}: no directory {out.parent}; create it or choose another path")
    if out.is_dir():
        raise IsADirectoryError(f"--output {out} is a directory; give a file path (e.g. {out / 'eval.json'})")
    seed = HELD_OUT_SEED if args.seed is None else args.seed
    policy, metadata = load_checkpoint(args.run_dir, args.checkpoint)
    trained = {"checkpoint_env_steps": metadata.get("env_steps"), "checkpoint_updates": metadata.get("updates")}
    if args.sample_actions:
        if not isinstance(policy, Policy):
            raise ValueError("--sample-actions applies to MAMBA / Dreamer runs; a baseline is scored with its "
                             "deterministic policy")
        policy.explore = True
    columns = (TextColumn(f"evaluating {args.episodes} held-out tasks"), BarColumn(), TimeElapsedColumn(),
               TimeRemainingColumn())
    with Progress(*columns, transient=True) as progress:
        task = progress.add_task("eval", total=None)
        result = evaluate_policy(policy, args.episodes, seed,
                                 on_progress=lambda done, total: progress.update(task, completed=done, total=total))
    summary = result.summary()
    at = "" if trained["checkpoint_env_steps"] is None else f", {trained['checkpoint_env_steps']:,} env steps"
    _print_summary(summary, f"{args.run_dir} [{args.checkpoint}{at}] on {args.episodes} held-out tasks")
    out.write_text(json.dumps({"checkpoint": args.checkpoint, **trained, "seed": args.seed,
                               "actions": "sampled" if args.sample_actions else "mode", **summary,
                               "returns": result.returns.tolist(),  # [n]
                               "sub_returns": result.sub_returns.tolist()}, indent=2))  # [n][K]
    print(f"written to {out}")
    if args.show:
        from mamba_rl.viz.policy_pictures import draw_policy_meta_episode  # JAX and matplotlib: only for --show

        out_dir = Path(args.out) if args.out else Path(args.run_dir) / "pictures"
        drawn = draw_policy_meta_episode(policy, out_dir, seed, name=f"meta_episode_{args.checkpoint}")
        print(f"meta-episode on the first held-out task: return {drawn['return']:.2f} (sub-episodes: "
              f"{', '.join(f'{r:.2f}' for r in drawn['sub_episode_returns'])})")
        print(f"picture written to {drawn['picture']}")
        if drawn["gif"] is not None:
            print(f"the agent's view written to {drawn['gif']}")
    return 0


def _plot(args: argparse.Namespace) -> int:
    from mamba_rl.plot import plot_runs  # matplotlib: the CLI starts without it

    path, skipped = plot_runs(args.run_dirs, args.out)
    for label in skipped:
        print(f"note: {label} has no evaluation yet; left out", file=sys.stderr)
    print(f"written to {path}")
    return 0


def _print_summary(summary: dict, title: str) -> None:
    from rich.markup import escape  # rich: the CLI starts without it
    from rich.table import Table  # rich: the CLI starts without it

    table = Table(title=escape(title), min_width=len(title))  # the title on one line
    table.add_column("return")
    table.add_column("mean", justify="right")
    table.add_column("std", justify="right")
    table.add_row("total", f"{summary['return_mean']:.2f}", f"{summary['return_std']:.2f}")
    k = 1
    while f"sub{k}_mean" in summary:
        table.add_row(f"sub-episode {k}", f"{summary[f'sub{k}_mean']:.2f}", f"{summary[f'sub{k}_std']:.2f}")
        k += 1
    output_console().print(table)


def _envs(args: argparse.Namespace) -> int:
    from rich.table import Table  # rich: the CLI starts without it

    from mamba_rl.envs.registry import list_envs  # the CLI starts without JAX

    if args.show is not None:
        return _show_meta_episode(args)
    if args.output is not None or args.seed is not None or args.out is not None:
        raise ValueError("--output, --out and --seed apply to --show ID only")
    rows = list_envs()
    if args.json:
        print(json.dumps(rows, indent=2, default=str))
        return 0
    console = output_console()
    if console.width >= WIDE_TABLE_COLUMNS:
        table = Table(title="mamba-rl environments")
        table.add_column("id", no_wrap=True)
        table.add_column("alias", no_wrap=True)
        table.add_column("observation", no_wrap=True)
        table.add_column("action", no_wrap=True)
        table.add_column("T x K", no_wrap=True)
        table.add_column("description")
        for row in rows:
            table.add_row(row["id"], row.get("alias", ""), short_space(row["observation_space"]),
                          short_space(row["action_space"]), f"{row['T']} x {row['K']}", row.get("description", ""))
        console.print(table)
    else:  # a narrow terminal: one short block per environment, nothing broken mid-word
        width = max(console.width, 40)
        for row in rows:
            print(f"{row['id']} (alias {row.get('alias', '-')}), T x K = {row['T']} x {row['K']}")
            print(f"    observation {short_space(row['observation_space'])}, action {short_space(row['action_space'])}")
            print(textwrap.fill(row.get("description", ""), width - 1, initial_indent="    ",
                                subsequent_indent="    ", break_long_words=False, break_on_hyphens=False))
    print(textwrap.fill(ENVS_NOTE, max(console.width, 40) - 1, break_long_words=False, break_on_hyphens=False))
    return 0


WIDE_TABLE_COLUMNS = 140  # narrower terminals get the environments as blocks of lines instead of a table


def short_space(text: str) -> str:
    """A Gymnasium space's text, shortened: 'Box(-inf, inf, (2,), float32)' -> 'float32[2]',
    'Box(0, 255, (64, 64, 3), uint8)' -> 'uint8[64,64,3]'; anything else unchanged."""
    box = re.fullmatch(r"Box\(.*, \(([\d, ]*)\), (\w+)\)", str(text).strip())
    if box is None:
        return str(text)
    shape = ",".join(part.strip() for part in box.group(1).split(",") if part.strip())
    return f"{box.group(2)}[{shape}]"


ENVS_NOTE = ("Any registered Gymnasium id whose env implements sample_task(rng) / set_task(task) works too; "
             "module:Env-v0 imports module.py from the current directory first.")


def _show_meta_episode(args: argparse.Namespace) -> int:
    """`envs --show ID`: the picture of the scripted policy's meta-episode on one held-out task."""
    from mamba_rl.envs.registry import alias_of, canonical_id  # JAX: only for --show
    from mamba_rl.viz.trajectories import draw_scripted_meta_episode  # JAX and matplotlib: only for --show

    seed = args.seed  # None: the task `eval --show` draws a trained policy on, so the two pictures compare
    if args.output is not None and args.out is not None:
        raise ValueError("give --output FILE or --out DIR, not both")
    name = alias_of(canonical_id(args.show)).replace("/", "_")  # `prn` and `mamba_rl/PRN-v0` draw PRN_...png
    output = args.output or Path(args.out or DEFAULT_PICTURES_DIR) / f"{name}_meta_episode.png"
    episode = draw_scripted_meta_episode(args.show, seed, output)
    path = episode["path"]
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
    from mamba_rl.bench import run_throughput  # the CLI starts without JAX

    run_throughput(Path(args.output), repeats=args.repeats, overrides=parse_overrides(args.set or []),
                   preset=args.preset, seed_counts=args.seeds)
    return 0


def _bench_against_reference(args: argparse.Namespace) -> int:
    """`bench --reference-dir`: the paper's own code's update against mamba-rl's, alternating in one run
    (`reference_code/timing.py`); the result is also kept in the source checkout's benchmarks/results when the
    package runs from one."""
    if not (Path(args.reference_dir) / "dreamer.py").exists():
        print(f"error: --reference-dir {args.reference_dir}: no dreamer.py there; give a checkout of the paper's "
              "code (github zoharri/mamba)", file=sys.stderr)
        return 2
    # start-up time: the timing loads JAX
    from mamba_rl.reference_code.timing import checkout_result_copy, compare_with_reference

    compare_with_reference(Path(args.reference_dir), args.env or ["PRN"], Path(args.output), preset=args.preset,
                           overrides=parse_overrides(args.set or []), rounds=args.rounds,
                           reference_python=args.reference_python, copy_to=checkout_result_copy())
    return 0


def _sweep(args: argparse.Namespace) -> int:
    return sweep.run_command(args)


def _add_train_parser(sub) -> None:
    """`mamba-rl train`."""
    t = sub.add_parser("train", help="train an agent on a meta-RL environment", epilog=EPILOG_TRAIN,
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Train MAMBA or a Dreamer baseline; writes config, replay, checkpoints, "
                                   "metrics.jsonl and TensorBoard events to --logdir, then prints the final "
                                   "held-out evaluation.")
    t.add_argument("--env", default=None,
                   help="environment id: one of `mamba-rl envs`, a registered Gymnasium id, or module:Env-v0 "
                        "(imports module.py from the current directory first; default PRN)")
    t.add_argument("--preset", default=None, help=f"one of: {', '.join(PRESETS)} (default mamba)")
    t.add_argument("--config", default=None, metavar="FILE",
                   help="a JSON or YAML file of config fields (a run's config.json too); --set applies on top, "
                        "--env / --preset replace its env_id / preset")
    t.add_argument("--steps", type=_int, default=None, help="real environment steps (default 100000)")
    t.add_argument("--seed", type=_seed, default=None, help="random seed (default 0)")
    t.add_argument("--seeds", type=_seed_list, default=None, metavar="A,B,...",
                   help="train these seeds side by side in one process (one batched update), each an ordinary "
                        "run in LOGDIR/seed_N; with --resume, continues them")
    t.add_argument("--logdir", default=None, help="run directory to write (required)")
    t.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config field, repeatable (see --help-config); env_kwargs.NAME=VALUE "
                        "passes a constructor argument to the environment")
    t.add_argument("--resume", action="store_true",
                   help="continue the run in --logdir from its latest checkpoint and replay (its saved config "
                        "is kept: the flags it was started with are accepted, a differing one is refused; --steps "
                        "may extend it)")
    t.add_argument("--no-progress", action="store_true",
                   help="one-line summaries instead of the progress bar (the default when stdout is not a terminal)")
    t.add_argument("--wandb", default=None, metavar="PROJECT",
                   help="also log to this Weights & Biases project (pip install 'mamba-rl[wandb]')")
    t.add_argument("--help-config", action="store_true",
                   help="list every config field with the value this run would get (with --env, --preset, --config,"
                        " --set) and exit")
    t.set_defaults(func=_train)


def _add_eval_parser(sub) -> None:
    """`mamba-rl eval`."""
    e = sub.add_parser("eval", help="evaluate a trained run on held-out tasks",
                       description="Evaluate a run's checkpoint on held-out tasks (the actor's mode; --sample-actions: "
                                   "sampled actions) and print"
                                   " mean +- std of the total and per-sub-episode returns; writes a JSON file.")
    e.add_argument("run_dir", help="a run directory written by `mamba-rl train`")
    e.add_argument("--checkpoint", choices=("best", "latest"), default="best", help="which checkpoint (best)")
    e.add_argument("--episodes", type=_int, default=EVAL_EPISODES,
                   help=f"held-out tasks, one meta-episode each ({EVAL_EPISODES})")
    e.add_argument("--seed", type=_seed, default=None,
                   help="seed of the held-out task set (default: the fixed set used during training)")
    e.add_argument("--output", default=None, help="JSON file to write (default RUN_DIR/eval_CHECKPOINT.json, with "
                                                  "--sample-actions RUN_DIR/eval_CHECKPOINT_sampled.json)")
    e.add_argument("--sample-actions", action="store_true",
                   help="score actions sampled from the actor, as the training envs are collected, instead of its "
                        "mode (the paper's and the default)")
    e.add_argument("--show", action="store_true",
                   help="also draw the policy's meta-episode on the first held-out task, as `envs --show` draws the "
                        "scripted one (PNG; for an image env also a GIF of what the agent saw)")
    e.add_argument("--out", default=None, metavar="DIR", help="directory for --show's files (default RUN_DIR/pictures)")
    e.set_defaults(func=_eval)


def _add_plot_parser(sub) -> None:
    """`mamba-rl plot`."""
    pl = sub.add_parser("plot", help="draw learning curves of one or more runs to a PNG",
                        description="Draw the held-out return against real env steps and against wall-clock hours, "
                                    "and the return of each sub-episode, for one or more runs overlaid (from their "
                                    "metrics.jsonl), with the training meta-episodes' return dashed.")
    pl.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run directories written by `mamba-rl train`")
    pl.add_argument("--out", default=None, metavar="FILE.png",
                    help="PNG to write (default RUN_DIR/learning_curves.png; several runs: in their common parent)")
    pl.set_defaults(func=_plot)


def _add_envs_parser(sub) -> None:
    """`mamba-rl envs`."""
    v = sub.add_parser("envs", help="list the environments", description="List environment ids with their "
                       "observation and action spaces and sub-episode length x count (T x K).")
    v.add_argument("--json", action="store_true", help="print JSON instead of a table")
    v.add_argument("--show", metavar="ID", default=None,
                   help="save a picture of the scripted reference policy's meta-episode on one held-out task "
                        "of ID (any id or alias `mamba-rl envs` lists; a physics family needs its extra); prints "
                        "the path and the returns")
    v.add_argument("--output", metavar="FILE", default=None,
                   help="PNG to write with --show (default DIR/ID_meta_episode.png, '/' replaced by '_')")
    v.add_argument("--out", metavar="DIR", default=None,
                   help=f"directory for --show's PNG (default {DEFAULT_PICTURES_DIR})")
    v.add_argument("--seed", type=_seed, default=None,
                   help="seed of the held-out task with --show (default: the task `eval --show` draws a trained "
                        "run on)")
    v.set_defaults(func=_envs)


def _add_bench_parser(sub) -> None:
    """`mamba-rl bench`."""
    b = sub.add_parser("bench", help="throughput benchmark (update time, collection speed, act latency)",
                       description="Measure seconds per training update on the PRN config, env steps/s while "
                                   "collecting with 10 envs, and act latency; writes JSON and a PNG.")
    b.add_argument("--output", default="results/throughput", help="output directory (results/throughput)")
    b.add_argument("--repeats", type=_positive, default=10, help="timed repeats per measurement (10)")
    b.add_argument("--set", action="append", metavar="KEY=VALUE", help="config override, repeatable")
    b.add_argument("--preset", default="mamba", help="config preset (default mamba)")
    b.add_argument("--seeds", type=_seed_list, default=None, metavar="S1,S2,...",
                   help="also time S seeds trained as one batched update for each count S (e.g. 1,4); the "
                        "per-seed speed-up is against the first count")
    b.add_argument("--reference-dir", default=None, metavar="PATH",
                   help="instead: time the paper's own code (a checkout of zoharri/mamba) against mamba-rl's update, "
                        "alternating in one run, and write the ratio")
    b.add_argument("--reference-python", default=None, metavar="PYTHON",
                   help="with --reference-dir: an interpreter with torch, numpy, ruamel.yaml, gym 0.23, opencv "
                        "(default: .venv-reference in the current directory, created on first use)")
    b.add_argument("--env", action="append", default=None, metavar="ID",
                   help="with --reference-dir: PRN, Rooms-3 or EscapeRoom, repeatable (default PRN)")
    b.add_argument("--rounds", type=_positive, default=5,
                   help="with --reference-dir: alternations of 2 updates per side (5)")
    b.set_defaults(func=_bench)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mamba-rl", description="Model-based meta-RL: MAMBA and baselines.")
    sub = parser.add_subparsers(dest="command", required=True)
    parser.commands = sub.choices  # name -> the command's parser
    for add in (_add_train_parser, _add_eval_parser, _add_plot_parser, _add_envs_parser, _add_bench_parser):
        add(sub)
    sweep.add_parser(sub).set_defaults(func=_sweep)
    sweep_eval.add_parser(sub).set_defaults(func=sweep_eval.run_command)
    report_command.add_parser(sub).set_defaults(func=report_command.run_command)
    for name in TRUST_FLAG_COMMANDS:
        parser.commands[name].add_argument(
            "--trust-env-module", action="store_true",
            help="let a 'module:Env-v0' id that a saved run, sweep or --config file names import its module (off: "
                 "only an id given with --env on this command line imports code)")
    return parser


TRUST_FLAG_COMMANDS = ("train", "eval", "evaluate-sweep", "report")


def _grant_env_module_trust(args: argparse.Namespace) -> None:
    """The modules this command may import: those of the 'module:Env-v0' ids typed with --env, or every one with
    --trust-env-module. A run or sweep directory's own files never add to them."""
    typed = getattr(args, "env", None)
    typed = [typed] if isinstance(typed, str) else list(typed or [])
    if not (getattr(args, "trust_env_module", False) or any(":" in env_id for env_id in typed)):
        return  # nothing to trust: the env stack (and JAX) stays unimported
    from mamba_rl.envs.registry import trust_env_module, trust_every_env_module  # the CLI starts without JAX

    for env_id in typed:
        trust_env_module(env_id)
    if getattr(args, "trust_env_module", False):
        trust_every_env_module()


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (what was wrong, and where the options are listed), exit 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (`{self.prog} --help` lists the options)\n")

    def parse_args(self, args=None, namespace=None):
        """As argparse's, but an unknown option is reported by the command it was given to."""
        parsed, extra = self.parse_known_args(args, namespace)
        if extra:
            command = getattr(self, "commands", {}).get(getattr(parsed, "command", None), self)
            command.error(f"unrecognized arguments: {' '.join(extra)}")
        return parsed


def _int(text: str) -> int:
    try:
        number = float(text) if "e" in text.lower() else int(text)  # 1e5 too, but not 1.5e0
        if number != int(number):
            raise ValueError(text)
        return int(number)
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"expected an integer (e.g. 100000 or 1e5), got {text!r}") from None


def _positive(text: str) -> int:
    number = _int(text)
    if number < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return number


MAX_SEED = 2**32 - 1  # JAX keys take 32 bits of a seed


def _seed(text: str) -> int:
    try:
        seed = int(text)
    except ValueError:
        seed = -1
    if not 0 <= seed <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"expected a seed, an integer in 0 .. {MAX_SEED}, got {text!r}")
    return seed


def _seed_list(text: str) -> list[int]:
    try:
        seeds = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integer seeds (e.g. 0,1,2,3), got {text!r}") \
            from None
    if not seeds or len(set(seeds)) != len(seeds) or not all(0 <= seed <= MAX_SEED for seed in seeds):
        raise argparse.ArgumentTypeError(f"expected distinct seeds in 0 .. {MAX_SEED} (e.g. 0,1,2,3), got {text!r}")
    return seeds


def main(argv: list[str] | None = None) -> int:
    """Run one command: 0 when done, 2 for bad input (one line on stderr), 130 when interrupted (SIGINT / SIGTERM;
    training saves `latest` first and prints the command that resumes it)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    try:
        _grant_env_module_trust(args)
        with _sigterm_interrupts():
            return args.func(args)
    except KeyboardInterrupt as interrupt:
        print(_interrupted(interrupt, args, argv), file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (`mamba-rl envs | head`): stop quietly, as a Unix tool does
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the flush at exit then has nowhere to fail
        return 141
    except Exception as error:
        if isinstance(error, OSError) and error.errno in _PATH_ERRNOS:
            print(f"error: {error.filename or 'a path'}: {error.strerror}; choose a shorter or plainer path",
                  file=sys.stderr)
            return 2
        if isinstance(error, OSError) and error.errno in _WRITE_ERRNOS:  # a full disk, a read-only directory
            print(f"error: cannot write {error.filename or 'the run'}: {error.strerror}; free space or fix the "
                  f"permissions, then continue with --resume (what was saved so far is kept)", file=sys.stderr)
            return 2
        if not isinstance(error, _user_errors()):
            raise
        print(f"error: {error}", file=sys.stderr)
        return 2


_WRITE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES)
_PATH_ERRNOS = (errno.ENAMETOOLONG, errno.ELOOP)


@contextlib.contextmanager
def _sigterm_interrupts():
    """SIGTERM interrupts a command as Ctrl-C does (a training loop takes both itself and stops at a safe point)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def invoked_as(program: str | None = None) -> str:
    """How to run this command again: `mamba-rl` where that name on the PATH is this program, else the path it was
    started by (e.g. .venv/bin/mamba-rl, when the venv is not activated)."""
    program = sys.argv[0] if program is None else program
    if Path(program).name != "mamba-rl":  # python -m mamba_rl.cli, or called from Python: the usual name
        return "mamba-rl"
    found = shutil.which("mamba-rl")
    if found is not None and Path(found).resolve() == Path(program).resolve():
        return "mamba-rl"
    return program


def _interrupted(interrupt: KeyboardInterrupt, args: argparse.Namespace, argv: list[str]) -> str:
    """The line an interrupted command ends with; for training, the step reached and the command that resumes."""
    if args.command not in ("train", "sweep"):
        return "interrupted"
    again = argv + (["--resume"] if args.command == "train" and "--resume" not in argv else [])
    command = shlex.join([invoked_as(), *again])
    if hasattr(interrupt, "env_steps"):  # train.TrainingInterrupted: `latest` was saved at that step
        return f"interrupted at step {interrupt.env_steps}; resume with: {command}"
    if args.command == "sweep":
        return f"interrupted; the same command continues the sweep: {command}"
    logdir = Path(args.logdir or ".")
    run_dirs = [logdir] if args.seeds is None else [logdir / f"seed_{seed}" for seed in args.seeds]
    if args.logdir and all((run_dir / "checkpoints" / "latest").is_dir() for run_dir in run_dirs):
        return f"interrupted before 'latest' was saved (the run keeps its last checkpoint); resume with: {command}"
    if args.logdir and any((run_dir / "config.json").exists() for run_dir in run_dirs):
        return f"interrupted before the first checkpoint, nothing to resume: the same command starts it over: {command}"
    return "interrupted before training started; nothing was written"


def _user_errors() -> tuple[type[BaseException], ...]:
    """The errors that say what the user should change (printed without a traceback). The library's own kinds are
    looked up only in modules already imported: one that was never imported raised none (and `plot` needs no
    JAX)."""
    errors: list[type[BaseException]] = [ConfigError, FileNotFoundError, FileExistsError, IsADirectoryError,
                                         NotADirectoryError, PermissionError, ValueError, TypeError]
    for module_name, name in (("mamba_rl.checkpoint", "CheckpointError"),
                              ("mamba_rl.envs.registry", "UserEnvironmentError"),
                              ("mamba_rl.envs.meta", "EnvironmentFault"),
                              ("mamba_rl.run_lock", "RunDirectoryBusy"),
                              ("mamba_rl.replay", "ReplayFileError")):
        module = sys.modules.get(module_name)
        if module is not None:
            errors.append(getattr(module, name))
    return tuple(errors)


if __name__ == "__main__":
    sys.exit(main())
