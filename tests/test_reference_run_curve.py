"""calibration/reference_run.py keeps the longest curve of the reference in benchmarks/results: a restarted run's
shorter curve does not overwrite it until it gets as far."""

import importlib.util
import json
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "calibration" / "reference_run.py"


def _reference_run():
    spec = importlib.util.spec_from_file_location("reference_run", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # its module level: the standard library and numpy (torch is the driver's)
    return module


def test_a_shorter_curve_does_not_replace_a_longer_saved_one(tmp_path):
    reaches_as_far = _reference_run().reaches_as_far
    saved = tmp_path / "curve.json"
    assert reaches_as_far([{"real_env_steps": 7_500}], saved)  # nothing saved yet
    saved.write_text(json.dumps({"rows": [{"real_env_steps": s} for s in (7_500, 52_500, 352_500)]}))
    assert not reaches_as_far([{"real_env_steps": 7_500}, {"real_env_steps": 52_500}], saved)
    assert reaches_as_far([{"real_env_steps": 352_500}], saved)
    assert reaches_as_far([{"real_env_steps": 402_500}], saved)
    saved.write_text("{not json")
    assert reaches_as_far([], saved)  # an unreadable file is replaced
