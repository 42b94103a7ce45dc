"""Kill anywhere (the CI size of `python -m mamba_rl.testing.kill_anywhere`): a run SIGKILLed at random moments and
resumed each time loses nothing; and an Orbax save killed half-way never leaves a checkpoint that loads wrong."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import jax
import numpy as np
import pytest

from mamba_rl.checkpoint import Checkpointer
from mamba_rl.testing import kill_anywhere

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


@pytest.mark.slow
def test_a_run_killed_at_random_moments_and_resumed_each_time_loses_nothing(tmp_path, monkeypatch):
    # the compiled programs of this test session serve the run's sessions too
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", jax.config.jax_compilation_cache_dir or str(tmp_path / "cache"))
    result = kill_anywhere.kill_anywhere(tmp_path, kills=2, seed=9, steps=120, reference=True, report=lambda line: None)
    assert result["kills_made"] == 2, result
    assert result["ok"], result["problems"]
    assert result["final"]["metrics_equal_reference"] and result["final"]["replay_equal_reference"]
    for record in result["kills"]:
        assert (record["resumed_env_steps"], record["resumed_updates"]) == (
            record["checkpoint_env_steps"], record["checkpoint_updates"])


STATE_SHAPE = (16, 1024, 1024)  # 64 MB: a save that takes long enough to be killed in the middle
SAVE_THEN_SAVE_AGAIN = textwrap.dedent("""
    import sys
    import numpy as np
    from mamba_rl.checkpoint import Checkpointer

    checkpointer = Checkpointer(sys.argv[1], writer=True)
    shape = tuple(int(n) for n in sys.argv[2].split(","))
    checkpointer.save("latest", 1, {"w": np.full(shape, 1.0, np.float32)}, {"n": 1}, extras={"e": np.arange(3)})
    print("first saved", flush=True)
    checkpointer.save("latest", 2, {"w": np.full(shape, 2.0, np.float32)}, {"n": 2}, extras={"e": np.arange(4)})
    print("second saved", flush=True)
""")


@pytest.mark.parametrize("delay_s", [0.0, 0.1])
def test_an_orbax_save_killed_half_way_leaves_the_previous_checkpoint_and_is_never_loaded(tmp_path, delay_s):
    directory = tmp_path / "checkpoints"
    process = subprocess.Popen([sys.executable, "-c", SAVE_THEN_SAVE_AGAIN, str(directory),
                                ",".join(map(str, STATE_SHAPE))], stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout.readline().strip() == "first saved"
        deadline = time.monotonic() + 60
        while not [p for p in (directory / "latest").iterdir() if "tmp" in p.name]:  # the second save has begun
            assert process.poll() is None and time.monotonic() < deadline, "the second save never started"
            time.sleep(0.0005)
        time.sleep(delay_s)
        os.kill(process.pid, signal.SIGKILL)
        finished = process.stdout.read()
    finally:
        process.kill()
        process.wait()
    template = {"w": np.zeros(STATE_SHAPE, np.float32)}
    half_written = [p for p in (directory / "latest").iterdir() if "tmp" in p.name]
    with Checkpointer(directory) as reader:  # as `eval` or a resume's checks read it
        step = reader.latest_step("latest")
        state, metadata = reader.restore("latest", template)
        extras = reader.restore_extras("latest")
    if "second saved" in finished or not half_written:  # the save completed before the kill: the new one, whole
        assert step == 2 and metadata == {"n": 2} and np.all(state["w"] == 2.0) and len(extras["e"]) == 4
    else:
        assert step == 1 and metadata == {"n": 1} and np.all(state["w"] == 1.0) and len(extras["e"]) == 3
    with Checkpointer(directory, writer=True) as writer:  # the resumed run: it removes the half-written save
        writer.save("latest", 3, {"w": np.full(STATE_SHAPE, 3.0, np.float32)}, {"n": 3})
        assert writer.latest_step("latest") == 3 and writer.restore_extras("latest") is None
    assert not [p for p in (directory / "latest").iterdir() if "tmp" in p.name]
    with Checkpointer(directory) as reader:
        assert np.all(reader.restore("latest", template)[0]["w"] == 3.0)
