"""A MAMBA run stopped at a checkpoint and resumed gives the same metrics.jsonl, bit for bit on CPU, as the run
never stopped (docs/mamba.md, "Determinism and exact resume"): agent state, replay and its sampling stream, the envs' meta-episodes under
way and their task stream, the policy's key and recurrent state, counters, logging windows and clocks."""

from __future__ import annotations

import hashlib
import os
import signal

import numpy as np
import pytest

from mamba_rl.checkpoint import Checkpointer
from mamba_rl.config import make_config
from mamba_rl.envs.meta import MetaEpisodeFn
from mamba_rl.envs.families.prn.env import PointRobotNavigation
from mamba_rl.envs.vector import FunctionalVectorEnv
from mamba_rl.logger import RunLogger, cut_metrics, read_metrics
from mamba_rl.replay import MetaEpisodeReplay
from mamba_rl.runs.dreamer import DreamerLearner
from mamba_rl.runs.loop import RunLoop, train
from mamba_rl.runs.signals import TrainingInterrupted

# PRN meta-episodes of 20 steps in 2 envs end at multiples of 40 env steps; 50 (the stop) and 70 (a checkpoint) fall
# inside one. 2 pretraining updates after the prefill (40 steps), then 0.2 * 300 / 2 = 30. Checkpoints take ~1 s
# each, so only the run that needs them saves them often (the metrics do not depend on it).
TINY = dict(deter=32, hidden=16, stoch=4, classes=4, units=16, encoder_units=32, encoder_layers=1, imag_starts=8,
            wm_indices=8, batch_size=2, bins=31, head_layers=1, env_kwargs={"sub_episode_length": 10,
            "num_sub_episodes": 2}, num_envs=2, prefill_episodes=2, pretrain_updates=2, train_ratio=0.2, steps=300,
            eval_tasks=4, eval_every=120, checkpoint_every=1000, log_every=20, tensorboard=False, seed=5)
CLOCK_KEYS = {"time", "wall_time", "cpu_time", "train/steps_per_second"}  # wall-clock readings, never equal


def config(**overrides):
    return make_config("mamba", "PRN", {**TINY, **overrides})


def metric_rows(run_dir) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in CLOCK_KEYS} for row in read_metrics(run_dir)]


def replay_files(run_dir) -> dict[str, str]:
    return {path.name: hashlib.sha256(path.read_bytes()).hexdigest() for path in sorted((run_dir / "replay").iterdir())}


def updates_after(rows: list[dict], step: int) -> int:
    return max(row["train/updates"] for row in rows) - max(row["train/updates"] for row in rows if row["step"] <= step)


# ----------------------------------------------------------------------------- the pieces

def test_a_functional_env_restored_from_a_snapshot_takes_the_steps_the_original_takes():
    def make(num_envs=3):
        return FunctionalVectorEnv(MetaEpisodeFn(PointRobotNavigation(sub_episode_length=5, num_sub_episodes=2)),
                                   num_envs, 0)

    actions = np.random.default_rng(0).uniform(-1, 1, (40, 3, 2)).astype(np.float32)
    running = make()
    assert running.snapshot() is None  # nothing to save before the first reset
    running.reset()
    for action in actions[:17]:  # part-way through the second meta-episodes
        running.step(action)
    snapshot = running.snapshot()
    restored = make()
    restored.restore_snapshot({key: np.array(value) for key, value in snapshot.items()})
    for action in actions[17:]:  # on through auto-resets, which draw the next tasks
        a, b = running.step(action), restored.step(action)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal([t.goal for t in running.current_tasks()], [t.goal for t in restored.current_tasks()])
    with pytest.raises(ValueError, match="num_envs"):
        make(num_envs=4).restore_snapshot(snapshot)


def episode(length: int) -> dict[str, np.ndarray]:
    flags = np.zeros(length, bool)
    return {"obs": np.arange(length, dtype=np.float32)[:, None], "is_first": flags, "is_last": flags}


def test_a_replay_resumed_at_a_checkpoint_gets_back_the_episodes_it_had_then(tmp_path):
    replay = MetaEpisodeReplay(tmp_path, capacity_steps=20)
    replay.defer_deletes = True
    for _ in range(2):
        replay.add(episode(10))
    at_checkpoint = replay.next_index  # 2: episodes 0 and 1
    replay.add(episode(10))  # evicts episode 0, whose file stays until the next checkpoint
    (tmp_path / ".00000003-10.npz.123.tmp").write_bytes(b"half")  # a write the kill cut short
    assert len(list(tmp_path.glob("*.npz"))) == 3
    with pytest.warns(UserWarning, match="interrupted write"):
        resumed = MetaEpisodeReplay.load(tmp_path, capacity_steps=20, resume_at=at_checkpoint)
    assert resumed.episode_indices == [0, 1] and resumed.next_index == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["00000000-10.npz", "00000001-10.npz"]
    resumed.defer_deletes = True
    resumed.add(episode(10))  # episode 2 again, evicting 0 again
    assert resumed.episode_indices == [1, 2] and (tmp_path / "00000000-10.npz").exists()
    resumed.delete_evicted_files()  # the next checkpoint is saved
    assert sorted(p.name for p in tmp_path.iterdir()) == ["00000001-10.npz", "00000002-10.npz"]


def test_metrics_cut_back_to_a_checkpoint_keep_the_rows_logged_before_it(tmp_path):
    with RunLogger(tmp_path, use_tensorboard=False) as logger:
        logger.log(10, {"a": 1})
        size = logger.size
        logger.log(20, {"a": 2})
    cut_metrics(tmp_path, size)
    assert [row["step"] for row in read_metrics(tmp_path)] == [10]
    cut_metrics(tmp_path, size + 100)  # a file already shorter is left as it is
    assert [row["step"] for row in read_metrics(tmp_path)] == [10]
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


# ----------------------------------------------------------------------------- whole runs

@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("uninterrupted")
    train(config(), run_dir, progress=False)
    return metric_rows(run_dir), replay_files(run_dir)


@pytest.mark.slow
def test_stopped_mid_meta_episode_with_an_update_owed_then_resumed_gives_the_same_metrics(
        uninterrupted, tmp_path, monkeypatch, capsys):
    run_dir = tmp_path / "run"
    real_collect = DreamerLearner.collect

    def collect_then_ctrl_c(self, actions):
        real_collect(self, actions)
        if self.env_steps == 50:  # 5 steps into the second meta-episodes; update 7 is owed
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(DreamerLearner, "collect", collect_then_ctrl_c)
    with pytest.raises(TrainingInterrupted):
        train(config(), run_dir, progress=False)
    monkeypatch.setattr(DreamerLearner, "collect", real_collect)
    with Checkpointer(run_dir / "checkpoints") as checkpointer:
        assert checkpointer.latest_step("latest") == 50
        episodes = checkpointer.restore_extras("latest")["episodes"]
    assert episodes["length"].tolist() == [6, 6]  # the first observation and 5 steps of each env's meta-episode

    capsys.readouterr()
    train(None, run_dir, resume=True, progress="lines")
    assert f"resuming {run_dir} from env step 50 (updates " in capsys.readouterr().out  # said before it goes on
    rows, files = uninterrupted
    resumed = metric_rows(run_dir)
    assert updates_after(rows, 50) >= 20
    assert resumed == rows
    assert replay_files(run_dir) == files


@pytest.mark.slow
def test_killed_after_a_checkpoint_then_resumed_redoes_the_rows_and_meta_episodes_after_it(
        uninterrupted, tmp_path, monkeypatch):
    """A crash some steps after the checkpoint at 70 (mid-meta-episode): the rows and replay files written after it
    are taken back, and the meta-episodes under way at 70 are finished from the saved env state and rows, the
    replay sampled from the saved generator state. Had either been started anew, the replay files (those finished
    at 80 span the checkpoint) or the losses would differ."""
    run_dir = tmp_path / "run"
    real_collect = DreamerLearner.collect

    def collect_then_crash(self, actions):
        if self.env_steps == 110:
            raise RuntimeError("killed")
        real_collect(self, actions)

    monkeypatch.setattr(DreamerLearner, "collect", collect_then_crash)
    with pytest.raises(RuntimeError, match="killed"):
        train(config(checkpoint_every=70), run_dir, progress=False)
    monkeypatch.setattr(DreamerLearner, "collect", real_collect)
    crashed = metric_rows(run_dir)
    assert max(row["step"] for row in crashed) == 100  # rows past the checkpoint, to be logged again
    assert "00000003-21.npz" in replay_files(run_dir)  # finished at 80, after the checkpoint
    with Checkpointer(run_dir / "checkpoints") as checkpointer:
        assert checkpointer.latest_step("latest") == 70

    resumed_trainer = RunLoop.resume(run_dir, progress=False)
    try:
        assert resumed_trainer.env_steps == 70 and resumed_trainer.learner.replay.next_index == 2
        assert sorted(replay_files(run_dir)) == ["00000000-21.npz", "00000001-21.npz"]  # the later ones taken back
        assert max(row["step"] for row in metric_rows(run_dir)) == 60
        resumed_trainer.train()
    finally:
        resumed_trainer.close()
    rows, files = uninterrupted
    assert updates_after(rows, 70) >= 20
    assert replay_files(run_dir) == files
    assert metric_rows(run_dir) == rows
