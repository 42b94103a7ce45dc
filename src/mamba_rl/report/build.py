"""Assemble the sweep report: PREFIX.md (images in PREFIX_files/), a self-contained PREFIX.html, and its table as
data, PREFIX_summary.json (`summary.py`)."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from mamba_rl.report import figures
from mamba_rl.report.document import Block, Bullets, Heading, Image, Paragraph, Table, render_html, render_markdown
from mamba_rl.report.paper import paper_number, preset_to_method, step_note, transcription_notes
from mamba_rl.report.summary import summary_rows
from mamba_rl.report.sweep_data import Sweep, load_sweeps
from mamba_rl.report.tables import (
    checkpoint_table,
    iqm_table,
    normalisers,
    paper_format_table,
    sub_episode_sentence,
)



@dataclass(frozen=True)
class ReportFiles:
    markdown: Path
    html: Path
    images: Path  # the folder of the Markdown's PNGs
    summary: Path  # the table as JSON rows


def _file_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", text)


def header_blocks(sweep: Sweep) -> list[Block]:
    index = sweep.index
    hashes = sweep.task_set_hashes()
    hash_items = []
    for env, values in hashes.items():
        if len(values) == 1:
            hash_items.append(f"{env}: `{values[0]}` (every run)")
        elif values:
            hash_items.append(f"{env}: {len(values)} different task sets: " + ", ".join(f"`{v}`" for v in values)
                              + " (the runs were not scored on the same tasks)")
        else:
            hash_items.append(f"{env}: no task-set hash recorded")
    runs = sum(len(group.runs) for group in sweep.groups)
    return [
        Heading(f"Sweep report: {sweep.name}", 1),
        Bullets([
            f"Sweep director{'ies' if len(sweep.roots) > 1 else 'y'}: "
            + ", ".join(f"`{shown_path(root)}`" for root in sweep.roots),
            f"Report written: {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}; sweep evaluated: "
            f"{index.get('created', 'unknown')}",
            f"Held-out evaluation: {index.get('episodes', '?')} episodes (one meta-episode per task) per run and "
            f"checkpoint, held-out seed {index.get('held_out_seed', '?')}",
            f"{runs} runs in {len(sweep.groups)} (env, preset) groups: envs {', '.join(sweep.envs)}; presets "
            f"{', '.join(sweep.presets)}; {len(sweep.skipped)} skipped",
        ]),
        Paragraph("Held-out task-set hashes (runs with the same hash were scored on the same tasks):"),
        Bullets(hash_items),
    ]


def shown_path(path: Path) -> Path:
    """A directory as a report names it: relative to the working directory when below it (so a report committed
    with its sweep names no machine's paths), else absolute."""
    path = path.resolve()
    try:
        return path.relative_to(Path.cwd().resolve())
    except ValueError:
        return path


def results_blocks(sweep: Sweep, resamples: int) -> list[Block]:
    missing = sorted(set(preset_to_method()) - set(sweep.presets))
    blocks: list[Block] = [
        Heading("Returns in the paper's Table 1 format"),
        Paragraph(f"Each of our cells: mean ± std over seeds (population std) of the runs' mean total return on the "
                  f"held-out tasks with the `{sweep.main_checkpoint}` checkpoint (the paper tests 'the best model seen "
                  "during evaluation' on 1000 held-out tasks); below it the steps to convergence in real env steps, "
                  "mean ± std over the seeds that converged. Beside it, greyed: the paper's number for the same "
                  "method and env, with its steps as the paper counts them (about twice the real env steps for "
                  "MAMBA and Dreamer, see the notes)."),
        paper_format_table(sweep),
        Heading("Best and latest checkpoints", 3),
        Paragraph("`best`: the checkpoint with the highest return in the training-time evaluations (when those used "
                  "the same held-out tasks, its score here is optimistically biased); `latest`: the final one."),
    ]
    for checkpoint in sweep.checkpoints:
        blocks += [Heading(checkpoint, 4), checkpoint_table(sweep, checkpoint)]
    blocks += [
        Heading("Interquartile mean with 95% confidence intervals"),
        Paragraph("rliable's convention: the IQM cuts floor(n/4) of the n scores from each end and averages the rest "
                  "(with 2 or 3 seeds that is the plain mean; with 4 the middle two). The CI is the 2.5..97.5 "
                  "percentile interval of the IQM over stratified-bootstrap resamples: runs resampled with "
                  "replacement within each env. With few seeds the CIs are coarse."),
        iqm_table(sweep, resamples=resamples),
    ]
    if len(sweep.envs) > 1:
        references = normalisers(sweep)
        left_out = [env for env in sweep.envs if env not in references]
        text = ("Across envs, each run's score is divided by the paper's MAMBA mean return on that env ("
                + ", ".join(f"{env}: {value:.1f}" for env, value in references.items()) + "), then pooled")
        text += f"; left out (no paper MAMBA number): {', '.join(left_out)}." if left_out else "."
        if not references:
            text = "No env of this sweep has a paper MAMBA number, so the IQM is per env only."
        blocks.append(Paragraph(text))
    else:
        blocks.append(Paragraph("One env only: the IQM is per env (no normalisation across envs)."))
    if missing:
        blocks.append(Paragraph("Paper methods without a run here (their presets were not in the sweep): "
                                + ", ".join(f"{preset_to_method()[p]} (`{p}`)" for p in missing)
                                + "."))
    return blocks


def curve_blocks(sweep: Sweep, images: Path) -> list[Block]:
    blocks: list[Block] = [
        Heading("Learning curves"),
        Paragraph("The held-out return of the training-time evaluations against real env steps (left) and "
                  "wall-clock hours (right). Each seed's curve is interpolated onto a common grid over the range "
                  "every seed reached; line: mean over seeds, band: min..max over seeds; dashed: the paper's final "
                  "number for that method (the paper's x axis would be about twice ours for MAMBA and Dreamer). "
                  "Where one method's runs are more than 10 times longer than another's, the x axis is "
                  "logarithmic (linear below a tenth of the shortest range), so that the short runs stay visible."),
    ]
    for env in sweep.envs:
        path = figures.learning_curves(sweep, env, images / f"curves_{_file_name(env)}.png")
        blocks.append(Image(path, f"{env} learning curves") if path else Paragraph(f"{env}: no curve recorded."))
    return blocks


def sub_episode_blocks(sweep: Sweep, images: Path) -> list[Block]:
    blocks: list[Block] = [
        Heading("Return per sub-episode"),
        Paragraph(f"As the paper's Figure 4: the mean return in each sub-episode of the meta-episode (`"
                  f"{sweep.main_checkpoint}` checkpoint), mean over seeds with the std over seeds as error bar. A 2nd "
                  "sub-episode that beats the 1st means the agent used what it found in the 1st."),
    ]
    path = figures.sub_episode_bars(sweep, images / "sub_episodes.png", sweep.main_checkpoint)
    if path is not None:
        blocks.append(Image(path, "return per sub-episode"))
    blocks.append(Bullets([sub_episode_sentence(sweep, env) for env in sweep.envs]))
    return blocks


def picture_blocks(sweep: Sweep, images: Path, pictures: bool) -> list[Block]:
    blocks: list[Block] = [Heading("Meta-episode pictures")]
    if not pictures:
        return blocks + [Paragraph("Not drawn (`--no-pictures`).")]
    checkpoint = sweep.main_checkpoint
    blocks.append(Paragraph("For each env, on one task (the first of the held-out set): the scripted reference "
                            "policy (as `mamba-rl envs --show ID` draws it), then the best seed of each method "
                            f"(`{checkpoint}` checkpoint, as `mamba-rl eval RUN --show` draws it); sub-episode 1 in "
                            "red, 2 in green, 3 in blue."))
    from mamba_rl.viz.rooms_belief import rooms_env  # JAX: only when pictures are drawn

    beliefs: list[Block] = []
    for env in sweep.envs:
        path, why = figures.meta_episode_picture(sweep.env_id(env), images / f"meta_episode_{_file_name(env)}.png")
        blocks.append(Image(path, f"{env} scripted meta-episode", f"{env}: scripted reference policy") if path
                      else Paragraph(f"{env}: no picture ({why})."))
        is_rooms = rooms_env(sweep.env_id(env)) is not None
        for preset in sweep.presets:
            group = sweep.group(env, preset)
            if group is None:
                continue
            name = f"{_file_name(env)}_{_file_name(preset)}.png"
            (path, caption), belief = figures.trained_pictures(
                sweep, group, checkpoint, images / f"policy_{name}", images / f"belief_{name}" if is_rooms else None)
            blocks.append(Image(path, f"{env} {preset} meta-episode", caption) if path
                          else Paragraph(f"{env}, {preset}: no trained-policy picture ({caption})."))
            if belief is not None:
                path, caption = belief
                beliefs.append(Image(path, f"{env} {preset} belief", caption) if path
                               else Paragraph(f"{env}, {preset}: no belief picture ({caption})."))
    return blocks + belief_blocks(checkpoint, beliefs)


def belief_blocks(checkpoint: str, beliefs: list[Block]) -> list[Block]:
    """The Rooms envs' belief pictures under their heading (the paper's Figure 2); nothing without Rooms."""
    if not beliefs:
        return []
    return [
        Heading("What the world model believes (Rooms)"),
        Paragraph(f"As the paper's Figure 2, for the best seed of each method (`{checkpoint}` checkpoint) on the "
                  "meta-episode pictures' task: at the marked steps of one meta-episode, the reward the world model "
                  "predicts on arriving at each cell, read through the prior along the shortest path from the "
                  "agent's cell (green: a goal expected, red: the step penalty; gold squares: the true goals; blue: "
                  "the path so far in this sub-episode). Below: the prediction at the agent's own cell against the "
                  "reward it received."),
        *beliefs,
    ]


def shown_paper_notes(sweep: Sweep) -> list[str]:
    """The notes of the paper numbers this report shows (e.g. where the paper's label looks wrong)."""
    notes = []
    for env in sweep.envs:
        for preset in sweep.presets:
            number = paper_number(env, preset, sweep.env_id(env))
            if number is not None and number.note:
                notes.append(f"{number.method} on {env}: {number.note}.")
    return notes


def notes_blocks(sweep: Sweep) -> list[Block]:
    skipped = sweep.skipped
    blocks: list[Block] = [
        Heading("Definitions and notes"),
        Bullets([
            f"Convergence: {sweep.index.get('convergence') or 'not defined in sweep_eval.json'}",
            f"Step counts: {step_note()}",
        ]),
        Heading("The paper's numbers", 3),
        Paragraph("Transcribed from the paper's LaTeX into `mamba_rl/report/paper_numbers.json` (Table 1, the "
                  "appendix's tables and the visual-domain paragraph)."),
        Bullets(transcription_notes() + shown_paper_notes(sweep)),
        Heading("Skipped runs"),
    ]
    if skipped:
        blocks.append(Table(["run", "reason"], [[str(s.get("run_dir", "?")), str(s.get("reason", ""))]
                                                for s in skipped], numeric=False))
    else:
        blocks.append(Paragraph("None: every run directory found was evaluated."))
    return blocks


def build_report(sweep_dir: str | Path | list[str | Path], out_prefix: str | Path | None = None,
                 pictures: bool = True, resamples: int = 2000) -> ReportFiles:
    """Write PREFIX.md, PREFIX_files/*.png, PREFIX.html and PREFIX_summary.json (default PREFIX:
    SWEEP_DIR/report) from SWEEP_DIR/sweep_eval.json; SweepEvalMissing when the sweep has not been evaluated.
    A list of sweep directories gives one report over all their runs (`load_sweeps`; PREFIX then required)."""
    dirs = [Path(d) for d in sweep_dir] if isinstance(sweep_dir, (list, tuple)) else [Path(sweep_dir)]
    if out_prefix is None and len(dirs) > 1:
        raise ValueError("a report over several sweeps needs an output prefix (--out PATH_PREFIX)")
    sweep = load_sweeps(dirs)
    prefix = Path(out_prefix) if out_prefix is not None else dirs[0] / "report"
    files = ReportFiles(prefix.with_name(prefix.name + ".md"), prefix.with_name(prefix.name + ".html"),
                        prefix.with_name(prefix.name + "_files"), prefix.with_name(prefix.name + "_summary.json"))
    files.images.mkdir(parents=True, exist_ok=True)
    blocks = (header_blocks(sweep) + results_blocks(sweep, resamples) + curve_blocks(sweep, files.images)
              + sub_episode_blocks(sweep, files.images) + picture_blocks(sweep, files.images, pictures)
              + notes_blocks(sweep))
    files.markdown.write_text(render_markdown(blocks, files.markdown.parent), encoding="utf-8")
    files.html.write_text(render_html(blocks, f"Sweep report: {sweep.name}"), encoding="utf-8")
    files.summary.write_text(json.dumps(summary_rows(sweep), indent=1) + "\n", encoding="utf-8")
    return files
