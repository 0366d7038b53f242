"""docs/api.md: its Python blocks run, in order, in one namespace (tiny model, a temporary folder)."""

from __future__ import annotations

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "api.md"


def test_every_python_block_of_the_api_page_runs(tmp_path, monkeypatch, capsys):
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    assert len(blocks) >= 5, "docs/api.md lost its examples"
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for i, code in enumerate(blocks):
        exec(compile(code, f"docs/api.md block {i + 1}", "exec"), namespace)
    out = capsys.readouterr().out
    assert "('0', '1', '2', '3') Q [4, 2, 17]" in out and "(3, 17) True" in out and "3.0" in out
    assert "success 2 ('red jar', 'blue jar')" in out  # the oracle answered both (tiny's sets are full)
    assert (tmp_path / "run-own" / "adapter").is_dir() and (tmp_path / "calib.json").is_file()
