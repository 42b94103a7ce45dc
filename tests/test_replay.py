"""Tests for mamba_rl.replay: full and chunk sampling, padding, eviction, files on disk, reload."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mamba_rl.replay import MetaEpisodeReplay, ReplayFileError

OBS_DIM = 3
ACTION_DIM = 2


def make_episode(episode_id: int, length: int) -> dict[str, np.ndarray]:
    """An episode whose obs[t] = (episode_id, t, t % 7) so samples reveal where they came from."""
    steps = np.arange(length)
    obs = np.stack([np.full(length, episode_id), steps, steps % 7], axis=-1).astype(np.float32)  # [L, 3]
    action = np.zeros((length, ACTION_DIM), np.float32)  # [L, A]
    action[1:] = np.stack([steps[1:], -steps[1:]], axis=-1)
    is_first = np.zeros(length, bool)
    is_first[0] = True
    is_last = np.zeros(length, bool)
    is_last[-1] = True
    return {
        "obs": obs,
        "action": action,
        "reward": (steps * 0.5 + episode_id).astype(np.float32),
        "is_first": is_first,
        "is_last": is_last,
        "is_terminal": np.zeros(length, bool),
    }


def episode_files(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.suffix == ".npz")


def assert_same_episode(actual: dict, expected: dict) -> None:
    assert set(actual) == set(expected)
    for key in expected:
        np.testing.assert_array_equal(actual[key], expected[key], err_msg=key)
        assert actual[key].dtype == expected[key].dtype


# -------------------------------------------------------------------- sampling


def test_sample_full_starts_at_step_zero_and_keeps_order() -> None:
    replay = MetaEpisodeReplay(None)
    lengths = {0: 50, 1: 80, 2: 120}
    for episode_id, length in lengths.items():
        replay.add(make_episode(episode_id, length))
    batch = replay.sample_full(np.random.default_rng(0), batch_size=32, length=60)

    for key in ("obs", "action", "reward", "is_first", "is_last", "is_terminal", "mask"):
        assert batch[key].shape[:2] == (32, 60), key
    assert batch["obs"].shape == (32, 60, OBS_DIM) and batch["action"].shape == (32, 60, ACTION_DIM)
    assert batch["mask"].dtype == np.float32
    seen_ids = set()
    for row in range(32):
        episode_id = int(batch["obs"][row, 0, 0])
        seen_ids.add(episode_id)
        valid = min(lengths[episode_id], 60)
        expected = make_episode(episode_id, lengths[episode_id])
        for key in expected:
            np.testing.assert_array_equal(batch[key][row, :valid], expected[key][:valid], err_msg=key)
            assert not np.any(batch[key][row, valid:]), f"{key} padding must be zero"
        np.testing.assert_array_equal(batch["mask"][row], np.arange(60) < valid)
        assert batch["is_first"][row, 0]
    assert seen_ids == {0, 1, 2}, "uniform sampling over 32 draws should hit every episode"


def test_sample_full_is_uniform_over_episodes_and_reproducible() -> None:
    replay = MetaEpisodeReplay(None)
    for episode_id, length in enumerate([10, 200, 10, 200]):
        replay.add(make_episode(episode_id, length))
    batch = replay.sample_full(np.random.default_rng(1), batch_size=4000, length=5)
    counts = np.bincount(batch["obs"][:, 0, 0].astype(int), minlength=4)
    assert np.all(np.abs(counts - 1000) < 150), counts  # uniform per episode, not per step
    again = replay.sample_full(np.random.default_rng(1), batch_size=4000, length=5)
    np.testing.assert_array_equal(batch["obs"], again["obs"])


def test_sample_chunks_are_contiguous_windows_inside_one_episode() -> None:
    replay = MetaEpisodeReplay(None)
    lengths = {0: 40, 1: 100, 2: 64}
    for episode_id, length in lengths.items():
        replay.add(make_episode(episode_id, length))
    batch = replay.sample_chunks(np.random.default_rng(2), batch_size=300, length=32)

    starts = []
    for row in range(300):
        obs = batch["obs"][row]  # [32, 3]
        episode_id = int(obs[0, 0])
        start = int(obs[0, 1])
        starts.append((episode_id, start))
        assert np.all(obs[:, 0] == episode_id), "a chunk must come from one episode"
        np.testing.assert_array_equal(obs[:, 1], start + np.arange(32))
        assert start + 32 <= lengths[episode_id], "the chunk must lie inside the episode"
        expected = make_episode(episode_id, lengths[episode_id])
        for key in ("action", "reward", "is_last", "is_terminal"):
            np.testing.assert_array_equal(batch[key][row], expected[key][start : start + 32], err_msg=key)
        np.testing.assert_array_equal(batch["is_first"][row, 1:], expected["is_first"][start + 1 : start + 32])
    assert np.all(batch["is_first"][:, 0]), "is_first is forced at every chunk start"
    assert np.all(batch["mask"] == 1.0)
    # Starts are spread over the whole allowed range, including both ends.
    assert {s for e, s in starts if e == 0} == set(range(40 - 32 + 1))
    starts_in_longest = {s for e, s in starts if e == 1}
    assert min(starts_in_longest) <= 5 and max(starts_in_longest) >= 63


def test_sample_chunks_pads_episodes_shorter_than_the_chunk() -> None:
    replay = MetaEpisodeReplay(None)
    replay.add(make_episode(0, 7))
    batch = replay.sample_chunks(np.random.default_rng(3), batch_size=4, length=10)
    np.testing.assert_array_equal(batch["mask"], np.tile(np.arange(10) < 7, (4, 1)))
    np.testing.assert_array_equal(batch["obs"][:, :7, 1], np.tile(np.arange(7), (4, 1)))
    assert not np.any(batch["obs"][:, 7:]) and not np.any(batch["is_last"][:, 7:])
    assert np.all(batch["is_last"][:, 6])


def test_sample_does_not_alias_stored_data() -> None:
    replay = MetaEpisodeReplay(None)
    episode = make_episode(0, 20)
    replay.add(episode)
    episode["obs"][:] = -1.0  # the caller reusing its buffers must not change the replay
    batch = replay.sample_full(np.random.default_rng(0), 2, 20)
    batch["obs"][:] = 99.0
    np.testing.assert_array_equal(replay[0]["obs"], make_episode(0, 20)["obs"])


def test_sampling_an_empty_replay_raises_clearly() -> None:
    replay = MetaEpisodeReplay(None)
    with pytest.raises(ValueError, match="empty replay"):
        replay.sample_full(np.random.default_rng(0), 2, 10)
    with pytest.raises(ValueError, match="empty replay"):
        replay.sample_chunks(np.random.default_rng(0), 2, 10)


@settings(max_examples=25, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 30), min_size=1, max_size=5),
    length=st.integers(1, 40),
    seed=st.integers(0, 2**16),
)
def test_chunks_always_match_their_source_property(lengths: list[int], length: int, seed: int) -> None:
    replay = MetaEpisodeReplay(None)
    for episode_id, episode_length in enumerate(lengths):
        replay.add(make_episode(episode_id, episode_length))
    batch = replay.sample_chunks(np.random.default_rng(seed), batch_size=8, length=length)
    for row in range(8):
        episode_id, start = int(batch["obs"][row, 0, 0]), int(batch["obs"][row, 0, 1])
        valid = int(batch["mask"][row].sum())
        assert valid == min(length, lengths[episode_id])
        assert start + valid <= lengths[episode_id]
        np.testing.assert_array_equal(batch["obs"][row, :valid, 1], start + np.arange(valid))


# -------------------------------------------------------------------- validation


def test_mismatched_keys_shapes_lengths_and_nans_raise() -> None:
    replay = MetaEpisodeReplay(None)
    replay.add(make_episode(0, 10))

    missing = make_episode(1, 10)
    del missing["is_terminal"]
    with pytest.raises(ValueError, match="keys"):
        replay.add(missing)

    wrong_shape = make_episode(1, 10)
    wrong_shape["obs"] = np.zeros((10, OBS_DIM + 1), np.float32)
    with pytest.raises(ValueError, match="'obs'.*shape"):
        replay.add(wrong_shape)

    ragged = make_episode(1, 10)
    ragged["reward"] = np.zeros(9, np.float32)
    with pytest.raises(ValueError, match="same leading length"):
        replay.add(ragged)

    with_nan = make_episode(1, 10)
    with_nan["reward"][4] = np.nan
    with pytest.raises(ValueError, match="'reward'.*NaN.*\\[4\\]"):
        replay.add(with_nan)

    wrong_kind = make_episode(1, 10)
    wrong_kind["is_first"] = np.zeros(10, np.float32)
    with pytest.raises(ValueError, match="dtype"):
        replay.add(wrong_kind)

    with pytest.raises(ValueError, match="reserved"):
        replay.add({**make_episode(1, 10), "mask": np.ones(10, np.float32)})

    assert replay.num_episodes == 1 and replay.num_steps == 10, "rejected episodes must not be stored"


# -------------------------------------------------------------------- capacity and files


def test_files_are_written_as_episodes_are_added(tmp_path: Path) -> None:
    replay = MetaEpisodeReplay(tmp_path / "replay")
    assert replay.add(make_episode(0, 12)) == 0
    assert episode_files(tmp_path / "replay") == ["00000000-12.npz"]
    replay.add(make_episode(1, 5))
    assert episode_files(tmp_path / "replay") == ["00000000-12.npz", "00000001-5.npz"]
    with np.load(tmp_path / "replay" / "00000001-5.npz") as contents:
        assert_same_episode(dict(contents), make_episode(1, 5))
    assert not [p for p in (tmp_path / "replay").iterdir() if p.suffix != ".npz"], "no temp files left behind"


def test_capacity_evicts_oldest_and_deletes_their_files(tmp_path: Path) -> None:
    replay = MetaEpisodeReplay(tmp_path, capacity_steps=100)
    for episode_id in range(4):
        replay.add(make_episode(episode_id, 30))
    assert replay.episode_indices == [1, 2, 3] and replay.num_steps == 90  # 120 > 100: episode 0 went
    assert episode_files(tmp_path) == ["00000001-30.npz", "00000002-30.npz", "00000003-30.npz"]
    replay.add(make_episode(4, 30))
    assert replay.episode_indices == [2, 3, 4]
    assert replay.num_steps == 90 and replay.num_episodes == 3 and len(replay) == 3
    assert episode_files(tmp_path) == ["00000002-30.npz", "00000003-30.npz", "00000004-30.npz"]

    replay.add(make_episode(5, 250))  # alone over capacity: kept, everything older goes
    assert replay.episode_indices == [5] and replay.num_steps == 250
    assert episode_files(tmp_path) == ["00000005-250.npz"]


def test_reload_reproduces_contents_and_continues_indices(tmp_path: Path) -> None:
    replay = MetaEpisodeReplay(tmp_path, capacity_steps=1000)
    for episode_id, length in enumerate([5, 17, 9]):
        replay.add(make_episode(episode_id, length))

    reloaded = MetaEpisodeReplay.load(tmp_path, capacity_steps=1000)
    assert reloaded.episode_indices == [0, 1, 2]
    assert reloaded.num_steps == replay.num_steps == 31
    for position in range(3):
        assert_same_episode(reloaded[position], replay[position])
    a, b = replay.sample_full(np.random.default_rng(7), 6, 20), reloaded.sample_full(np.random.default_rng(7), 6, 20)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)

    assert reloaded.add(make_episode(3, 4)) == 3
    assert "00000003-4.npz" in episode_files(tmp_path)
    with pytest.raises(ValueError, match="keys"):
        reloaded.add({"obs": np.zeros((3, OBS_DIM), np.float32)})


def test_reload_after_eviction_continues_after_the_highest_index(tmp_path: Path) -> None:
    replay = MetaEpisodeReplay(tmp_path, capacity_steps=20)
    for episode_id in range(5):
        replay.add(make_episode(episode_id, 10))
    reloaded = MetaEpisodeReplay.load(tmp_path, capacity_steps=20)
    assert reloaded.episode_indices == [3, 4]
    assert reloaded.add(make_episode(5, 10)) == 5


def test_reload_with_smaller_capacity_keeps_newest_and_leaves_old_files(tmp_path: Path) -> None:
    replay = MetaEpisodeReplay(tmp_path)
    for episode_id in range(4):
        replay.add(make_episode(episode_id, 10))
    with pytest.warns(UserWarning, match="2 older episode files"):
        reloaded = MetaEpisodeReplay.load(tmp_path, capacity_steps=25)
    assert reloaded.episode_indices == [2, 3]
    assert len(episode_files(tmp_path)) == 4


def test_reload_skips_temp_files_with_a_warning(tmp_path: Path) -> None:
    replay = MetaEpisodeReplay(tmp_path)
    replay.add(make_episode(0, 6))
    # What a crash mid-write leaves: a partial temp file that never got its final name.
    (tmp_path / ".00000001-6.npz.1234.tmp").write_bytes(b"PK\x03\x04partial")
    with pytest.warns(UserWarning, match="temporary replay file"):
        reloaded = MetaEpisodeReplay.load(tmp_path)
    assert reloaded.episode_indices == [0]
    assert reloaded.add(make_episode(1, 6)) == 1


@pytest.mark.parametrize("corruption", ["truncated", "garbage"])
def test_corrupt_file_raises_naming_the_file(tmp_path: Path, corruption: str) -> None:
    replay = MetaEpisodeReplay(tmp_path)
    replay.add(make_episode(0, 6))
    replay.add(make_episode(1, 6))
    broken = tmp_path / "00000001-6.npz"
    data = broken.read_bytes()
    broken.write_bytes(data[: len(data) // 2] if corruption == "truncated" else b"not an npz file at all")
    with pytest.raises(ReplayFileError, match="00000001-6.npz"):
        MetaEpisodeReplay.load(tmp_path)


def test_file_with_mismatched_contents_raises_naming_the_file(tmp_path: Path) -> None:
    replay = MetaEpisodeReplay(tmp_path)
    replay.add(make_episode(0, 6))
    np.savez(tmp_path / "00000001-6.npz", obs=np.zeros((6, OBS_DIM), np.float32))
    with pytest.raises(ReplayFileError, match="00000001-6.npz.*keys"):
        MetaEpisodeReplay.load(tmp_path)
    (tmp_path / "00000001-6.npz").unlink()
    np.savez(tmp_path / "00000001-6.npz", **make_episode(1, 8))
    with pytest.raises(ReplayFileError, match="00000001-6.npz.*length 6"):
        MetaEpisodeReplay.load(tmp_path)


def test_new_replay_refuses_a_directory_with_episodes(tmp_path: Path) -> None:
    MetaEpisodeReplay(tmp_path).add(make_episode(0, 3))
    with pytest.raises(FileExistsError, match="MetaEpisodeReplay.load"):
        MetaEpisodeReplay(tmp_path)
    with pytest.raises(FileNotFoundError):
        MetaEpisodeReplay.load(tmp_path / "missing")


def test_a_failed_write_leaves_no_file_under_a_final_name(tmp_path: Path, monkeypatch) -> None:
    replay = MetaEpisodeReplay(tmp_path)
    replay.add(make_episode(0, 6))

    def crash_mid_write(file, **arrays):
        file.write(b"PK\x03\x04half")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", crash_mid_write)
    with pytest.raises(OSError, match="disk full"):
        replay.add(make_episode(1, 6))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["00000000-6.npz"]
    assert replay.episode_indices == [0]
    monkeypatch.undo()
    assert MetaEpisodeReplay.load(tmp_path).episode_indices == [0]
