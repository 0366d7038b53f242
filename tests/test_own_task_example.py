"""The README's "Use it on your own task" script: it is examples/own_task.py, and it runs (tiny model)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "examples" / "own_task.py"


def test_the_readme_shows_the_script_the_tests_run():
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- own-task:begin -->\n```python\n(.*?)```\n<!-- own-task:end -->", readme, re.S)
    assert block is not None, "README lost its own-task block"
    assert block.group(1) == SCRIPT.read_text()


@pytest.mark.slow
def test_own_task_script_scores_calibrates_and_fine_tunes_with_tiny():
    proc = subprocess.run([sys.executable, str(SCRIPT), "tiny"], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.splitlines()
    assert [ln.split(":")[0] for ln in lines] == ["pre-trained", "CoFine"]
    for ln in lines:
        m = re.match(r"\w[\w-]*: delta (\d\.\d{3}), set size (\d\.\d\d), help rate (\d+)%, C\(t\) of a step \[(.*)\], right: (\w+)", ln)
        assert m, ln
        size, help_rate = float(m.group(2)), int(m.group(3))
        assert 0 <= size <= 4 and 0 <= help_rate <= 100  # a 4-option task: a set never holds more than 4
        assert set(re.findall(r"'(\w+)'", m.group(4))) <= {"knife", "spoon", "whisk", "ladle"}
