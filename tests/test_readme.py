"""The README's Python API example runs as written (in a temporary directory)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


@pytest.mark.slow
def test_readme_python_example_runs(tmp_path, monkeypatch, capsys):
    blocks = _python_blocks(README.read_text())
    assert blocks, "the README has no Python example"
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    assert (tmp_path / "runs" / "api-demo" / "checkpoints" / "best").is_dir()
    result = namespace["result"]
    assert result.returns.shape == (8,) and result.sub_returns.shape == (8, 2)
    assert abs(result.sub_returns.sum(1) - result.returns).max() < 1e-4
    printed = capsys.readouterr().out
    assert "(8,) (8, 2)" in printed


def test_readme_commands_match_ci():
    """.ci/run must run the README's setup and test commands verbatim."""
    text = README.read_text()
    ci = (README.parent / ".ci" / "run").read_text()
    setup = re.search(r"## Setup\n\n```bash\n(.*?)\n```", text, flags=re.S).group(1).strip()
    test = re.search(r"## Test\n\n```bash\n(.*?)\n```", text, flags=re.S).group(1).strip()
    assert setup in ci.splitlines() and test in ci.splitlines()
