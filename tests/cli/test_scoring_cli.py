"""`cofine score`: the scores file, bad input, resume after a crash, and 2-process sharding (tiny model)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from cofine.cli.main import main
from cofine.io import write_jsonl
from cofine.scores_file import check_against_dataset, read_scores
from cofine.scoring import Scorer


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from cofine.envs import generate_dataset

    records, _ = generate_dataset("minicity", "val", 3, seed=0, workers=1, progress=False)
    path = tmp_path_factory.mktemp("data") / "val.jsonl"
    write_jsonl(path, records)
    return path, records


def test_score_writes_a_valid_scores_file(dataset, tmp_path, tiny):
    path, records = dataset
    out = tmp_path / "scores.jsonl"
    rc = main(
        ["score", str(path), "--out", str(out), "--model", "tiny:0", "--dtype", "fp32", "--no-progress"]
    )
    assert rc == 0
    header, recs = read_scores(out)
    check_against_dataset(header, recs, records, out, path)
    assert header["model"] == "tiny:0" and header["adapter"] is None and header["prompt_style"] == "paper"
    assert header["dtype"] == "fp32" and header["versions"]["torch"] and len(header["dataset_sha256"]) == 64
    want = Scorer(tiny, progress=False).score_dataset(records, "paper")
    for rec, w in zip(recs, want, strict=True):
        np.testing.assert_allclose(np.asarray(rec["probs"]), w, atol=1e-6)
    assert not (tmp_path / ".scores.jsonl.partial").exists()  # resume cache removed after success


def test_score_with_shared_prefixes_matches_the_plain_path_and_runs_fewer_tokens(dataset, tmp_path, tiny, monkeypatch):
    import cofine.scoring.scorer as scorer_mod

    path, records = dataset
    calls = []
    real = scorer_mod.shared_option_logits
    monkeypatch.setattr(scorer_mod, "shared_option_logits", lambda *a, **k: calls.append(a[3]) or real(*a, **k))
    out = tmp_path / "shared.jsonl"
    args = ["score", str(path), "--out", str(out), "--model", "tiny:0", "--dtype", "fp32", "--no-progress"]
    assert main([*args, "--share-prefix"]) == 0
    assert calls and min(calls) > 0  # batches ran their shared first tokens once
    header, recs = read_scores(out)
    check_against_dataset(header, recs, records, out, path)
    want = Scorer(tiny, progress=False).score_dataset(records, "paper")
    for rec, w in zip(recs, want, strict=True):
        np.testing.assert_allclose(np.asarray(rec["probs"]), w, atol=1e-5)


def test_score_over_a_prefix_cache_runs_only_the_adapted_layers_and_matches(dataset, tmp_path, capsys):
    """An adapter of the top layer of the tiny model's two, scored with --prefix-cache: the frozen layer's
    activations land in the cache and the scores equal the full forward's; without an adapter it is
    refused before anything is written."""
    from cofine.training import load_train_config, train

    path, records = dataset
    run = train(load_train_config(None, [
        "model.name=tiny", "model.dtype=fp32", f"data.train={path}", f"data.cal={path}", "optim.epochs=1",
        "optim.steps_per_epoch=2", "conformal.alpha=0.25", "curriculum=off", "lora.top_layers=1", "progress=false"]),
        tmp_path / "run")
    args = ["score", str(path), "--model", "tiny", "--dtype", "fp32", "--adapter", str(run / "adapter"), "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "full.jsonl")]) == 0
    cache = tmp_path / "cache"
    assert main([*args, "--out", str(tmp_path / "top.jsonl"), "--prefix-cache", str(cache)]) == 0
    assert list(cache.glob("*/chunk-*.pt"))
    (_, full), (_, top) = read_scores(tmp_path / "full.jsonl"), read_scores(tmp_path / "top.jsonl")
    for a, b in zip(full, top, strict=True):
        np.testing.assert_allclose(np.asarray(a["probs"]), np.asarray(b["probs"]), atol=1e-5)
    capsys.readouterr()
    plain = ["score", str(path), "--model", "tiny", "--out", str(tmp_path / "x.jsonl"), "--prefix-cache", str(cache)]
    assert main(plain) == 2
    err = capsys.readouterr().err
    assert "--prefix-cache needs an --adapter trained on the top layers only" in err and err.count("\n") == 1
    assert not (tmp_path / "x.jsonl").exists() and not list(tmp_path.glob(".x.jsonl*"))


def test_scores_header_and_rows_name_the_dataset_as_labelled(dataset, tiny):
    from cofine.io import sha256_file
    from cofine.scoring import score_rows, scores_header

    path, records = dataset
    head = scores_header(tiny, "compact", path, dataset_label="data/val.jsonl")
    assert head["dataset"] == "data/val.jsonl" and head["dataset_sha256"] == sha256_file(path)
    assert (head["model"], head["adapter"], head["prompt_style"]) == ("tiny:0", None, "compact")
    assert (head["dtype"], head["answer_prefix"]) == ("fp32", " ") and head["versions"]["torch"]
    assert scores_header(tiny, "paper", path)["dataset"] == str(path)
    rows = score_rows(records, [[[1.0] + [0.0] * 5]] * len(records))
    assert [r["id"] for r in rows] == [r["id"] for r in records] and rows[0]["family"] == records[0]["family"]
    with pytest.raises(ValueError):
        score_rows(records, [])


def test_score_refuses_to_overwrite_and_bad_inputs(dataset, tmp_path, capsys):
    path, _ = dataset
    out = tmp_path / "s.jsonl"
    out.write_text("keep me\n")
    assert main(["score", str(path), "--out", str(out), "--model", "tiny"]) == 2
    assert "already exists; pass --overwrite" in capsys.readouterr().err and out.read_text() == "keep me\n"
    assert (
        main(["score", str(tmp_path / "none.jsonl"), "--out", str(tmp_path / "x.jsonl"), "--model", "tiny"])
        == 2
    )
    assert "does not exist" in capsys.readouterr().err
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    assert main(["score", str(empty), "--out", str(tmp_path / "y.jsonl"), "--model", "tiny"]) == 2
    assert "has no scenarios" in capsys.readouterr().err
    assert main(["score", str(path), "--out", str(tmp_path / "z.jsonl"), "--model", "/no/model"]) == 2
    assert "model path /no/model does not exist" in capsys.readouterr().err
    assert not any(tmp_path.glob("[xyz].jsonl"))


def test_score_resumes_after_a_crash(dataset, tmp_path, monkeypatch):
    path, _ = dataset
    out = tmp_path / "s.jsonl"
    args = ["score", str(path), "--out", str(out), "--model", "tiny", "--batch-size", "2", "--no-progress"]
    calls = {"n": 0}
    real = Scorer._run_batch

    def crash_on_third(self, seqs, ks):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(self, seqs, ks)

    monkeypatch.setattr(Scorer, "_run_batch", crash_on_third)
    assert main(args) == 130 and not out.exists()
    assert list((tmp_path / ".s.jsonl.partial").rglob("chunk-*.npz"))  # two batches kept
    calls["n"] = -1000  # no more crashes; count the batches the resumed run needs
    assert main(args) == 0
    header, recs = read_scores(out)
    total_prompts = sum(len(r["actions"]) for r in recs)
    assert calls["n"] + 1000 == -(-(total_prompts - 4) // 2)  # only the unscored prompts ran


@pytest.mark.slow
def test_two_processes_write_the_same_file(dataset, tmp_path):
    path, _ = dataset
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}
    common = ["score", str(path), "--model", "tiny:0", "--no-progress"]
    one, two = tmp_path / "one.jsonl", tmp_path / "two.jsonl"
    subprocess.run([sys.executable, "-m", "cofine.cli.main", *common, "--out", str(one)], env=env, check=True)
    launch = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
    proc = subprocess.run(
        [*launch, "-m", "cofine.cli.main", *common, "--out", str(two)],
        env=env,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "2 process(es)" in proc.stderr
    assert one.read_bytes() == two.read_bytes()
