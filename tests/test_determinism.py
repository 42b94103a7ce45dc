"""The same seed and config twice on CPU give the same metrics.jsonl, row for row (docs/mamba.md, "Determinism and exact resume")."""

import pytest

from mamba_rl.config import make_config
from mamba_rl.logger import read_metrics
from mamba_rl.runs.loop import train

TINY = dict(deter=32, hidden=16, stoch=4, classes=4, units=16, encoder_units=32, encoder_layers=1, imag_starts=8,
            wm_indices=8, batch_size=2, bins=31, head_layers=1, env_kwargs={"sub_episode_length": 10,
            "num_sub_episodes": 2}, num_envs=2, prefill_episodes=2, pretrain_updates=2, train_ratio=0.2, steps=300,
            eval_tasks=4, eval_every=100, checkpoint_every=100, log_every=20, tensorboard=False)
CLOCK_KEYS = {"time", "wall_time", "cpu_time", "train/steps_per_second"}  # wall-clock readings, never equal


def metric_rows(run_dir) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in CLOCK_KEYS} for row in read_metrics(run_dir)]


@pytest.mark.slow
def test_the_same_seed_twice_gives_identical_metrics_and_another_seed_does_not(tmp_path):
    runs = {}
    for name, seed in (("a", 3), ("b", 3), ("other", 4)):
        train(make_config("mamba", "PRN", {**TINY, "seed": seed}), tmp_path / name, progress=False)
        runs[name] = metric_rows(tmp_path / name)
    updates = [row["train/updates"] for row in runs["a"] if "wm/loss" in row]
    assert updates and updates[-1] >= 20  # the rows cover every update of the run (2 pretraining + 30)
    assert runs["a"] == runs["b"]
    assert runs["a"] != runs["other"]
