"""Replay of whole meta-episodes, kept in memory and mirrored to disk, sampled MAMBA- or Dreamer-style.

An episode is a dict of numpy arrays sharing one leading length L (L varies across episodes), e.g.
`obs f32[L, D]`, `action f32[L, A]` (the action that led to this observation; zeros at the first step),
`reward f32[L]`, `is_first bool[L]`, `is_last bool[L]`, `is_terminal bool[L]`. Keys are treated generically;
the first stored episode fixes the key set, trailing shapes and dtypes.

On disk (when a directory is given) each episode is one file `<index:08d>-<length>.npz`, written to a
temporary file in the same directory and then renamed, so a crash never leaves a half file under a final
name. `MetaEpisodeReplay.load` rebuilds the replay from those files for `--resume`.

Sampling:
- `sample_full` (MAMBA): whole meta-episodes from their first step, cut to a prefix length.
- `sample_chunks` (Dreamer): random windows inside episodes.
Both pad short episodes with zeros at the end and add `mask f32[B, length]` (1 valid, 0 padding);
`sample_batch` gives either as the world model's training `Batch`.

Collection: `begin` starts the N training envs' meta-episodes, `add_steps` appends one vector-env step to them
and stores each one that ends; `under_way_snapshot` / `restore_under_way` save and restore the meta-episodes
still under way, for a resume that continues exactly.
"""

from __future__ import annotations

import hashlib
import io
import re
import warnings
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mamba_rl.atomic_file import write_atomically
from mamba_rl.dreamer.world_model import Batch
from mamba_rl.envs.observations import Observation, from_replay_fields, take, to_replay_fields, vector_part
from mamba_rl.envs.vector import StepBatch

MASK_KEY = "mask"
_EPISODE_FILE = re.compile(r"^(?P<index>\d{8,})-(?P<length>\d+)\.npz$")
_TEMP_SUFFIX = ".tmp"

Episode = dict[str, np.ndarray]


class ReplayFileError(RuntimeError):
    """An episode file on disk cannot be read or does not match the replay's episodes."""


@dataclass(frozen=True)
class _Field:
    """What every stored episode must have under one key."""

    trailing_shape: tuple[int, ...]
    dtype: np.dtype


@dataclass(frozen=True)
class _StoredEpisode:
    index: int
    length: int
    arrays: Episode  # read-only arrays [length, ...]
    file: tuple[int, str] | None = None  # (size, digest) of its file on disk


def episode_file_name(index: int, length: int) -> str:
    return f"{index:08d}-{length}.npz"


class MetaEpisodeReplay:
    """Whole meta-episodes in memory (and on disk when `directory` is set), evicted oldest-first.

    `capacity_steps` bounds the total number of stored steps; the episode just added is never evicted,
    even when it alone exceeds the capacity. With `defer_deletes` set, an evicted episode's file stays on disk
    until `delete_evicted_files` (after a checkpoint: a run resumed from the one before still finds it).
    """

    def __init__(self, directory: str | Path | None, capacity_steps: int = 1_000_000):
        if capacity_steps <= 0:
            raise ValueError(f"capacity_steps must be positive, got {capacity_steps}")
        self.directory = None if directory is None else Path(directory)
        self.capacity_steps = int(capacity_steps)
        self._episodes: list[_StoredEpisode] = []
        self._fields: dict[str, _Field] | None = None
        self._num_steps = 0
        self._next_index = 0
        self.defer_deletes = False
        self._evicted_files: list[Path] = []
        if self.directory is not None:
            existing = _list_episode_files(self.directory) if self.directory.is_dir() else []
            if existing:
                raise FileExistsError(
                    f"replay directory {self.directory} already holds {len(existing)} episode files; "
                    f"use MetaEpisodeReplay.load(...) to resume from them, or choose an empty directory"
                )
            self.directory.mkdir(parents=True, exist_ok=True)

    # ---------------------------------------------------------------- size

    @property
    def num_episodes(self) -> int:
        return len(self._episodes)

    @property
    def num_steps(self) -> int:
        """Sum of the lengths of the stored episodes."""
        return self._num_steps

    @property
    def nbytes(self) -> int:
        """Bytes of the stored arrays in memory (bounded by `capacity_steps` times one step's bytes)."""
        return sum(array.nbytes for episode in self._episodes for array in episode.arrays.values())

    def __len__(self) -> int:
        return len(self._episodes)

    @property
    def episode_indices(self) -> list[int]:
        """File indices of the stored episodes, oldest first."""
        return [episode.index for episode in self._episodes]

    @property
    def next_index(self) -> int:
        """Index the next added episode will get."""
        return self._next_index

    def __getitem__(self, position: int) -> Episode:
        """The stored episode at `position` (0 = oldest), as read-only arrays."""
        return dict(self._episodes[position].arrays)

    # ---------------------------------------------------------------- adding

    def add(self, episode: Mapping[str, np.ndarray]) -> int:
        """Stores one episode (and writes its file); returns its index. Evicts the oldest beyond capacity."""
        arrays, length = self._validate(episode, source="episode")
        index = self._next_index
        file = None
        if self.directory is not None:
            path = self.directory / episode_file_name(index, length)
            _write_episode_atomically(path, arrays)
            file = _file_digest(path.read_bytes())  # just written: read back from the page cache
        self._store(_StoredEpisode(index, length, arrays, file))
        self._next_index = index + 1
        self._evict_beyond_capacity()
        return index

    def _store(self, stored: _StoredEpisode) -> None:
        for array in stored.arrays.values():
            array.flags.writeable = False
        self._episodes.append(stored)
        self._num_steps += stored.length

    def _evict_beyond_capacity(self) -> None:
        num_evicted = 0
        while self._num_steps > self.capacity_steps and len(self._episodes) - num_evicted > 1:
            evicted = self._episodes[num_evicted]
            self._num_steps -= evicted.length
            num_evicted += 1
            if self.directory is not None:
                self._evicted_files.append(self.directory / episode_file_name(evicted.index, evicted.length))
        del self._episodes[:num_evicted]
        if not self.defer_deletes:
            self.delete_evicted_files()

    def delete_evicted_files(self) -> None:
        """Delete the files of the episodes evicted so far (held back while `defer_deletes` is set)."""
        for path in self._evicted_files:
            path.unlink(missing_ok=True)
        self._evicted_files = []

    def _validate(self, episode: Mapping[str, np.ndarray], source: str) -> tuple[Episode, int]:
        """Checks one episode against the first stored one; returns its arrays (copied) and length."""
        if not isinstance(episode, Mapping) or not episode:
            raise ValueError(f"{source}: an episode must be a non-empty dict of arrays, got {type(episode).__name__}")
        if MASK_KEY in episode:
            raise ValueError(f"{source}: key {MASK_KEY!r} is reserved (sampling adds it)")
        arrays = {str(key): np.array(value) for key, value in episode.items()}  # copies

        lengths = {key: (array.shape[0] if array.ndim else None) for key, array in arrays.items()}
        if any(length is None for length in lengths.values()) or len(set(lengths.values())) != 1:
            raise ValueError(f"{source}: all arrays need the same leading length L, got lengths {lengths}")
        length = next(iter(lengths.values()))
        if length == 0:
            raise ValueError(f"{source}: episodes must have at least one step")

        if self._fields is None:
            fields = {key: _Field(array.shape[1:], array.dtype) for key, array in arrays.items()}
        else:
            fields = self._fields
            if set(arrays) != set(fields):
                raise ValueError(
                    f"{source}: keys {sorted(arrays)} differ from the stored episodes' keys {sorted(fields)}"
                )
            for key, array in arrays.items():
                expected = fields[key]
                if array.shape[1:] != expected.trailing_shape:
                    raise ValueError(
                        f"{source}: {key!r} has per-step shape {array.shape[1:]}, "
                        f"the stored episodes have {expected.trailing_shape}"
                    )
                if array.dtype != expected.dtype:
                    if not np.can_cast(array.dtype, expected.dtype, casting="same_kind"):
                        raise ValueError(
                            f"{source}: {key!r} has dtype {array.dtype}, the stored episodes have {expected.dtype}"
                        )
                    arrays[key] = array.astype(expected.dtype)

        for key, array in arrays.items():
            if np.issubdtype(array.dtype, np.inexact) and not np.all(np.isfinite(array)):
                bad_steps = np.unique(np.nonzero(~np.isfinite(array))[0])
                raise ValueError(
                    f"{source}: {key!r} holds NaN or infinite values at steps {bad_steps[:10].tolist()}; "
                    f"check the environment / wrapper that produced it"
                )
        self._fields = fields
        return arrays, length

    # ---------------------------------------------------------------- the files, for an exact resume

    def file_manifest(self) -> dict[str, list]:
        """{file name: [size, digest]} of the stored episodes' files (saved with each checkpoint)."""
        return {episode_file_name(e.index, e.length): list(e.file) for e in self._episodes if e.file is not None}

    def manifest_differences(self, manifest: dict[str, list], before_index: int | None = None) -> list[str]:
        """How the loaded files differ from a checkpoint's `file_manifest` (files with an index below
        `before_index` only: later ones are collected again): 'N missing (NAME, ...)', 'N changed (...)',
        'N not in the checkpoint (...)'; [] when they are the same."""
        loaded = {name: value for name, value in self.file_manifest().items()
                  if before_index is None or int(name.split("-")[0]) < before_index}
        kinds = (("missing", sorted(set(manifest) - set(loaded))),
                 ("changed", sorted(n for n in set(manifest) & set(loaded) if list(manifest[n]) != loaded[n])),
                 ("not in the checkpoint", sorted(set(loaded) - set(manifest))))
        return [f"{len(names)} {kind} ({', '.join(names[:3])}{', ...' if len(names) > 3 else ''})"
                for kind, names in kinds if names]

    # ---------------------------------------------------------------- loading

    @classmethod
    def load(cls, directory: str | Path, capacity_steps: int = 1_000_000,
             resume_at: int | None = None) -> MetaEpisodeReplay:
        """Rebuilds a replay from the episode files in `directory`, in index order; new adds continue the numbering.

        Only the newest episodes that fit `capacity_steps` are loaded; older files are left on disk untouched.
        Temporary files from an interrupted write are skipped with a warning.
        resume_at: the replay's `next_index` when the checkpoint a run resumes from was saved. The files from that
        index on are deleted (the resumed run collects those meta-episodes again, under the same indices), so are
        temporary files, and older files beyond the capacity (evicted, their deletion held back) go at the next
        `delete_evicted_files`.
        """
        directory = Path(directory)
        if not directory.is_dir():
            raise FileNotFoundError(f"replay directory {directory} does not exist; nothing to resume from")
        files = _episode_files_to_resume(directory, resume_at)
        # Keep the newest files that fit, by the lengths in their names (checked against the data below).
        first_kept, kept_steps = len(files), 0
        while first_kept > 0 and (kept_steps + files[first_kept - 1][1] <= capacity_steps or first_kept == len(files)):
            first_kept -= 1
            kept_steps += files[first_kept][1]
        if first_kept > 0 and resume_at is None:
            warnings.warn(
                f"{first_kept} older episode files in {directory} exceed capacity_steps={capacity_steps} "
                f"and are not loaded (left on disk)",
                stacklevel=2,
            )

        replay = cls(None, capacity_steps)
        replay.directory = directory  # set after construction: the constructor refuses non-empty directories
        replay._next_index = files[-1][0] + 1 if files else 0
        if resume_at is not None:
            replay._next_index = resume_at
            replay._evicted_files = [path for _, _, path in files[:first_kept]]
        for index, length, path in files[first_kept:]:
            arrays, file = _read_episode_file(path)
            try:
                arrays, actual_length = replay._validate(arrays, source=f"replay file {path}")
            except ValueError as error:
                raise ReplayFileError(str(error)) from error
            if actual_length != length:
                raise ReplayFileError(
                    f"replay file {path}: its name says length {length} but it holds {actual_length} steps; "
                    f"move the file out of {directory} and resume again"
                )
            replay._store(_StoredEpisode(index, length, arrays, file))
        return replay

    # ---------------------------------------------------------------- collection

    def begin(self, obs: Observation, action_dim: int) -> None:
        """Start a meta-episode in each of the N envs from their first observations `obs` [N, ...]."""
        self._under_way = _UnderWay(len(vector_part(obs)), action_dim)
        for i in range(self._under_way.num_envs):
            self._under_way.start(i, take(obs, i))

    def add_steps(self, step: StepBatch, actions: np.ndarray, is_terminal: np.ndarray) -> list[float]:
        """One step of the N envs: `actions` f32[N, A] led to `step`; is_terminal bool[N]. An env that only returned
        a first observation (an auto-reset) starts a new meta-episode; each meta-episode that ends is stored.
        Returns the returns of the meta-episodes that ended, in env order."""
        finished = []
        for i in range(self._under_way.num_envs):
            if step.is_first[i]:
                self._under_way.start(i, take(step.obs, i))
                continue
            episode = self._under_way.append(i, take(step.obs, i), actions[i], step.reward[i], step.is_last[i],
                                             is_terminal[i])
            if episode is not None:
                self.add(episode)
                finished.append(float(episode["reward"].sum()))  # the first entry's reward is 0
        return finished

    def under_way_snapshot(self, obs: Observation, max_length: int) -> dict[str, np.ndarray]:
        """The meta-episodes under way as arrays [N, max_length, ...] (zero-padded past each env's `length`)."""
        return self._under_way.snapshot(self._under_way.first_row(take(obs, 0)), max_length)

    def restore_under_way(self, arrays: dict[str, np.ndarray], obs: Observation) -> None:
        """The meta-episodes of an `under_way_snapshot`, with `obs` the envs' current observations."""
        self._under_way.restore(arrays, self._under_way.first_row(take(obs, 0)))

    def sample_batch(self, rng: np.random.Generator, batch_size: int, length: int, sampling: str) -> Batch:
        """A training batch [B, length]: whole meta-episodes from their start (sampling="full", MAMBA) or windows
        inside them ("chunks", Dreamer)."""
        sample = self.sample_full if sampling == "full" else self.sample_chunks
        data = sample(rng, batch_size, length)
        obs = jax.tree_util.tree_map(jnp.asarray, from_replay_fields(data))
        return Batch(obs=obs, action=jnp.asarray(data["action"]), reward=jnp.asarray(data["reward"]),
                     is_first=jnp.asarray(data["is_first"]), is_terminal=jnp.asarray(data["is_terminal"]),
                     mask=jnp.asarray(data["mask"]))

    # ---------------------------------------------------------------- sampling

    def _empty_batch(self, batch_size: int, length: int) -> Episode:
        assert self._fields is not None
        batch = {
            key: np.zeros((batch_size, length, *field.trailing_shape), field.dtype)
            for key, field in self._fields.items()
        }
        batch[MASK_KEY] = np.zeros((batch_size, length), np.float32)
        return batch

    def _check_can_sample(self, batch_size: int, length: int) -> None:
        if not self._episodes:
            raise ValueError("cannot sample from an empty replay: collect at least one episode first")
        if batch_size <= 0 or length <= 0:
            raise ValueError(f"batch_size and length must be positive, got {batch_size} and {length}")

    def sample_full(self, rng: np.random.Generator, batch_size: int, length: int) -> Episode:
        """B episodes uniformly (with replacement), each from its first step, cut / zero-padded to `length`.

        Returns arrays `[B, length, ...]` for every key, plus `mask f32[B, length]`.
        """
        self._check_can_sample(batch_size, length)
        chosen = rng.integers(0, len(self._episodes), size=batch_size)  # [B]
        return self._gather(chosen, np.zeros(batch_size, np.int64), length)

    def sample_chunks(self, rng: np.random.Generator, batch_size: int, length: int) -> Episode:
        """B windows of `length` steps: an episode uniformly, then a uniform start keeping the window inside it.

        Episodes shorter than `length` are taken from their start and zero-padded (see `mask`).
        """
        self._check_can_sample(batch_size, length)
        chosen = rng.integers(0, len(self._episodes), size=batch_size)  # [B]
        episode_lengths = np.array([self._episodes[i].length for i in chosen])  # [B]
        starts = rng.integers(0, np.maximum(episode_lengths - length, 0) + 1)  # [B], each in [0, L - length]
        batch = self._gather(chosen, starts, length)
        if "is_first" in batch:
            # The world model starts each chunk from its initial recurrent state, so the chunk's first step
            # must be marked as a start; otherwise the model would treat the fresh state as a continuation.
            batch["is_first"][:, 0] = True
        return batch

    def _gather(self, chosen: np.ndarray, starts: np.ndarray, length: int) -> Episode:
        batch = self._empty_batch(len(chosen), length)
        for row, (position, start) in enumerate(zip(chosen, starts, strict=True)):
            stored = self._episodes[position]
            stop = min(start + length, stored.length)
            for key, array in stored.arrays.items():
                batch[key][row, : stop - start] = array[start:stop]
            batch[MASK_KEY][row, : stop - start] = 1.0
        return batch


class _UnderWay:
    """The rows of the N meta-episodes under way, until each ends."""

    def __init__(self, num_envs: int, action_dim: int):
        self.num_envs, self.action_dim = num_envs, action_dim
        self.rows: list[list[dict[str, np.ndarray]]] = [[] for _ in range(num_envs)]

    def first_row(self, obs: Observation) -> dict:
        return dict(**to_replay_fields(obs), action=np.zeros(self.action_dim, np.float32), reward=np.float32(0.0),
                    is_first=True, is_last=False, is_terminal=False)

    def start(self, i: int, obs: Observation) -> None:
        self.rows[i] = [self.first_row(obs)]

    def snapshot(self, example_row: dict, max_length: int) -> dict[str, np.ndarray]:
        lengths = np.array([len(rows) for rows in self.rows], np.int32)
        arrays = {"length": lengths}
        for key, example in example_row.items():
            example = np.asarray(example)
            padded = np.zeros((len(self.rows), max_length, *example.shape), example.dtype)
            for i, rows in enumerate(self.rows):
                for t, row in enumerate(rows):
                    padded[i, t] = row[key]
            arrays[key] = padded
        return arrays

    def restore(self, arrays: dict[str, np.ndarray], example_row: dict) -> None:
        """Numpy scalars and arrays of the dtypes the rows had, their keys in the order of `example_row` (a
        checkpoint gives them back sorted; the replay files keep the order)."""
        keys = list(example_row)
        self.rows = [[{key: arrays[key][i, t] for key in keys} for t in range(int(length))]
                     for i, length in enumerate(arrays["length"])]

    def append(self, i: int, obs, action, reward, is_last, is_terminal) -> Episode | None:
        self.rows[i].append(dict(**to_replay_fields(obs), action=action, reward=np.float32(reward), is_first=False,
                                 is_last=bool(is_last), is_terminal=bool(is_terminal)))
        if not is_last:
            return None
        rows, self.rows[i] = self.rows[i], []
        episode = {key: np.stack([r[key] for r in rows]) for key in rows[0]}
        episode["obs"] = episode["obs"].astype(np.float32)
        episode["action"] = episode["action"].astype(np.float32)
        episode["reward"] = episode["reward"].astype(np.float32)
        return episode


# -------------------------------------------------------------------- files


def _episode_files_to_resume(directory: Path, resume_at: int | None) -> list[tuple[int, int, Path]]:
    """The episode files of `directory` as [(index, length, path)] sorted by index, temporary files skipped with a
    warning; with `resume_at`, the temporary files and the files from index `resume_at` on are deleted first."""
    for leftover in sorted(directory.glob(f"*{_TEMP_SUFFIX}")):
        warnings.warn(f"skipping temporary replay file {leftover} (an interrupted write)", stacklevel=3)
        if resume_at is not None:  # the writer resuming: nobody else is writing it
            leftover.unlink()
    files = _list_episode_files(directory)
    if resume_at is None:
        return files
    for index, _, path in files:
        if index >= resume_at:
            path.unlink()
    return [file for file in files if file[0] < resume_at]


def _list_episode_files(directory: Path) -> list[tuple[int, int, Path]]:
    """Episode files in `directory` as (index, length, path), sorted by index; other files are ignored."""
    files = []
    for path in directory.iterdir():
        match = _EPISODE_FILE.match(path.name)
        if match and path.is_file():
            files.append((int(match["index"]), int(match["length"]), path))
    files.sort()
    return files


def _write_episode_atomically(path: Path, arrays: Episode) -> None:
    # uint8 images compress well (large flat areas) and dominate an image env's episode; vectors do not
    save = np.savez_compressed if any(a.dtype == np.uint8 for a in arrays.values()) else np.savez
    write_atomically(path, lambda file: save(file, **arrays))  # its temporary file ends in _TEMP_SUFFIX


def _file_digest(data: bytes) -> tuple[int, str]:
    return len(data), hashlib.blake2b(data, digest_size=8).hexdigest()


def _read_episode_file(path: Path) -> tuple[Episode, tuple[int, str]]:
    """The episode's arrays and its file's (size, digest)."""
    try:
        data = path.read_bytes()
        with np.load(io.BytesIO(data), allow_pickle=False) as contents:
            return {key: contents[key] for key in contents.files}, _file_digest(data)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as error:
        raise ReplayFileError(
            f"cannot read replay file {path} ({type(error).__name__}: {error}); it may be truncated or corrupt. "
            f"Move it out of {path.parent} and resume again (the resume then cannot be exact), or start a new run"
        ) from None
