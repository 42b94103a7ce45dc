"""JAX's persistent compilation cache for training runs: a resumed (or repeated) run on the same machine finds its
update already compiled instead of compiling it again (what it saves: docs/results.md, "Speed")."""

from __future__ import annotations

import os
from pathlib import Path

import jax

OFF_VALUES = ("0", "off", "false", "no")


def default_cache_dir() -> Path:
    """$MAMBA_RL_COMPILATION_CACHE, else $XDG_CACHE_HOME/mamba-rl/jax (~/.cache/mamba-rl/jax)."""
    if os.environ.get("MAMBA_RL_COMPILATION_CACHE"):
        return Path(os.environ["MAMBA_RL_COMPILATION_CACHE"]).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mamba-rl" / "jax"


def use_persistent_cache() -> str | None:
    """Turn the cache on at `default_cache_dir()` unless one is already chosen (JAX_COMPILATION_CACHE_DIR or
    jax.config) or MAMBA_RL_COMPILATION_CACHE=0 turns it off; returns the directory in use (None: off). Programs
    that compile in under a second are not cached (JAX's default threshold)."""
    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    if os.environ.get("MAMBA_RL_COMPILATION_CACHE", "").lower() in OFF_VALUES:
        return None
    directory = default_cache_dir()
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: run without the cache
        return None
    jax.config.update("jax_compilation_cache_dir", str(directory))
    return str(directory)


__all__ = ["default_cache_dir", "use_persistent_cache"]
