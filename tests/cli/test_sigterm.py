"""`kill PID` (SIGTERM) stops a command as Ctrl-C does: exit 130, one line, no worker tracebacks, no
worker left and no temp file; the handlers are installed before the sub-commands are imported."""

from __future__ import annotations

import signal
import subprocess
import sys

from proctools import alive, children, interrupt, wait_until


def test_sigterm_to_data_generate_stops_it_and_its_pool_quietly(tmp_path):
    out = tmp_path / "d.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cofine.cli.main", "data", "generate", "--distribution", "babyai", "--split", "train",
         "--n", "5000", "--workers", "2", "--no-progress", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    wait_until(lambda: len(children(proc.pid)) >= 2, "the generation pool starts", proc, kill=True)
    workers = children(proc.pid)
    interrupt(proc, signal.SIGTERM)
    wait_until(lambda: not any(alive(w) for w in workers), "the workers exit")
    assert sorted(p.name for p in tmp_path.iterdir()) == [], list(tmp_path.iterdir())


def test_main_module_imports_nothing_heavy_before_main_runs():
    code = ("import sys; import cofine.cli.main; "
            "print(sorted(m for m in ('argparse', 'cofine.locks', 'cofine.io', 'numpy', 'torch') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out
