"""Test-session setup: XLA's cheap compile mode and JAX's persistent compilation cache.

Most of the suite's time is XLA compiling tiny updates, not running them. So:
* XLA's optimisation passes are off (`jax_disable_most_optimizations`, also exported to the subprocesses the CLI
  tests start): the tiny PRN update compiles in ~11 s instead of ~27 s. Tests that run many updates and need the
  optimised program's speed (the learning test) are marked `@pytest.mark.optimized` and compile with the passes on.
* A repeat of an already compiled computation (same HLO, shapes and options) is read from a persistent cache in a
  fresh per-process temporary directory (so nothing stale is ever read) instead of being compiled again.
"""

import os
import shutil
import tempfile

import jax
import pytest

os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] = "1"
jax.config.update("jax_disable_most_optimizations", True)

_CACHE_DIR = tempfile.mkdtemp(prefix="mamba_rl_test_jax_cache_")
jax.config.update("jax_compilation_cache_dir", _CACHE_DIR)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


@pytest.fixture(scope="session", autouse=True)
def _remove_compilation_cache():
    yield
    shutil.rmtree(_CACHE_DIR, ignore_errors=True)


@pytest.fixture(autouse=True)
def _optimized_compiles_where_marked(request):
    if request.node.get_closest_marker("optimized") is None:
        yield
        return
    jax.config.update("jax_disable_most_optimizations", False)
    try:
        yield
    finally:
        jax.config.update("jax_disable_most_optimizations", True)
