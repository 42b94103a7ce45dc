"""The paper's table beyond PRN on two cores, one environment at a time, through the project's own commands.

    python benchmarks/paper_table.py run PRN-Wind --out runs/paper_table_prnwind   # sweep, evaluate, report, archive
    python benchmarks/paper_table.py run Reacher-1 --only 2 --out runs/paper_table_reacher1_s1   # one command of it
    python benchmarks/paper_table.py archive runs/paper_table_prnwind              # an evaluated sweep, kept small
    python benchmarks/paper_table.py table                                         # the report over every archive

`run` trains the environment's plan below with `mamba-rl sweep` commands into one directory (run it again to
continue: finished runs are skipped, stopped ones resumed), scores every run's best and latest checkpoints on 1000
held-out tasks with `mamba-rl evaluate-sweep`, writes the sweep's own report (with the trained-policy pictures,
which need the checkpoints) and archives it. `archive` copies what the report reads, without checkpoints or
replay, to benchmarks/results/paper_table/sweeps/<sweep name>/ (`--results` elsewhere): sweep_eval.json, the
sweep's plan and report, and per run config.json, metrics.jsonl, eval_final.json and eval_sweep.json. `table`
writes the report over all archived sweeps (`mamba-rl report DIR DIR ... --out`) to
benchmarks/results/paper_table/report.{md,html} with summary.json (the report's summary rows); its trained-policy
pictures are in each sweep's own report.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results" / "paper_table"
RUN_FILES = ("config.json", "metrics.jsonl", "eval_final.json", "eval_sweep.json")
SWEEP_FILES = ("sweep_plan.json", "sweep_status.json", "sweep_eval.json", "report.md", "report.html",
               "report_summary.json")


def lean(seeds: str, steps: str, hours: float, eval_every: int | None = None) -> list[str]:
    """A `mamba-lean` sweep command (its arguments after --env)."""
    every = [] if eval_every is None else ["--set", f"eval_every={eval_every}"]
    return ["--preset", "mamba-lean", "--seeds", seeds, "--steps", steps, "--set", f"max_hours={hours}", *every]


def rl2(seeds: str, steps: str, hours: float) -> list[str]:
    """An RL2 sweep command (its arguments after --env)."""
    return ["--preset", "rl2", "--seeds", seeds, "--steps", steps, "--set", f"max_hours={hours}"]


# Per environment: the `mamba-rl sweep` commands (their arguments after --env), run one after the other into one
# sweep directory. MAMBA runs the compute-lean preset, RL2 gets at most MAMBA's wall-clock (each run stops at its
# step budget or at max_hours, whichever comes first). Each budget is what fits one 3-hour working session on 2
# cores; docs/results.md ("The paper's table beyond PRN") gives what each reached.
PLANS: dict[str, list[list[str]]] = {
    # MAMBA: PRN's lean budget (500k real steps: 23-33 min a seed here); RL2 (~81k env steps/s on PRN-Wind): 0.4 h
    "PRN-Wind": [lean("0,1", "5e5", 0.75), rl2("0,1", "1e8", 0.4)],
    # MAMBA at the lean train ratio 0.04 (config.PRESET_ENV_DEFAULTS), 0.7 h a seed (~340k real steps; first
    # planned at 0.5 h, raised when seed 0 was still rising there: 43.8, 52.3, 61.2 over its last 50k); RL2: 0.25 h
    "EscapeRoom": [lean("0,1", "4e5", 0.7, 25000), rl2("0,1", "1e8", 0.25)],
    # MAMBA at the lean Rooms settings (train ratio 0.04, horizon schedule over 300k: config.PRESET_ENV_DEFAULTS),
    # 0.6 h a seed (~360k real steps estimated; measured 360k-393k); RL2: 0.25 h
    "Rooms-3": [lean("0,1", "4e5", 0.6, 25000), rl2("0,1", "1e8", 0.25)],
    # Rooms-4 at the same Rooms settings, 0.75 h a seed (the dry-run estimate: 59 min per 400k real steps, so
    # ~300k: the horizon schedule is full at the end); RL2: 0.25 h
    "Rooms-4": [lean("0,1", "4e5", 0.75, 25000), rl2("0,1", "1e8", 0.25)],
    # Rooms-5 and Rooms-6: the same meta-episode of 2 x 100 steps, so Rooms-4's measured pace (375k-400k real steps
    # in 41-45 min) at 0.8 h a seed; RL2: 0.25 h
    "Rooms-5": [lean("0,1", "4e5", 0.8, 25000), rl2("0,1", "1e8", 0.25)],
    "Rooms-6": [lean("0,1", "4e5", 0.8, 25000), rl2("0,1", "1e8", 0.25)],
    # Reacher-1: updates of ~0.7-1 s set the pace (~92-140 real steps/s), so a MAMBA seed takes a session of its own
    # at 1.9 h (~700k real steps), and so does an RL2 seed at the same hours; one command a session with `--only K`
    # into a directory of its own (`table` pools the seeds of several sweeps)
    "Reacher-1": [lean("0,", "1e6", 1.9, 50000), lean("1,", "1e6", 1.9, 50000),
                  rl2("0,", "1e9", 1.9), rl2("1,", "1e9", 1.9)],
}


def mamba_rl(*args: str, cwd: Path | None = None) -> None:
    command = [str(Path(sys.executable).with_name("mamba-rl")), *args]
    print("$", " ".join(command), flush=True)
    subprocess.run(command, check=True, cwd=cwd)


def archive(sweep_dir: Path, results: Path = RESULTS) -> Path:
    """Copy an evaluated sweep's small files to RESULTS/sweeps/<name>; returns the archive directory."""
    if not (sweep_dir / "sweep_eval.json").is_file():
        raise SystemExit(f"error: {sweep_dir} has no sweep_eval.json: run `mamba-rl evaluate-sweep {sweep_dir}`")
    target = results / "sweeps" / sweep_dir.resolve().name
    if target.exists():
        shutil.rmtree(target)
    target.mkdir(parents=True)
    for name in SWEEP_FILES:
        if (sweep_dir / name).is_file():
            shutil.copy2(sweep_dir / name, target / name)
    if (sweep_dir / "report_files").is_dir():
        shutil.copytree(sweep_dir / "report_files", target / "report_files")
    for config in sorted(sweep_dir.glob("*/*/seed_*/config.json")):
        run = config.parent
        (target / run.relative_to(sweep_dir)).mkdir(parents=True)
        for name in RUN_FILES:
            if (run / name).is_file():
                shutil.copy2(run / name, target / run.relative_to(sweep_dir) / name)
    print(f"archived {sweep_dir} -> {target}")
    return target


def table(results: Path = RESULTS) -> None:
    """The report over every archived sweep, and summary.json beside it."""
    sweeps = sorted(path.parent for path in (results / "sweeps").glob("*/sweep_eval.json"))
    if not sweeps:
        raise SystemExit(f"error: no archived sweep under {results / 'sweeps'}: `run` or `archive` one first")
    # from the repository root, so that the report names the archives by their paths in it
    mamba_rl("report", *map(str, sweeps), "--out", str(results / "report"), "--no-pictures",
             cwd=Path(__file__).resolve().parent.parent)
    (results / "report_summary.json").replace(results / "summary.json")  # the name the table's readers look for


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run_parser = sub.add_parser("run", help="sweep, evaluate-sweep, report and archive one environment's plan")
    run_parser.add_argument("env", choices=sorted(PLANS))
    run_parser.add_argument("--out", type=Path, required=True, help="the sweep's directory")
    run_parser.add_argument("--episodes", default="1000", help="held-out tasks per checkpoint (1000)")
    run_parser.add_argument("--only", type=int, metavar="K",
                            help="run only the plan's K-th sweep command (1-based), for a plan longer than a session")
    sub.add_parser("archive", help="archive an evaluated sweep").add_argument("sweep_dir", type=Path)
    sub.add_parser("table", help="the report over every archived sweep")
    parser.add_argument("--results", type=Path, default=RESULTS,
                        help="where the archives and the table go (benchmarks/results/paper_table)")
    args = parser.parse_args()
    if args.command == "run":
        plan = PLANS[args.env]
        if args.only is not None:
            if not 1 <= args.only <= len(plan):
                parser.error(f"--only {args.only}: the {args.env} plan has sweep commands 1 to {len(plan)}")
            plan = [plan[args.only - 1]]
        for sweep in plan:
            mamba_rl("sweep", "--env", args.env, *sweep, "--out", str(args.out), "--no-progress", "--no-estimate")
        mamba_rl("evaluate-sweep", str(args.out), "--episodes", args.episodes, "--no-progress")
        mamba_rl("report", str(args.out))
        archive(args.out, args.results)
        table(args.results)
    elif args.command == "archive":
        archive(args.sweep_dir, args.results)
    else:
        table(args.results)


if __name__ == "__main__":
    main()
