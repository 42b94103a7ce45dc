"""Test-session setup: XLA's cheap compile mode and JAX's persistent compilation cache.

Most of the suite's time is XLA compiling tiny updates, not running them. So:
* XLA's optimisation passes are off (`jax_disable_most_optimizations`, also exported to the subprocesses the CLI
  tests start): the tiny PRN update compiles in ~11 s instead of ~27 s. Tests that run many updates and need the
  optimised program's speed (the learning test) are marked `@pytest.mark.optimized` and compile with the passes on.
* A repeat of an already compiled computation (same HLO, shapes and options) is read from a persistent cache
  instead of being compiled again. The cache is a fresh temporary directory per test session (so nothing stale is
  ever read), made by the process pytest starts and shared through the environment with its xdist workers and with
  the CLI subprocesses the tests start (a sweep's pool workers, a killed and resumed run): one compile per
  computation per session, not per process. A torn read (two processes writing one entry) only costs a recompile:
  JAX warns and compiles.
"""

import os
import shutil
import tempfile

import jax
import pytest

os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] = "1"
jax.config.update("jax_disable_most_optimizations", True)

_OWNS_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ or "PYTEST_XDIST_WORKER" not in os.environ
if _OWNS_CACHE:  # the process pytest started (a worker inherits its directory)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="mamba_rl_test_jax_cache_")
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def pytest_unconfigure(config):
    if _OWNS_CACHE:
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)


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
