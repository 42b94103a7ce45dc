"""Tests for training runs: the horizon schedule, the update count, and a tiny end-to-end RunLoop run with its
run directory, resume, checkpoint round trip, divergence handling and the errors for bad run directories."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mamba_rl.checkpoint import CheckpointError, Checkpointer
from mamba_rl.config import make_config
from mamba_rl.evaluate import Policy
from mamba_rl.load import load_policy
from mamba_rl.run_setup import make_env
from mamba_rl.runs.display import Display
from mamba_rl.runs.dreamer import compile_ahead, updates_due, wm_horizon
from mamba_rl.runs.learner import TrainingDiverged
from mamba_rl.runs.loop import RunLoop

# A failed Orbax restore can leave a TensorStore callback that fires after its asyncio loop closed.
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

TINY = dict(deter=32, hidden=16, stoch=4, classes=4, units=16, encoder_units=32, encoder_layers=1,
            imag_starts=8, wm_indices=8, batch_size=2, bins=31, head_layers=1)
RUN = dict(env_kwargs={"sub_episode_length": 10, "num_sub_episodes": 2}, num_envs=2, prefill_episodes=2,
           pretrain_updates=2, train_ratio=0.1, steps=200, eval_tasks=4, eval_every=100, checkpoint_every=100,
           log_every=100, tensorboard=False)
K = 2  # sub-episodes per meta-episode
META_LENGTH = 20  # real steps per meta-episode


def run_config(**overrides):
    return make_config("mamba", "PRN", {**TINY, **RUN, **overrides})


# ----------------------------------------------------------------------------- schedule / update count

def test_wm_horizon_schedule():
    c = make_config("mamba", "PRN", {"initial_wm_horizon": 50, "wm_horizon_steps": 200_000, "horizon_bucket": 50})
    full = 301
    assert wm_horizon(c, 0, full) == 50
    # linear growth, rounded up to a multiple of the bucket
    assert wm_horizon(c, 40_000, full) == 150  # 50 + 0.2 * 251 = 100.2 -> 150
    assert wm_horizon(c, 100_000, full) == 200  # 50 + 0.5 * 251 = 175.5 -> 200
    assert wm_horizon(c, 199_000, full) == 300  # 299.7 -> 300
    assert wm_horizon(c, 200_000, full) == full
    assert wm_horizon(c, 10_000_000, full) == full
    lengths = [wm_horizon(c, s, full) for s in range(0, 400_001, 5_000)]
    assert all(a <= b for a, b in zip(lengths, lengths[1:]))
    assert all(n % 50 == 0 or n == full for n in lengths)
    assert len(set(lengths)) <= full // 50 + 1  # a small set of lengths: each compiles once


def test_wm_horizon_initial_rounded_up_to_bucket():
    c = make_config("mamba", "PRN", {"initial_wm_horizon": 30, "wm_horizon_steps": 1000, "horizon_bucket": 50})
    assert wm_horizon(c, 0, 301) == 50
    assert wm_horizon(c, 0, 21) == 21  # never longer than the meta-episode


def test_wm_horizon_no_schedule_is_full_length():
    c = make_config("mamba", "PRN", {"wm_horizon_steps": 0})
    assert wm_horizon(c, 0, 301) == 301
    assert wm_horizon(c, 12345, 301) == 301
    assert wm_horizon(make_config("mamba-no-schedule", "PRN"), 0, 301) == 301


def test_updates_due():
    c = make_config("mamba", "PRN", {"train_ratio": 0.01})
    assert updates_due(c, 0, 3) == 0
    assert updates_due(c, 299, 3) == 0
    assert updates_due(c, 300, 3) == 1
    assert updates_due(c, 3000, 3) == 10
    assert updates_due(c, 100_000, 3) == 333
    c = make_config("mamba", "PRN", {"train_ratio": 0.2})
    assert updates_due(c, 1000, 2) == 100
    assert updates_due(make_config("mamba", "PRN", {"train_ratio": 0.0}), 10**6, 3) == 0


# ----------------------------------------------------------------------------- a tiny end-to-end run

def tree_digest(directory: Path) -> dict[str, str]:
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.rglob("*")) if p.is_file()}


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def base_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("train") / "run"
    config = run_config()
    trainer = RunLoop.new(config, run_dir, progress=False)
    try:
        summary = trainer.train()[0]
    finally:
        trainer.close()
    return dict(run_dir=run_dir, config=config, trainer=trainer, summary=summary,
                digest=tree_digest(run_dir / "checkpoints"))


def restore_onto_agent(base_run, name, run_dir=None):
    checkpointer = Checkpointer(Path(run_dir or base_run["run_dir"]) / "checkpoints")
    try:
        state, meta = checkpointer.restore(name, base_run["trainer"].learner.agent.init_state())
    finally:
        checkpointer.close()
    assert meta["env_steps"] > 0 and int(state.updates) == meta["updates"]
    return state, meta


def copy_run(base_run, tmp_path) -> Path:
    target = tmp_path / "run"
    shutil.copytree(base_run["run_dir"], target)
    return target


@pytest.mark.slow
def test_run_writes_config(base_run):
    saved = json.loads((base_run["run_dir"] / "config.json").read_text())
    assert saved == json.loads(json.dumps(base_run["config"].to_dict()))


@pytest.mark.slow
def test_run_counts_steps_and_updates(base_run):
    trainer, config = base_run["trainer"], base_run["config"]
    assert config.steps <= trainer.env_steps < config.steps + config.num_envs
    assert trainer.updates == config.pretrain_updates + updates_due(config, trainer.env_steps, K)
    assert int(trainer.learner.state.updates) == trainer.updates


@pytest.mark.slow
def test_run_writes_replay_files(base_run):
    files = sorted((base_run["run_dir"] / "replay").glob("*.npz"))
    # 2 envs x 200 steps / 20 steps per meta-episode
    assert len(files) == base_run["trainer"].env_steps // META_LENGTH
    for f in files:
        assert f.name.endswith(f"-{META_LENGTH + 1}.npz")  # H actions, H + 1 observations
    with np.load(files[0]) as episode:
        assert episode["obs"].shape == (META_LENGTH + 1, 4)  # position, reward, time
        assert bool(episode["is_first"][0]) and not episode["is_first"][1:].any()
        assert bool(episode["is_last"][-1])


@pytest.mark.parametrize("terminal", [False, True])
def test_the_meta_episode_end_is_stored_as_terminal_only_when_asked(tmp_path, terminal):
    config = run_config(meta_episode_end_terminal=terminal, prefill_episodes=100, steps=100_000)
    trainer = RunLoop.new(config, tmp_path / "run", progress=False)
    try:
        trainer.learner.start(Display(None, False), lambda *_: None)
        while trainer.learner.replay.num_episodes < 4:  # random prefill actions: nothing compiles
            trainer.learner.collect(trainer.learner.policy_actions())
    finally:
        trainer.close()
    files = sorted((tmp_path / "run" / "replay").glob("*.npz"))
    assert len(files) == 4
    for f in files:
        with np.load(f) as episode:
            assert episode["is_terminal"].tolist() == [False] * META_LENGTH + [terminal]
            assert bool(episode["is_last"][-1])


@pytest.mark.slow
def test_run_writes_checkpoints(base_run):
    checkpointer = Checkpointer(base_run["run_dir"] / "checkpoints")
    try:
        assert checkpointer.exists("latest") and checkpointer.exists("best")
        assert checkpointer.latest_step("latest") == base_run["trainer"].env_steps
    finally:
        checkpointer.close()


@pytest.mark.slow
def test_run_writes_metrics_with_eval_lines(base_run):
    records = read_jsonl(base_run["run_dir"] / "metrics.jsonl")
    evals = [r for r in records if "eval/return_mean" in r]
    assert [r["step"] for r in evals] == [100, base_run["trainer"].env_steps]
    for r in evals:
        assert {"eval/return_std", "eval/sub1_mean", "eval/sub2_mean", "eval/episodes"} <= set(r)
        assert r["eval/episodes"] == 4
    train_lines = [r for r in records if "wm/loss" in r]
    assert train_lines and all(np.isfinite(r["wm/loss"]) for r in train_lines)
    assert all("train/updates" in r for r in train_lines)


@pytest.mark.slow
def test_run_writes_eval_final(base_run):
    final = json.loads((base_run["run_dir"] / "eval_final.json").read_text())
    assert final["env_steps"] == base_run["trainer"].env_steps
    assert final["updates"] == base_run["trainer"].updates
    assert final["episodes"] == 4
    for key in ("return_mean", "return_std", "sub1_mean", "sub1_std", "sub2_mean", "sub2_std"):
        assert np.isfinite(final[key]), key
    assert final["return_mean"] == pytest.approx(final["sub1_mean"] + final["sub2_mean"], abs=1e-6)
    assert final == {"env_steps": final["env_steps"], "updates": final["updates"], **base_run["summary"]}


@pytest.mark.slow
def test_checkpoint_round_trip_gives_identical_actions(base_run):
    trainer = base_run["trainer"]
    loaded = load_policy(base_run["run_dir"], "latest", seed=0)
    for a, b in zip(jax.tree_util.tree_leaves(loaded.state), jax.tree_util.tree_leaves(trainer.learner.state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    in_memory = Policy(trainer.learner.agent, trainer.learner.state, seed=0)
    rng = np.random.default_rng(0)
    for t in range(4):
        obs = rng.normal(size=(4, 4)).astype(np.float32)
        is_first = np.full(4, t == 0)
        actions = loaded.act(obs, is_first)
        assert actions.shape == (4, 2)
        np.testing.assert_array_equal(actions, in_memory.act(obs, is_first))
    # 'best' is a complete checkpoint of the same structure
    restore_onto_agent(base_run, "best")


@pytest.mark.slow
def test_new_run_in_existing_run_dir_raises(base_run):
    before = (base_run["run_dir"] / "config.json").read_text()
    with pytest.raises(FileExistsError, match="already holds a run"):
        RunLoop.new(base_run["config"], base_run["run_dir"], progress=False)
    assert (base_run["run_dir"] / "config.json").read_text() == before


@pytest.mark.slow
def test_resume_continues_steps_replay_and_updates(base_run, tmp_path):
    run_dir = copy_run(base_run, tmp_path)
    old = base_run["trainer"]
    old_replay = tree_digest(run_dir / "replay")
    old_metrics = (run_dir / "metrics.jsonl").read_text()
    trainer = RunLoop.resume(run_dir, 300, progress=False)
    # Same config, same networks: reuse the base run's compiled functions instead of compiling them again
    # (the state they run on is the one this trainer restored from disk).
    trainer.learner.agent.train_step, trainer.learner.agent.act = old.learner.agent.train_step, old.learner.agent.act
    try:
        # starts where the saved run stopped, not at 0
        assert trainer.env_steps == old.env_steps
        assert trainer.updates == old.updates
        assert trainer.config.steps == 300
        assert trainer.learner.replay.num_episodes == len(old_replay)
        for a, b in zip(jax.tree_util.tree_leaves(trainer.learner.state), jax.tree_util.tree_leaves(old.learner.state)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        # Restored arrays are committed to the device, which alone would make jit compile everything again;
        # hand the same values over uncommitted (test speed only).
        trainer.learner.state = jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)), trainer.learner.state)
        summary = trainer.train()[0]
    finally:
        trainer.close()
    assert 300 <= trainer.env_steps < 300 + 2
    assert trainer.updates == base_run["config"].pretrain_updates + updates_due(trainer.config, trainer.env_steps, K)
    assert trainer.updates > old.updates
    new_replay = tree_digest(run_dir / "replay")
    for name, digest in old_replay.items():  # the old episode files are kept unchanged
        assert new_replay.get(name) == digest, name
    added = set(new_replay) - set(old_replay)
    # the partial meta-episodes of the stopped run are dropped; each env completes 50 // 20 new ones
    assert len(added) == 2 * ((300 - old.env_steps) // 2 // META_LENGTH)
    # the new files continue the numbering
    assert min(int(n.split("-")[0]) for n in added) > max(int(n.split("-")[0]) for n in old_replay)
    metrics = (run_dir / "metrics.jsonl").read_text()
    assert metrics.startswith(old_metrics)
    new_records = read_jsonl(run_dir / "metrics.jsonl")[len(read_jsonl(base_run["run_dir"] / "metrics.jsonl")):]
    assert new_records and min(r["step"] for r in new_records) > old.env_steps
    final = json.loads((run_dir / "eval_final.json").read_text())
    assert final["env_steps"] == trainer.env_steps and final["updates"] == trainer.updates
    assert final["return_mean"] == summary["return_mean"]
    checkpointer = Checkpointer(run_dir / "checkpoints")
    try:
        assert checkpointer.latest_step("latest") == trainer.env_steps
    finally:
        checkpointer.close()


@pytest.mark.slow
def test_resume_continues_the_training_task_stream(base_run, tmp_path):
    run_dir = copy_run(base_run, tmp_path)
    _, meta = restore_onto_agent(base_run, "latest", run_dir)
    assert meta["env_rng"] is not None
    trainer = RunLoop.resume(run_dir, progress=False)
    try:
        trainer.learner.env.reset()
        resumed = np.stack([task.goal for task in trainer.learner.env.current_tasks()])
    finally:
        trainer.close()
    config = base_run["config"]
    fresh = make_env(config, config.num_envs, config.seed)
    fresh.reset()
    first = np.stack([task.goal for task in fresh.current_tasks()])
    assert not np.allclose(resumed, first)  # a resumed run does not replay the run's first tasks


@pytest.mark.slow
def test_diverged_update_raises_and_keeps_latest_checkpoint(base_run, tmp_path, monkeypatch):
    run_dir = copy_run(base_run, tmp_path)
    trainer = RunLoop.resume(run_dir, 300, progress=False)
    calls = []

    def diverging_train_step(state, batch, key):
        calls.append(1)
        return state, {"wm/loss": jnp.float32(np.nan), "actor/loss": jnp.float32(0.5),
                       "critic/loss": jnp.float32(np.inf)}

    monkeypatch.setattr(trainer.learner.agent, "train_step", diverging_train_step)
    monkeypatch.setattr(trainer.learner.agent, "act", base_run["trainer"].learner.agent.act)  # same networks, already compiled
    trainer.learner.state = jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)), trainer.learner.state)  # uncommitted
    try:
        with pytest.raises(TrainingDiverged) as info:
            trainer.train()
    finally:
        trainer.close()
    assert len(calls) == 1  # stopped at the first bad update
    message = str(info.value)
    assert "non-finite" in message and "wm/loss" in message and "critic/loss" in message
    assert "actor/loss" not in message
    assert str(run_dir / "checkpoints" / "latest") in message
    assert f"env step {base_run['trainer'].env_steps}" in message
    assert "learning rate" in message
    assert trainer.updates == base_run["trainer"].updates  # the bad update is not counted
    # the last good checkpoint is untouched and restorable
    assert tree_digest(run_dir / "checkpoints") == base_run["digest"]
    checkpointer = Checkpointer(run_dir / "checkpoints")
    try:
        state, meta = checkpointer.restore("latest", trainer.learner.agent.init_state())
    finally:
        checkpointer.close()
    assert meta["env_steps"] == base_run["trainer"].env_steps
    for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(base_run["trainer"].learner.state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_resume_without_checkpoint_starts_the_run_over_with_its_saved_config(tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.json").write_text(json.dumps(run_config().to_dict()))
    (run_dir / "metrics.jsonl").write_text('{"step": 40}\n')
    trainer = RunLoop.resume(run_dir, progress=False)
    try:
        assert trainer.env_steps == 0 and trainer.config == run_config()
        assert "stopped before its first checkpoint" in capsys.readouterr().err
        assert not (run_dir / "metrics.jsonl").exists() or '"step": 40' not in (run_dir / "metrics.jsonl").read_text()
    finally:
        trainer.close()


def test_resume_of_a_directory_without_a_run_raises(tmp_path):
    with pytest.raises(FileNotFoundError, match="config.json"):
        RunLoop.resume(tmp_path / "nothing", progress=False)


def _corrupt(directory: Path) -> int:
    count = 0
    for path in directory.rglob("*"):
        if path.is_file():
            path.write_bytes(b"\x00garbage\xff" * 7)
            count += 1
    return count


@pytest.mark.slow
def test_corrupt_checkpoint_on_resume_names_the_path(base_run, tmp_path):
    run_dir = copy_run(base_run, tmp_path)
    assert _corrupt(run_dir / "checkpoints" / "latest") > 0
    with pytest.raises(CheckpointError) as info:
        RunLoop.resume(run_dir, progress=False)
    assert str(run_dir / "checkpoints" / "latest") in str(info.value)


@pytest.mark.slow
def test_corrupt_checkpoint_on_load_policy_names_the_path(base_run, tmp_path):
    run_dir = copy_run(base_run, tmp_path)
    _corrupt(run_dir / "checkpoints" / "latest")
    with pytest.raises(CheckpointError) as info:
        load_policy(run_dir, "latest")
    assert str(run_dir / "checkpoints" / "latest") in str(info.value)
    assert "--checkpoint best" in str(info.value)
    # the other checkpoint is unaffected
    restore_onto_agent(base_run, "best", run_dir)


def test_compile_ahead_compiles_once_and_the_jitted_call_reuses_it():

    traces = []

    @jax.jit
    def update(x, y):
        traces.append(1)  # runs only when JAX traces (compiles) the function
        return x * 2 + y

    display, compiled = Display(None, False), set()
    args = (jnp.ones(3), jnp.zeros(3))
    compile_ahead(update, args, compiled, display)
    compile_ahead(update, args, compiled, display)  # the same shapes: nothing to do
    assert len(traces) == 1 and len(compiled) == 1
    np.testing.assert_array_equal(update(*args), 2 * np.ones(3))
    assert len(traces) == 1  # the call found the executable compiled ahead
    compile_ahead(update, (jnp.ones(4), jnp.zeros(4)), compiled, display)  # a new batch length compiles anew
    assert len(traces) == 2 and len(compiled) == 2
    compile_ahead(lambda x: x, (jnp.ones(3),), compiled, display)  # a plain function: left alone
    assert len(compiled) == 2
