"""The report's tables and sentences, computed from a loaded sweep: the paper-format returns table, the per-checkpoint
table, the IQM table with its CIs, and whether the 2nd sub-episode beats the 1st."""

from __future__ import annotations

import numpy as np

from mamba_rl.report.document import Cell, Table
from mamba_rl.report.paper import compared_method, paper_number
from mamba_rl.report.stats import iqm_with_ci
from mamba_rl.report.sweep_data import Group, Sweep

def format_steps(steps: float) -> str:
    """1_234_000 -> '1.23M', 45_000 -> '45k', 900 -> '900'."""
    if abs(steps) >= 1e6:
        return f"{steps / 1e6:.3g}M"
    if abs(steps) >= 1e3:
        return f"{steps / 1e3:.3g}k"
    return f"{steps:.0f}"


def steps_spread_text(values: np.ndarray) -> str:
    """Mean ± std of step counts in the mean's unit: '13.0k ± 1.0k', '1.25M ± 0.10M'; the mean alone for one."""
    mean = float(values.mean())
    scale, unit, digits = (1e6, "M", 2) if abs(mean) >= 1e6 else (1e3, "k", 1) if abs(mean) >= 1e3 else (1, "", 0)
    text = f"{mean / scale:.{digits}f}{unit}"
    return text if values.size == 1 else f"{text} ± {values.std() / scale:.{digits}f}{unit}"


def mean_std_text(values: np.ndarray) -> str:
    """'mean ± std' over seeds (population std, ddof=0, as numpy's default); '—' when there are none."""
    if values.size == 0:
        return "—"
    return f"{values.mean():.1f} ± {values.std():.1f}"


def convergence_text(group: Group) -> str:
    """Steps to convergence over the seeds that converged, and how many did."""
    steps = np.array([run.steps_to_convergence for run in group.runs if run.steps_to_convergence is not None],
                     dtype=np.float64)
    counted = f"{steps.size}/{len(group.runs)} seeds"
    if steps.size == 0:
        finals = [run.final_env_steps for run in group.runs if run.final_env_steps is not None]
        within = f" in {format_steps(max(finals))} steps" if finals else ""
        return f"not converged{within} (0/{len(group.runs)} seeds)"
    return f"converged at {steps_spread_text(steps)} steps ({counted})"


def paper_cell(env: str, env_id: str, preset: str) -> Cell:
    number = paper_number(env, preset, env_id)
    if number is None:
        return Cell("—", ["not in the paper"], kind="paper")
    trained = "trained " if number.steps_are_training_length else ""
    if number.steps is None:
        steps = "steps: not given"
    elif number.steps_counted_twice:
        steps = f"{trained}~{format_steps(number.steps)} paper steps (≈{format_steps(number.steps / 2)} real)"
    else:
        steps = f"{trained}~{format_steps(number.steps)} steps"
    return Cell(number.text, [steps], kind="paper")


def _paper_columns(sweep: Sweep) -> list[str]:
    """The sweep's presets compared with one of the paper's methods (those get a paper column)."""
    mapped = compared_method()
    return [preset for preset in sweep.presets if preset in mapped]


def paper_format_table(sweep: Sweep, checkpoint: str | None = None) -> Table:
    """Rows envs, columns presets (with the paper's number beside each where the paper has the method); the
    checkpoint defaults to the sweep's main one (`best`, as the paper)."""
    checkpoint = checkpoint or sweep.main_checkpoint
    with_paper = set(_paper_columns(sweep))
    mapped = compared_method()
    header = ["env"]
    for preset in sweep.presets:
        header.append(f"{preset} (ours)")
        if preset in with_paper:
            header.append(f"paper: {mapped[preset]}")
    rows = []
    for env in sweep.envs:
        row: list[Cell | str] = [env]
        for preset in sweep.presets:
            group = sweep.group(env, preset)
            if group is None:
                row.append(Cell("—", ["not run"]))
            else:
                row.append(Cell(mean_std_text(group.returns(checkpoint)), [convergence_text(group)]))
            if preset in with_paper:
                row.append(paper_cell(env, sweep.env_id(env), preset))
        rows.append(row)
    caption = (f"Ours: mean ± std over seeds of each run's mean return on the held-out tasks, `{checkpoint}` "
               "checkpoint; below it the real env steps to convergence. Paper: its mean ± std over 4 seeds and "
               "its steps to convergence as it counts them.")
    return Table(header, rows, caption)


def checkpoint_table(sweep: Sweep, checkpoint: str) -> Table:
    """Rows envs, columns presets: mean ± std over seeds at ``checkpoint``, the seeds and their final steps."""
    rows = []
    for env in sweep.envs:
        row: list[Cell | str] = [env]
        for preset in sweep.presets:
            group = sweep.group(env, preset)
            if group is None:
                row.append(Cell("—", ["not run"]))
                continue
            steps = [run.checkpoint(checkpoint).get("env_steps") for run in group.runs if run.checkpoint(checkpoint)]
            at = f"at {format_steps(min(steps))}..{format_steps(max(steps))} steps" if steps else "no checkpoint"
            row.append(Cell(mean_std_text(group.returns(checkpoint)), [f"seeds {_seed_list(group)}", at]))
        rows.append(row)
    return Table(["env"] + list(sweep.presets), rows)


def _seed_list(group: Group) -> str:
    return ", ".join(str(seed) for seed in group.seeds)


def iqm_table(sweep: Sweep, checkpoint: str | None = None, resamples: int = 2000, seed: int = 0) -> Table:
    """IQM over seeds with its 95% stratified-bootstrap CI per env and preset, and (with several envs) the IQM of
    scores normalised by the paper's MAMBA number for each env, pooled over envs."""
    checkpoint = checkpoint or sweep.main_checkpoint
    rows = []
    for env in sweep.envs:
        row: list[Cell | str] = [env]
        for preset in sweep.presets:
            group = sweep.group(env, preset)
            scores = group.returns(checkpoint) if group is not None else np.array([])
            row.append(_iqm_cell([scores] if scores.size else [], resamples, seed, digits=1))
        rows.append(row)
    if len(sweep.envs) > 1:
        references = normalisers(sweep)
        row = [Cell("all envs, normalised", [f"by the paper's MAMBA number ({len(references)} of "
                                              f"{len(sweep.envs)} envs)"])]
        for preset in sweep.presets:
            strata = []
            for env, reference in references.items():
                group = sweep.group(env, preset)
                if group is not None and group.returns(checkpoint).size:
                    strata.append(group.returns(checkpoint) / reference)
            row.append(_iqm_cell(strata, resamples, seed, digits=3))
        rows.append(row)
    caption = (f"IQM (interquartile mean) of the seeds' mean returns, `{checkpoint}` checkpoint, with the 95% "
               f"percentile CI of a stratified bootstrap ({resamples} resamples, seed {seed}).")
    return Table(["env"] + list(sweep.presets), rows, caption)


def normalisers(sweep: Sweep) -> dict[str, float]:
    """env -> the paper's MAMBA mean return there, for the sweep's envs that have a nonzero one."""
    references = {}
    for env in sweep.envs:
        number = paper_number(env, "mamba", sweep.env_id(env))
        if number is not None and number.mean != 0.0:
            references[env] = number.mean
    return references


def _iqm_cell(strata, resamples: int, seed: int, digits: int) -> Cell:
    if not strata:
        return Cell("—")
    estimate = iqm_with_ci(strata, resamples=resamples, seed=seed)
    runs = sum(len(stratum) for stratum in strata)
    return Cell(f"{estimate.point:.{digits}f}", [f"95% CI [{estimate.low:.{digits}f}, {estimate.high:.{digits}f}]",
                                                 f"{runs} runs"])


SENTENCE_DIGITS = 1  # decimals of the sub-episode returns in the sentence


def sub_episode_comparison(group: Group, checkpoint: str) -> dict | None:
    """Mean over seeds of sub-episodes 1 and 2, whether 2 beats 1, and in how many seeds; None when the runs have
    fewer than two sub-episodes. "Beats" is judged at the precision the sentence prints (one decimal): 0.43 against
    0.41 reads 0.4 vs 0.4, a tie, not a win."""
    sub = group.sub_returns(checkpoint)
    if sub.shape[0] == 0 or sub.shape[1] < 2:
        return None
    first, second = float(sub[:, 0].mean()), float(sub[:, 1].mean())
    shown = np.round(sub[:, :2], SENTENCE_DIGITS)
    return {"first": first, "second": second,
            "beats": bool(round(second, SENTENCE_DIGITS) > round(first, SENTENCE_DIGITS)),
            "seeds_beating": int((shown[:, 1] > shown[:, 0]).sum()), "seeds": int(sub.shape[0])}


def sub_episode_sentence(sweep: Sweep, env: str, checkpoint: str | None = None) -> str:
    """One sentence: does the 2nd sub-episode's return beat the 1st's for each preset on ``env``?"""
    checkpoint = checkpoint or sweep.main_checkpoint
    results = {}
    for preset in sweep.presets:
        group = sweep.group(env, preset)
        comparison = None if group is None else sub_episode_comparison(group, checkpoint)
        if comparison is not None:
            results[preset] = comparison
    if not results:
        return f"{env}: fewer than two sub-episodes (or no sub-episode returns), nothing to compare."

    def detail(preset: str) -> str:
        c = results[preset]
        return (f"{preset} {c['second']:.{SENTENCE_DIGITS}f} vs {c['first']:.{SENTENCE_DIGITS}f} "
                f"({c['seeds_beating']}/{c['seeds']} seeds)")

    winners = [preset for preset, c in results.items() if c["beats"]]
    losers = [preset for preset, c in results.items() if not c["beats"]]
    if not losers:
        return (f"{env}: yes, the 2nd sub-episode beats the 1st for every preset "
                f"(2nd vs 1st: {'; '.join(detail(p) for p in winners)}).")
    if not winners:
        return (f"{env}: no, the 2nd sub-episode does not beat the 1st for any preset "
                f"(2nd vs 1st: {'; '.join(detail(p) for p in losers)}).")
    return (f"{env}: the 2nd sub-episode beats the 1st for {', '.join(winners)} but not for {', '.join(losers)} "
            f"(2nd vs 1st: {'; '.join(detail(p) for p in winners + losers)}).")
