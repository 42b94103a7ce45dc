"""What a training run shows and logs while it runs: the compile message, an ETA that leaves compile time out,
one-line summaries when stdout is not a terminal, the budget check, and the training meta-episode return in
metrics.jsonl and TensorBoard."""

from __future__ import annotations

import json
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from mamba_rl import train as train_function
from mamba_rl.config import ConfigError, make_config
from mamba_rl.replay import MetaEpisodeReplay
from mamba_rl.runs.display import LINE_EVERY_S, Display
from mamba_rl.runs.dreamer import check_budget, planned_updates, prefill_steps

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


class FakeClock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def fake_trainer(steps: int = 10_000) -> SimpleNamespace:
    config = SimpleNamespace(steps=steps, env_id="PRN", preset="mamba")
    return SimpleNamespace(config=config, planned_steps=steps, env_steps=0, updates=0, last_eval=None,
                           recent_return=None)


@pytest.fixture
def clock(monkeypatch):
    """The display's clock, moved by hand."""
    clock = FakeClock()
    monkeypatch.setattr(sys.modules["mamba_rl.runs.display"], "time", SimpleNamespace(monotonic=clock, time=time.time))
    return clock


def test_eta_leaves_the_compile_out_and_starts_after_the_first_update(clock, capsys):
    trainer = fake_trainer(10_000)
    with Display(trainer, "lines") as display:
        trainer.env_steps = 1_000  # the fast random prefill: no ETA from it
        clock.now += 1.0
        display.refresh()
        assert display.eta() is None
        display.compiling(first=True, batch_length=301)
        clock.now += 100.0
        display.compiled(100.0)
        trainer.updates = 1
        display.refresh()  # the first update has finished: the speed is measured from here
        clock.now += 20.0  # 10 s of training, then a 10 s re-compile for a new horizon
        trainer.env_steps = 2_000
        display.compiled(10.0)
        assert display.speed() == pytest.approx(1_000 / 10.0)
        assert display.eta() == pytest.approx(8_000 / 100.0)
    out = capsys.readouterr().out
    assert "compiling the update for batch length 301, ~1-2 min the first time" in out
    assert "update compiled in 100 s" in out


def test_eta_after_a_resume_comes_from_this_process_alone(clock, capsys):
    # resumed at 400k of 500k after hours of training: the ETA is the 100k left at this session's own speed, not
    # the run's whole history (a long first session would make it far too long) nor its compile
    trainer = fake_trainer(500_000)
    trainer.env_steps, trainer.updates = 400_000, 2_666
    with Display(trainer, "lines") as display:
        assert display.eta() is None  # no update of this process yet
        display.compiling(first=True)
        clock.now += 30.0
        display.compiled(30.0)
        trainer.updates += 1
        display.refresh()
        clock.now += 50.0
        trainer.env_steps += 5_000
        assert display.eta() == pytest.approx(95_000 / 100.0)


def test_lines_come_every_period_and_after_each_evaluation(clock, capsys):
    trainer = fake_trainer(10_000)
    with Display(trainer, "lines") as display:
        capsys.readouterr()
        clock.now += LINE_EVERY_S / 2
        display.refresh()
        assert capsys.readouterr().out == ""  # too soon
        trainer.env_steps, trainer.updates, trainer.recent_return = 3_000, 10, 4.25
        clock.now += LINE_EVERY_S
        display.refresh()
        line = capsys.readouterr().out.strip()
        assert line.startswith("steps 3,000/10,000 | updates 10 |") and "train return 4.2" in line
        assert "eval -" in line
        trainer.last_eval = 12.5  # an evaluation: a line at once
        clock.now += 1.0
        display.refresh()
        assert "eval 12.5" in capsys.readouterr().out
        display.refresh()
        assert capsys.readouterr().out == ""  # the same evaluation is not reported twice
    assert capsys.readouterr().out.startswith("steps 3,000/10,000")  # a last line at the end


def test_progress_true_without_a_terminal_gives_lines_and_false_gives_nothing(capsys):
    assert Display(fake_trainer(), True).mode == "lines"  # pytest's captured stdout is not a terminal
    display = Display(fake_trainer(), False)
    with display:
        display.compiling(first=True)
        display.refresh(force=True)
    assert display.mode == "off" and capsys.readouterr().out == ""
    with pytest.raises(ValueError, match="'lines'"):
        Display(fake_trainer(), "bars")


# ----------------------------------------------------------------------------- the budget

def test_prefill_and_planned_updates_follow_the_loop():
    config = make_config("mamba", "PRN", {"steps": 100_000})
    assert prefill_steps(config, 10, 300) == 9_000  # 25 meta-episodes, 10 at a time: 3 rounds of 3,000
    assert planned_updates(config, 10, 300, 3) == int(0.01 * 100_000 / 3)
    assert planned_updates(make_config("mamba", "PRN", {"steps": 8_990}), 10, 300, 3) == 0
    assert planned_updates(make_config("mamba", "PRN", {"steps": 8_991}), 10, 300, 3) == 30  # runs to 9,000
    assert planned_updates(make_config("mamba", "PRN", {"steps": 9_000, "pretrain_updates": 5}), 10, 300, 3) == 35


def test_check_budget_refuses_only_budgets_without_updates():
    check_budget(make_config("mamba", "PRN", {"steps": 12_000}), 10, 300, 3)
    with pytest.raises(ConfigError, match=r"--steps 3,000 ends inside the random prefill.*--steps 12,000 or more"):
        check_budget(make_config("mamba", "PRN", {"steps": 3_000}), 10, 300, 3)
    with pytest.raises(ConfigError, match="no update would ever run"):
        check_budget(make_config("mamba", "PRN", {"train_ratio": 0.0}), 10, 300, 3)


# ----------------------------------------------------------------------------- the training return

TINY = dict(deter=32, hidden=16, stoch=4, classes=4, units=16, encoder_units=32, encoder_layers=1, imag_starts=8,
            wm_indices=8, batch_size=2, bins=31, head_layers=1, num_envs=2, prefill_episodes=2, pretrain_updates=1,
            train_ratio=0.1, steps=120, eval_tasks=2, eval_every=10_000, checkpoint_every=10_000, log_every=40,
            env_kwargs={"sub_episode_length": 5, "num_sub_episodes": 2})


@pytest.mark.slow
def test_training_episode_return_is_logged_to_metrics_and_tensorboard(tmp_path, capsys):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = tmp_path / "run"
    train_function(make_config("mamba", "PRN", {**TINY, "tensorboard": True}), run_dir, progress=True)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    logged = [r for r in rows if "train/episode_return" in r]
    assert [r["step"] for r in logged] == [40, 80, 120]
    # every training meta-episode (2 x 5 steps; 120 steps in all) is counted once, in order
    replay = MetaEpisodeReplay.load(run_dir / "replay", 10_000)
    returns = [float(replay[i]["reward"].sum()) for i in range(replay.num_episodes)]
    assert sum(r["train/episodes"] for r in logged) == len(returns) == 12
    start = 0
    for row in logged:
        count = row["train/episodes"]
        assert row["train/episode_return"] == pytest.approx(np.mean(returns[start:start + count]), abs=1e-6)
        start += count
    events = EventAccumulator(str(run_dir / "tb"))
    events.Reload()
    scalars = events.Scalars("train/episode_return")
    assert [s.step for s in scalars] == [40, 80, 120]
    assert [s.value for s in scalars] == pytest.approx([r["train/episode_return"] for r in logged], abs=1e-5)
    out = capsys.readouterr().out  # not a terminal: one-line summaries, the last at the end
    assert "compiling the update" in out and "steps 120/120 | updates" in out


@pytest.mark.parametrize("width", [80, 100, 120, 140])
def test_the_bar_reads_whole_at_every_terminal_width(width, clock):
    import io
    import re

    from rich.console import Console

    screen = io.StringIO()
    console = Console(file=screen, width=width, force_terminal=True, color_system=None)
    trainer = fake_trainer(500_000)
    with Display(trainer, True, console=console) as display:
        display.compiling(first=True, batch_length=301)
        display.compiled(60.0)
        trainer.updates, trainer.env_steps = 1, 250_000
        display.refresh(force=True)
        clock.now += 100.0
        trainer.updates, trainer.env_steps, trainer.last_eval, trainer.recent_return = 2_000, 500_000, 158.1, 159.2
        display.status("final evaluation")
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", screen.getvalue())  # cursor moves
    last = [line for line in text.replace("\r", "\n").splitlines() if "st" in line][-1]
    assert len(last) <= width and "…" not in last, last
    assert "500,000/500,000 st" in last and "eval   158.1" in last and "ret   159.2" in last and "eta" in last
    assert ("upd   2000" in last) == (width >= 100)
