"""`kill PID` and Ctrl-C while `cofine score` streams: exit 130 with one line, no scores file and no temp
file, the scored chunks kept; the rerun resumes from them and writes the scores of a run that was never
stopped (to fp32 rounding: the rows after the stop are batched differently)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import numpy as np
import pytest

from proctools import HANG_S, interrupt, wait_until
from records import records


def _score(data, out, *extra):
    return [sys.executable, "-m", "cofine.cli.main", "score", str(data), "--out", str(out), "--model", "tiny:0",
            "--no-progress", "--batch-size", "4", *extra]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["sigterm", "sigint"])
def test_a_stopped_score_leaves_no_output_and_resumes_to_the_same_scores(sig, tmp_path):
    data = tmp_path / "d.jsonl"
    data.write_text("".join(json.dumps({**r, "seed": i}) + "\n" for i, r in enumerate(records(150))))
    out = tmp_path / "s.jsonl"
    partial = tmp_path / ".s.jsonl.partial"
    proc = subprocess.Popen(_score(data, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    wait_until(lambda: any(partial.glob("*/chunk-*.npz")), "a first cache chunk is written", proc, kill=True)
    interrupt(proc, sig)
    assert not out.exists() and not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".s.jsonl.*.tmp"))
    assert any(partial.glob("*/chunk-*.npz"))  # what was scored is kept for the rerun

    done = subprocess.run(_score(data, out), capture_output=True, text=True, timeout=HANG_S)
    assert done.returncode == 0, done.stderr
    assert not partial.exists()
    whole = tmp_path / "whole.jsonl"
    subprocess.run(_score(data, whole), capture_output=True, text=True, timeout=HANG_S, check=True)
    resumed, fresh = out.read_text().splitlines(), whole.read_text().splitlines()
    assert len(resumed) == len(fresh)
    for r, f in zip(resumed[1:], fresh[1:], strict=True):  # every scores line, ids and labels exactly
        r, f = json.loads(r), json.loads(f)
        assert {k: v for k, v in r.items() if k != "probs"} == {k: v for k, v in f.items() if k != "probs"}
        # the rows scored after the stop form other batches than a fresh run's: fp32 rounding, no more
        assert np.allclose(r["probs"], f["probs"], rtol=0, atol=1e-6), (r["id"], r["probs"], f["probs"])
    head_r, head_f = json.loads(resumed[0]), json.loads(fresh[0])
    assert head_r == head_f
