"""Tests for mamba_rl.checkpoint: round trips, latest/best separation, missing and corrupt checkpoints."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from mamba_rl.checkpoint import CheckpointError, Checkpointer

# A failed Orbax restore can leave a TensorStore callback that fires after its asyncio loop closed;
# it is harmless, and pytest reports it on whichever test happens to run at garbage-collection time.
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


class TinyModel(nnx.Module):
    def __init__(self, rngs: nnx.Rngs):
        self.hidden = nnx.Linear(3, 5, rngs=rngs)
        self.norm = nnx.LayerNorm(5, rngs=rngs)
        self.out = nnx.Linear(5, 2, rngs=rngs)


def make_state(seed: int) -> dict:
    """A training-state-like pytree: NNX params, an Adam state after one update, keys and counters."""
    model = TinyModel(nnx.Rngs(seed))
    params = nnx.to_pure_dict(nnx.state(model, nnx.Param))
    optimizer = optax.chain(optax.clip_by_global_norm(100.0), optax.adam(1e-3))
    opt_state = optimizer.init(params)
    grads = jax.tree.map(lambda p: jnp.full_like(p, 0.1 * (seed + 1)), params)
    _, opt_state = optimizer.update(grads, opt_state, params)
    return {
        "params": params,
        "opt_state": opt_state,
        "raw_key": np.asarray(jax.random.key_data(jax.random.key(seed))),
        "typed_key": jax.random.key(seed + 100),
        "np_rng_state": np.arange(4, dtype=np.uint64) + seed,
        "updates": np.int64(7 + seed),
        "env_steps": 1000 + seed,
    }


def assert_same_tree(actual, expected) -> None:
    assert jax.tree.structure(actual) == jax.tree.structure(expected)
    for a, e in zip(jax.tree.leaves(actual), jax.tree.leaves(expected), strict=True):
        if isinstance(e, jax.Array) and jax.dtypes.issubdtype(e.dtype, jax.dtypes.prng_key):
            assert jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key)
            a, e = jax.random.key_data(a), jax.random.key_data(e)
        assert type(a) is type(e) or (isinstance(a, jax.Array) and isinstance(e, jax.Array))
        np.testing.assert_array_equal(np.asarray(a), np.asarray(e))
        assert np.asarray(a).dtype == np.asarray(e).dtype


def test_round_trip_gives_identical_arrays_and_metadata(tmp_path: Path) -> None:
    state = make_state(0)
    metadata = {"env_steps": 1000, "updates": 7, "eval_return": np.float32(12.5), "config": {"env": "PRN"}}
    checkpointer = Checkpointer(tmp_path / "checkpoints")
    checkpointer.save("latest", step=1000, state=state, metadata=metadata)

    restored, restored_metadata = Checkpointer(tmp_path / "checkpoints").restore("latest", make_state(1))
    assert_same_tree(restored, state)
    assert restored_metadata == {"env_steps": 1000, "updates": 7, "eval_return": 12.5, "config": {"env": "PRN"}}
    assert checkpointer.latest_step("latest") == 1000


def test_restored_nnx_state_loads_into_a_module(tmp_path: Path) -> None:
    model = TinyModel(nnx.Rngs(0))
    checkpointer = Checkpointer(tmp_path)
    checkpointer.save("latest", step=1, state=nnx.to_pure_dict(nnx.state(model)), metadata={})

    other = TinyModel(nnx.Rngs(1))
    restored, _ = checkpointer.restore("latest", nnx.to_pure_dict(nnx.state(other)))
    graphdef, other_state = nnx.split(other)
    nnx.replace_by_pure_dict(other_state, restored)
    other = nnx.merge(graphdef, other_state)
    x = jnp.ones((4, 3))
    np.testing.assert_array_equal(np.asarray(other.out(other.norm(other.hidden(x)))),
                                  np.asarray(model.out(model.norm(model.hidden(x)))))


def test_latest_and_best_are_kept_separately_one_each(tmp_path: Path) -> None:
    checkpointer = Checkpointer(tmp_path)
    best_state = make_state(1)
    checkpointer.save("latest", step=100, state=make_state(0), metadata={"tag": "latest-100"})
    checkpointer.save("best", step=100, state=best_state, metadata={"tag": "best-100"})
    for later in (200, 300):
        checkpointer.save("latest", step=later, state=make_state(later), metadata={"tag": f"latest-{later}"})

    assert checkpointer.latest_step("latest") == 300
    assert checkpointer.latest_step("best") == 100
    restored_best, best_metadata = checkpointer.restore("best", make_state(0))
    assert_same_tree(restored_best, best_state)
    assert best_metadata == {"tag": "best-100"}
    restored_latest, latest_metadata = checkpointer.restore("latest", make_state(0))
    assert_same_tree(restored_latest, make_state(300))
    assert latest_metadata == {"tag": "latest-300"}

    for name in ("latest", "best"):
        step_dirs = [p for p in (tmp_path / name).iterdir() if p.is_dir()]
        assert len(step_dirs) == 1, f"{name}: {step_dirs}"


def test_saving_an_older_step_after_resuming_from_best_is_not_skipped(tmp_path: Path) -> None:
    checkpointer = Checkpointer(tmp_path)
    checkpointer.save("latest", step=500, state=make_state(0), metadata={})
    checkpointer.save("latest", step=200, state=make_state(2), metadata={"resumed": True})
    assert checkpointer.latest_step("latest") == 200
    restored, metadata = checkpointer.restore("latest", make_state(0))
    assert_same_tree(restored, make_state(2))
    assert metadata == {"resumed": True}

    checkpointer.save("latest", step=200, state=make_state(3), metadata={"again": True})  # same step again
    restored, metadata = Checkpointer(tmp_path).restore("latest", make_state(0))
    assert_same_tree(restored, make_state(3))
    assert metadata == {"again": True}


def test_missing_checkpoint_raises_with_directory_in_message(tmp_path: Path) -> None:
    directory = tmp_path / "run" / "checkpoints"
    checkpointer = Checkpointer(directory)
    assert not checkpointer.exists("best")
    assert checkpointer.latest_step("best") is None
    with pytest.raises(CheckpointError, match="no checkpoint 'best'") as info:
        checkpointer.restore("best", make_state(0))
    assert str(directory) in str(info.value)
    assert not directory.exists(), "querying must not create directories"

    checkpointer.save("latest", step=1, state=make_state(0), metadata={})
    assert checkpointer.exists("latest") and not checkpointer.exists("best")
    with pytest.raises(CheckpointError, match="first evaluation"):
        checkpointer.restore("best", make_state(0))


def _corrupt_files(directory: Path, how: str, only_array_data: bool) -> None:
    for path in directory.rglob("*"):
        is_array_data = path.parent.name == "d"  # TensorStore / OCDBT chunk files
        if path.is_file() and path.name != "commit_success.txt" and (is_array_data or not only_array_data):
            data = path.read_bytes()
            path.write_bytes(data[: len(data) // 3] if how == "truncate" else b"\x00garbage\xff" * 7)


@pytest.mark.parametrize("only_array_data", [False, True])
@pytest.mark.parametrize("how", ["truncate", "garbage"])
def test_corrupt_checkpoint_raises_naming_the_path(tmp_path: Path, how: str, only_array_data: bool) -> None:
    Checkpointer(tmp_path).save("best", step=10, state=make_state(0), metadata={"a": 1})
    _corrupt_files(tmp_path / "best", how, only_array_data)
    with pytest.raises(CheckpointError) as info:
        Checkpointer(tmp_path).restore("best", make_state(0))
    message = str(info.value)
    assert str(tmp_path / "best") in message
    assert "--checkpoint latest" in message
    assert len(message) < 1500


def test_structure_mismatch_raises_checkpoint_error(tmp_path: Path) -> None:
    checkpointer = Checkpointer(tmp_path)
    checkpointer.save("latest", step=1, state={"w": np.zeros((2, 3), np.float32)}, metadata={})
    with pytest.raises(CheckpointError, match=str(tmp_path / "latest")):
        checkpointer.restore("latest", {"w": np.zeros((2, 3), np.float32), "extra": np.zeros(1)})


def test_bad_name_and_unserialisable_metadata_fail_before_writing(tmp_path: Path) -> None:
    checkpointer = Checkpointer(tmp_path)
    with pytest.raises(ValueError, match="latest"):
        checkpointer.save("final", step=1, state={"w": np.zeros(1)}, metadata={})  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="JSON"):
        checkpointer.save("latest", step=1, state={"w": np.zeros(1)}, metadata={"f": object()})
    assert not checkpointer.exists("latest")


def test_leftover_temporary_directory_does_not_hide_the_previous_checkpoint(tmp_path: Path) -> None:
    checkpointer = Checkpointer(tmp_path)
    checkpointer.save("latest", step=5, state={"w": np.arange(3.0)}, metadata={"ok": True})
    # What a crash mid-save leaves behind: a half-written temporary step directory.
    half_written = tmp_path / "latest" / "1.orbax-checkpoint-tmp-123"
    (half_written / "state").mkdir(parents=True)
    (half_written / "state" / "_METADATA").write_bytes(b"{trunc")

    fresh = Checkpointer(tmp_path, writer=True)  # the resumed run: it cleans up what the crash left
    restored, metadata = fresh.restore("latest", {"w": np.zeros(3)})
    np.testing.assert_array_equal(restored["w"], np.arange(3.0))
    assert metadata == {"ok": True} and fresh.latest_step("latest") == 5

    fresh.save("latest", step=6, state={"w": np.arange(3.0) + 1}, metadata={})
    restored, _ = Checkpointer(tmp_path).restore("latest", {"w": np.zeros(3)})
    np.testing.assert_array_equal(restored["w"], np.arange(3.0) + 1)
    assert not half_written.exists()


def test_a_reader_leaves_a_save_in_progress_alone_and_the_writer_cleans_up_after_a_crash(tmp_path: Path) -> None:
    Checkpointer(tmp_path, writer=True).save("latest", step=1, state=make_state(0), metadata={})
    in_progress = tmp_path / "latest" / "1.orbax-checkpoint-tmp-1765000000000000"  # Orbax's name for one
    (in_progress / "state").mkdir(parents=True)
    reader = Checkpointer(tmp_path)  # e.g. `mamba-rl eval` while the run trains
    assert reader.latest_step("latest") == 1 and reader.restore("latest", make_state(1))[1] == {}
    reader.close()
    assert in_progress.exists(), "a reader must not delete the writer's save in progress"
    writer = Checkpointer(tmp_path, writer=True)  # a resumed run: what a crash left is removed
    writer.save("latest", step=2, state=make_state(0), metadata={})
    writer.close()
    assert not in_progress.exists()
