"""Tests for seeds trained together (mamba_rl.runs.seeds): seeds trained side by side in one process follow their single-seed runs, each
is an ordinary run directory, a seed that owes no update keeps its state, and the CLI's --seeds."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mamba_rl.checkpoint import Checkpointer
from mamba_rl.cli import main
from mamba_rl.load import load_policy
from mamba_rl.runs.directory import seed_run_dirs
from mamba_rl.runs.loop import RunLoop
from test_train import run_config

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

SEEDS = [0, 1]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("multi_seed")
    config = run_config()
    multi = RunLoop.open([dataclasses.replace(config, seed=s) for s in SEEDS], seed_run_dirs(root / "multi", SEEDS),
                         progress=False)
    try:
        summaries = multi.train()
    finally:
        multi.close()
    single = RunLoop.new(dataclasses.replace(config, seed=1), root / "single_1", progress=False)
    try:
        single_summary = single.train()[0]
    finally:
        single.close()
    return dict(root=root, config=config, multi=multi, summaries=summaries, single=single,
                single_summary=single_summary)


def read_jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def restore(run_dir, agent):
    checkpointer = Checkpointer(run_dir / "checkpoints")
    try:
        return checkpointer.restore("latest", agent.init_state())
    finally:
        checkpointer.close()


@pytest.mark.slow
def test_each_seed_is_an_ordinary_run_directory(runs):
    multi_dir = runs["root"] / "multi"
    base = {k: v for k, v in runs["config"].to_dict().items() if k != "seed"}
    for seed, summary in zip(SEEDS, runs["summaries"]):
        run_dir = multi_dir / f"seed_{seed}"
        saved = json.loads((run_dir / "config.json").read_text())
        assert saved["seed"] == seed and {k: v for k, v in saved.items() if k != "seed"} == json.loads(
            json.dumps(base))
        final = json.loads((run_dir / "eval_final.json").read_text())
        assert final["episodes"] == 4 and final["return_mean"] == summary["return_mean"]
        evals = [r["step"] for r in read_jsonl(run_dir / "metrics.jsonl") if "eval/return_mean" in r]
        assert evals == [100, final["env_steps"]]
        assert load_policy(run_dir, "best").act(np.zeros((3, 4), np.float32), np.ones(3, bool)).shape == (3, 2)


@pytest.mark.slow
def test_a_seed_trained_beside_another_follows_its_single_run(runs):
    """Same keys, replay samples and tasks as alone; only batched-matmul rounding may differ."""
    multi, single = runs["multi"].learner.learners[1], runs["single"].learner
    assert (multi.env_steps, multi.updates) == (single.env_steps, single.updates)
    multi_rows = [r for r in read_jsonl(multi.run_dir / "metrics.jsonl") if "wm/loss" in r]
    single_rows = [r for r in read_jsonl(single.run_dir / "metrics.jsonl") if "wm/loss" in r]
    assert len(multi_rows) == len(single_rows) > 0
    for a, b in zip(multi_rows, single_rows):
        for key in ("wm/loss", "wm/decoder", "wm/dyn_kl", "actor/loss", "critic/loss", "wm/grad_norm"):
            assert a[key] == pytest.approx(b[key], rel=1e-4, abs=1e-6), key
    assert len(multi.replay) == len(single.replay)
    for i in range(len(single.replay)):
        for key, value in single.replay[i].items():
            np.testing.assert_allclose(multi.replay[i][key], value, atol=1e-5, err_msg=key)
    multi_state, _ = restore(multi.run_dir, single.agent)
    single_state, _ = restore(single.run_dir, single.agent)
    for a, b in zip(jax.tree_util.tree_leaves(multi_state), jax.tree_util.tree_leaves(single_state)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
    assert runs["summaries"][1]["return_mean"] == pytest.approx(runs["single_summary"]["return_mean"], abs=1e-3)


@pytest.mark.slow
def test_seeds_differ(runs):
    first, second = runs["multi"].learner.learners
    assert not np.allclose(first.replay[0]["action"], second.replay[0]["action"])
    leaves = zip(jax.tree_util.tree_leaves(first.state.world_model), jax.tree_util.tree_leaves(second.state.world_model))
    assert any(not np.allclose(a, b) for a, b in leaves)


@pytest.mark.slow
def test_a_seed_that_owes_no_update_keeps_its_state(runs):
    multi, single = runs["multi"], runs["single"]
    batches = [t.sample_batch() for t in multi.learner.learners]
    keys = jnp.stack([jax.random.PRNGKey(7), jax.random.PRNGKey(8)])
    copy = lambda tree: jax.tree_util.tree_map(lambda x: jnp.array(x, copy=True), tree)  # noqa: E731 (donated)
    before = copy(multi.learner.state)
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *batches)
    after, metrics = multi.learner.agent.train_step_seeds(copy(multi.learner.state), stacked, keys, jnp.asarray([True, False]))
    for a, b in zip(jax.tree_util.tree_leaves(after), jax.tree_util.tree_leaves(before)):
        np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b[1]))  # seed 1 sat out: bit for bit
    alone, alone_metrics = single.learner.agent.train_step(jax.tree_util.tree_map(lambda x: x[0], copy(before)), batches[0],
                                                   keys[0])
    assert float(metrics["wm/loss"][0]) == pytest.approx(float(alone_metrics["wm/loss"]), rel=1e-5)
    changed = [not np.allclose(a[0], b[0]) for a, b in zip(jax.tree_util.tree_leaves(after.world_model),
                                                           jax.tree_util.tree_leaves(before.world_model))]
    assert any(changed)
    for a, b in zip(jax.tree_util.tree_leaves(after.world_model), jax.tree_util.tree_leaves(alone.world_model)):
        np.testing.assert_allclose(np.asarray(a[0]), np.asarray(b), rtol=1e-4, atol=1e-6)


@pytest.mark.slow
def test_seeds_with_different_configs_are_refused(tmp_path):
    config = run_config()
    with pytest.raises(ValueError, match="batch_size"):
        RunLoop.open([config, dataclasses.replace(config, seed=1, batch_size=3)], seed_run_dirs(tmp_path, [0, 1]),
                     progress=False)
    with pytest.raises(ValueError, match="each seed once"):
        RunLoop.open([config, config], [tmp_path / "a", tmp_path / "b"], progress=False)


@pytest.mark.slow
def test_cli_seeds_trains_each_seed_into_its_own_directory(tmp_path, monkeypatch, capsys):
    import mamba_rl.runs.loop

    seen = []

    def fake_train_seeds(config, seeds, logdir, resume=False, progress=True):
        seen.append((config, seeds, str(logdir), resume))
        return [{"episodes": 4, "return_mean": float(s), "return_std": 0.0} for s in seeds]

    monkeypatch.setattr(mamba_rl.runs.loop, "train_seeds", fake_train_seeds)
    assert main(["train", "--seeds", "3,5", "--steps", "500", "--logdir", str(tmp_path), "--no-progress"]) == 0
    config, seeds, logdir, resume = seen[0]
    assert seeds == [3, 5] and logdir == str(tmp_path) and not resume and config.steps == 500
    out = capsys.readouterr().out
    assert "seed 5" in out and "mean over 2 seeds: 4.00" in out
    assert str(tmp_path / "seed_3") in out.replace("\n", "")


@pytest.mark.slow
def test_cli_seeds_bad_input(tmp_path, capsys):
    assert main(["train", "--seeds", "0,1", "--seed", "2", "--logdir", str(tmp_path)]) == 2
    assert "not both" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["train", "--seeds", "0,zero", "--logdir", str(tmp_path)])
    assert info.value.code == 2 and "comma-separated integer seeds" in capsys.readouterr().err
    assert main(["train", "--seeds", "0,1", "--resume", "--logdir", str(tmp_path)]) == 2
    assert "seed_0 holds no run" in capsys.readouterr().err


@pytest.mark.slow
def test_bench_times_seeds_as_one_batched_update():
    from mamba_rl.bench import measure_seed_scaling

    result = measure_seed_scaling(run_config(), [1, 2], repeats=2)
    assert [row["seeds"] for row in result["rows"]] == [1, 2] and result["sequence_length"] == 21
    for row in result["rows"]:
        assert len(row["update_s_all"]) == 2 and row["update_s_median"] > 0
        assert row["per_seed_s"] == pytest.approx(row["update_s_median"] / row["seeds"])
    assert result["rows"][0]["per_seed_speedup"] == pytest.approx(1.0)
