"""`cofine interventions`: an --out that is the log itself is refused, with or without --overwrite."""

from __future__ import annotations

import os

import pytest

from cofine.cli.main import main


@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
def test_the_log_is_never_replaced_by_its_summary(tmp_path, capsys, overwrite):
    log = tmp_path / "log.jsonl"
    log.write_text('{"kind": "cofine-intervention"}\n')
    before = log.read_bytes()
    os.symlink(log, tmp_path / "alias.jsonl")
    for out in (log, tmp_path / "alias.jsonl"):  # the same file by another name too
        rc = main(["interventions", str(log), "--out", str(out), *overwrite])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and "is also an input of this command" in err and "\n" not in err
        assert log.read_bytes() == before
