"""Test-session setup: JAX's persistent compilation cache in a fresh temporary directory.

Most tests build their own agent, so the same tiny update is compiled again in each; with the cache, a repeat of an
already compiled computation (same HLO, same shapes) skips XLA's compiler and only traces and lowers (measured on
the tiny PRN config: ~50 s -> ~12 s under load). The directory is new per session, so nothing stale is ever read.
"""

import shutil
import tempfile

import jax
import pytest

_CACHE_DIR = tempfile.mkdtemp(prefix="mamba_rl_test_jax_cache_")
jax.config.update("jax_compilation_cache_dir", _CACHE_DIR)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


@pytest.fixture(scope="session", autouse=True)
def _remove_compilation_cache():
    yield
    shutil.rmtree(_CACHE_DIR, ignore_errors=True)
