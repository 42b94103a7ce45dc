"""Run checkpoints: exactly one `latest` and one `best` training state, saved atomically with Orbax.

Layout under the checkpoint directory (usually `RUN/checkpoints`)::

    latest/<save_number>/state      the pytree (Orbax StandardSave)
    latest/<save_number>/metadata   JSON: {"step": ..., "metadata": {...}}
    latest/<save_number>/extras     optional: a dict of numpy arrays restored as saved, without a template
    best/<save_number>/...

Each name has its own `orbax.checkpoint.CheckpointManager` with `max_to_keep=1`. Orbax writes a new
checkpoint into a temporary directory and renames it when complete, and deletes the previous one only
afterwards, so a crash mid-save leaves the previous checkpoint of that name restorable.

The Orbax step is a save counter, not the training step: Orbax silently skips a save whose step is not
above the newest one, which would happen after resuming from `best` (an older step) and saving `latest`.
The training step is kept in the metadata and returned by `latest_step`.

The state is any pytree of jax arrays, numpy arrays and numeric scalars (e.g. Flax NNX state as
`nnx.to_pure_dict(nnx.state(model))`, Optax states, RNG keys, counters). Typed jax PRNG keys are stored as their
raw key data and rebuilt on restore.
"""

from __future__ import annotations

import errno
import json
import shutil
from pathlib import Path
from typing import Any, Literal

import jax
import numpy as np
import orbax.checkpoint as ocp

CheckpointName = Literal["latest", "best"]
CHECKPOINT_NAMES: tuple[str, ...] = ("latest", "best")
_MAX_DETAIL_CHARS = 400


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable, or does not match the expected state structure."""


def _is_prng_key(leaf: Any) -> bool:
    return isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key)


def _to_storable(leaf: Any) -> Any:
    """Maps one state leaf to something Orbax's StandardSave / StandardRestore accept."""
    if _is_prng_key(leaf):
        return jax.random.key_data(leaf)
    if isinstance(leaf, (np.generic, bool, int, float)):
        # Orbax rejects numpy scalars in restore templates; 0-d arrays round-trip.
        return np.asarray(leaf)
    return leaf


def _from_storable(restored: Any, template_leaf: Any) -> Any:
    """Inverse of `_to_storable`, guided by the template leaf's type."""
    if _is_prng_key(template_leaf):
        return jax.random.wrap_key_data(restored, impl=jax.random.key_impl(template_leaf))
    if isinstance(template_leaf, np.generic):
        return type(template_leaf)(np.asarray(restored))
    if isinstance(template_leaf, (bool, int, float)):
        return type(template_leaf)(np.asarray(restored).item())
    return restored


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (np.ndarray, jax.Array)):
        return np.asarray(value).tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"checkpoint metadata value {value!r} of type {type(value).__name__} is not JSON-serialisable")


class Checkpointer:
    """Saves and restores the `latest` and `best` checkpoints of one run.

    Saves are synchronous: when `save` returns, the checkpoint is on disk and restorable.
    """

    def __init__(self, directory: str | Path, writer: bool = False):
        """writer: this process trains the run, and removes the half-written saves a crash left behind; a reader
        (`eval`, a sweep's status, a report, while the run may still be training elsewhere) never touches them,
        since one may be the writer's save in progress."""
        self.directory = Path(directory).absolute()
        self.writer = writer
        self._managers: dict[str, ocp.CheckpointManager] = {}

    # ---------------------------------------------------------------- managers

    def _check_name(self, name: str) -> None:
        if name not in CHECKPOINT_NAMES:
            raise ValueError(f"checkpoint name must be one of {CHECKPOINT_NAMES}, got {name!r}")

    def _name_directory(self, name: str) -> Path:
        return self.directory / name

    def _manager(self, name: str) -> ocp.CheckpointManager:
        """Manager for `name`, created (with its directory) on first use."""
        if name not in self._managers:
            options = ocp.CheckpointManagerOptions(
                max_to_keep=1,
                enable_async_checkpointing=False,
                create=True,
                cleanup_tmp_directories=self.writer,  # the writer removes half-written saves left by a crash
            )
            self._managers[name] = ocp.CheckpointManager(
                self._name_directory(name), options=options, item_names=("state", "metadata", "extras")
            )
        return self._managers[name]

    def _drop_manager(self, name: str) -> None:
        """Closes the manager of `name` after a failure, so a later call starts from a clean one."""
        manager = self._managers.pop(name, None)
        if manager is not None:
            try:
                manager.close()
            except Exception:  # noqa: BLE001 - already reporting the original failure
                pass

    def _newest_save_number(self, name: str) -> int | None:
        """Orbax step of the newest complete checkpoint of `name`, without creating directories."""
        if not self._name_directory(name).is_dir():
            return None
        try:
            manager = self._manager(name)
            manager.reload()
            return manager.latest_step()
        except Exception as error:  # noqa: BLE001 - any failure here means an unreadable directory
            self._drop_manager(name)
            raise self._corrupt_error(name, self._name_directory(name), error) from error

    def _missing_error(self, name: str) -> CheckpointError:
        return CheckpointError(
            f"no checkpoint {name!r} in {self.directory}: was the run started / did it reach "
            f"{'its first evaluation' if name == 'best' else 'its first checkpoint save'}?"
        )

    def _corrupt_error(self, name: str, path: Path, error: BaseException) -> CheckpointError:
        if self.writer:  # training: `train` has no --checkpoint; eval still reads the other checkpoint
            alternative = (f"moving {path} away (a resume then starts from scratch if no other `latest` save is "
                           f"left), or `mamba-rl eval {self.directory.parent} --checkpoint "
                           f"{'latest' if name == 'best' else 'best'}` to score the other checkpoint")
        else:
            alternative = "`--checkpoint latest`" if name == "best" else "`--checkpoint best`"
        detail = str(error)
        if len(detail) > _MAX_DETAIL_CHARS:  # TensorStore errors embed kilobytes of JSON specs
            detail = detail[:_MAX_DETAIL_CHARS] + " ..."
        return CheckpointError(
            f"checkpoint {name!r} at {path} could not be read ({type(error).__name__}: {detail}). "
            f"It may be truncated or corrupt, or saved from a different model/config. "
            f"Try {alternative}, or start a new run."
        )

    # ---------------------------------------------------------------- public API

    def exists(self, name: CheckpointName) -> bool:
        """Whether a complete checkpoint `name` is on disk."""
        self._check_name(name)
        return self._newest_save_number(name) is not None

    def save(self, name: CheckpointName, step: int, state: Any, metadata: dict[str, Any] | None = None,
             extras: dict[str, Any] | None = None) -> None:
        """Saves `state` (a pytree) and JSON `metadata` as checkpoint `name`, replacing the previous one.

        extras: a nested dict of numpy arrays whose shapes may differ from save to save (read back by
        `restore_extras`), written in the same atomic save."""
        self._check_name(name)
        metadata = {} if metadata is None else metadata
        # Round-trip through JSON first so a bad value fails here, before anything touches disk.
        record = json.loads(json.dumps({"step": int(step), "metadata": metadata}, default=_json_default))
        storable_state = jax.tree.map(_to_storable, state)

        self._check_free_space(name, storable_state, extras)
        newest = self._newest_save_number(name)
        save_number = 0 if newest is None else newest + 1
        manager = self._manager(name)
        items = dict(state=ocp.args.StandardSave(storable_state), metadata=ocp.args.JsonSave(record))
        if extras is not None:
            items["extras"] = ocp.args.StandardSave(jax.tree.map(_to_storable, extras))
        try:
            saved = manager.save(save_number, args=ocp.args.Composite(**items), force=True)
            manager.wait_until_finished()
        except Exception as error:
            self._drop_manager(name)
            if _is_disk_full(error):  # Orbax / TensorStore say RESOURCE_EXHAUSTED, not OSError: the CLI's line
                raise OSError(errno.ENOSPC, "no space left on device (the previous checkpoint is kept)",
                              str(self._name_directory(name))) from None
            raise
        if not saved:
            raise CheckpointError(f"Orbax declined to save checkpoint {name!r} in {self._name_directory(name)}")

    def _check_free_space(self, name: str, state: Any, extras: Any) -> None:
        """Refuse a save that cannot fit before Orbax starts it: a save that runs out of space half-way fails inside
        TensorStore's threads, which print pages of tracebacks. The margin covers the manifest and file system
        blocks (the previous checkpoint is only deleted after the new one is complete, so both must fit)."""
        size = sum(int(np.asarray(leaf).nbytes) for leaf in jax.tree.leaves((state, extras)))
        needed = int(size * 1.1) + 2**20
        existing = next(p for p in (self.directory, *self.directory.parents) if p.exists())
        free = shutil.disk_usage(existing).free
        if free < needed:
            raise OSError(errno.ENOSPC, f"no space left on device: checkpoint {name!r} needs ~{needed / 2**20:.1f} "
                          f"MiB, {free / 2**20:.1f} MiB free (the previous checkpoint is kept)",
                          str(self._name_directory(name)))

    def restore(self, name: CheckpointName, template: Any) -> tuple[Any, dict[str, Any]]:
        """Restores checkpoint `name` onto the structure (and array types / shardings) of `template`.

        Returns `(state, metadata)`; `metadata` is the dict given to `save`.
        """
        self._check_name(name)
        save_number = self._newest_save_number(name)
        if save_number is None:
            raise self._missing_error(name)
        path = self._name_directory(name) / str(save_number)
        storable_template = jax.tree.map(_to_storable, template)
        try:
            restored = self._manager(name).restore(
                save_number,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(storable_template),
                    metadata=ocp.args.JsonRestore(),
                ),
            )
            record = restored.metadata
            if not isinstance(record, dict) or "step" not in record or "metadata" not in record:
                raise ValueError(f"metadata has an unexpected layout: {record!r}")
            state = jax.tree.map(_from_storable, restored.state, template)
        except Exception as error:  # noqa: BLE001 - Orbax / TensorStore raise many types for bad files
            self._drop_manager(name)
            raise self._corrupt_error(name, path, error) from error
        return state, record["metadata"]

    def restore_extras(self, name: CheckpointName) -> dict[str, Any] | None:
        """The `extras` saved with checkpoint `name` (numpy arrays), or None when it was saved without."""
        self._check_name(name)
        save_number = self._newest_save_number(name)
        if save_number is None:
            raise self._missing_error(name)
        path = self._name_directory(name) / str(save_number)
        if not (path / "extras").is_dir():
            return None
        try:
            return self._manager(name).restore(
                save_number, args=ocp.args.Composite(extras=ocp.args.StandardRestore())).extras
        except Exception as error:  # noqa: BLE001
            self._drop_manager(name)
            raise self._corrupt_error(name, path, error) from error

    def latest_step(self, name: CheckpointName) -> int | None:
        """Training step stored with checkpoint `name`, or None when there is none."""
        self._check_name(name)
        save_number = self._newest_save_number(name)
        if save_number is None:
            return None
        path = self._name_directory(name) / str(save_number)
        try:
            record = self._manager(name).restore(
                save_number, args=ocp.args.Composite(metadata=ocp.args.JsonRestore())
            ).metadata
            return int(record["step"])
        except Exception as error:  # noqa: BLE001
            self._drop_manager(name)
            raise self._corrupt_error(name, path, error) from error

    def close(self) -> None:
        for manager in self._managers.values():
            manager.close()
        self._managers.clear()

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _is_disk_full(error: BaseException) -> bool:
    """Whether a save failed for want of disk space (the error, or one it was raised from)."""
    while error is not None:
        if isinstance(error, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        text = str(error)
        if "RESOURCE_EXHAUSTED" in text or "No space left" in text:
            return True
        error = error.__cause__ or error.__context__
    return False
