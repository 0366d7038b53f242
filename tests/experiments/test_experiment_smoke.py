"""`cofine experiment smoke` end to end on the tiny model: all four tables, files, numbers, resume."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cofine.cli.main import main
from cofine.conformal import evaluate_sets
from cofine.scores_file import as_arrays, read_scores
from proctools import children, cmdline, cpu_seconds, stop_when_ready

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke") / "run"
    assert main(["experiment", "smoke", "--out", str(out), "runtime.progress=false"]) == 0
    return out, json.loads((out / "results.json").read_text())


def test_files_and_report(smoke):
    out, res = smoke
    for split in ("train", "cal", "val", "ood"):
        assert (out / "data" / f"{split}.jsonl").stat().st_size > 0
    names = res["run"]["subruns"]
    assert len(names) == 35  # 4 data + pre-trained score + 15 models x (train, score)
    for name in ("pretrained", "ua-l0-s2", "ui-s0", "cofine-l0.5-s1"):
        for split in ("cal", "val", "ood"):
            header, _ = read_scores(out / "scores" / name / f"{split}.jsonl")
            assert header["model"] == "tiny:0"
    assert (out / "runs" / "cofine-l0.1-s0" / "adapter" / "cofine_adapter.json").is_file()
    report = (out / "REPORT.md").read_text()
    for part in ("**Table 1.**", "**Table 2.**", "**Table 3.**", "**Table 4.**", "## Appendix A"):
        assert part in report
    for fig in res["figures"]:
        assert (out / fig).stat().st_size > 5000 and f"({fig})" in report
    assert {"alpha_curves.png", "training_curves.png", "set_size_hist.png"} <= set(res["figures"])
    assert (out / "config.yaml").is_file() and json.loads((out / "versions.json").read_text())["torch"]


def test_numbers_in_range_and_consistent_with_the_scores(smoke):
    out, res = smoke
    t1 = res["tables"]["table1"]["rows"]
    assert [r["label"] for r in t1] == ["Pre-trained", "UA", "UI", "Ours (λ=0.1)"]
    for r in t1:
        st = r["stats"]
        assert 0.0 <= st["set_size"]["mean"] <= 6.0
        for k in ("help_rate", "coverage", "verification_rate"):
            assert 0.0 <= st[k]["min"] <= st[k]["mean"] <= st[k]["max"] <= 1.0
    ours, ua = t1[3]["stats"], t1[1]["stats"]
    if ua["set_size"]["mean"] > 0:
        want = (ours["set_size"]["mean"] - ua["set_size"]["mean"]) / ua["set_size"]["mean"] * 100
        assert t1[3]["rel"]["set_size"] == pytest.approx(want)
    for name, m in res["models"].items():
        lvl = m["levels"]["0.95"]
        _, cal = read_scores(out / "scores" / name / "cal.jsonl")
        cp, ca, _ = as_arrays(cal)
        # Algorithm 1 guarantee on M_cal itself: at least k of the D calibration scenarios are covered
        assert evaluate_sets(cp, ca, lvl["delta"])["coverage"] >= lvl["k"] / lvl["n"] - 1e-12 >= 0.95 - 1e-12
        _, val = read_scores(out / "scores" / name / "val.jsonl")
        vp, va, vf = as_arrays(val)
        again = evaluate_sets(vp, va, lvl["delta"], vf)
        assert again["help_rate"] == pytest.approx(lvl["val"]["help_rate"])
        assert again["coverage"] == pytest.approx(lvl["val"]["coverage"])
        hist = np.asarray(m["set_size_hist"]["val"])
        assert hist.sum() == again["n_steps"]
        assert (hist * np.arange(7)).sum() / hist.sum() == pytest.approx(again["set_size"])
    # Table 2 uses the same models recalibrated: a lower 1−α never gives a larger mean set
    t2 = {
        b["coverage_target"]: b["rows"][0]["stats"]["set_size"]["mean"]
        for b in res["tables"]["table2"]["levels"]
    }
    assert t2[0.85] <= t2[0.90] + 1e-12 <= t2[0.96] + 2e-12
    assert res["tables"]["table4"]["rows"][0]["stats"]["coverage"]["n"] == 3


def test_resume_reuses_finished_and_redoes_only_missing_subruns(smoke):
    out, res = smoke
    markers = {p.name: p.stat().st_mtime_ns for p in (out / "done").iterdir()}
    (out / "done" / "score-ua-l0-s1.json").unlink()  # as if killed after training ua-l0-s1 finished
    (out / "done" / "train-ua-l0-s1.json").unlink()
    assert main(["experiment", "smoke", "--out", str(out), "runtime.progress=false"]) == 0
    res2 = json.loads((out / "results.json").read_text())
    ran = [k for k, v in res2["run"]["subruns"].items() if v["ran"]]
    assert sorted(ran) == ["score/ua-l0-s1", "train/ua-l0-s1"]
    for name, mtime in markers.items():
        if name not in ("score-ua-l0-s1.json", "train-ua-l0-s1.json"):
            assert (out / "done" / name).stat().st_mtime_ns == mtime  # finished sub-runs untouched
    assert res2["tables"]["table1"] == res["tables"]["table1"]
    assert main(["experiment", "smoke", "--out", str(out), "data.n_val=13"]) == 2


def test_table1_has_the_paired_bootstrap_difference(smoke):
    _, res = smoke
    d = res["tables"]["table1"]["differences"]
    assert d["a"] == "ua" and d["b"] == "cofine-l0.1" and d["seeds"] == 3
    t1 = {r["group"]: r["stats"] for r in res["tables"]["table1"]["rows"]}
    for m in ("set_size", "help_rate", "verification_rate", "coverage"):
        ci = d["ci"][m]
        assert ci["lo"] <= ci["diff"] <= ci["hi"] and ci["n_boot"] == 1000
        # the point estimate is the difference of the seed means of Table 1
        assert ci["diff"] == pytest.approx(t1["cofine-l0.1"][m]["mean"] - t1["ua"][m]["mean"], abs=1e-9)
    assert "paired 95% bootstrap interval over 3 seed pair(s)" in (smoke[0] / "REPORT.md").read_text()


def test_top_layers_sweep_shares_one_prefix_cache_and_forks_from_a_warm_start(tmp_path):
    """train.lora.top_layers=1: training and every scoring sub-run reuse out/prefix-cache (one setup);
    warm_start: UA and CoFine of a seed both start from that seed's cross-entropy run."""
    from cofine.io import sha256_file

    out = tmp_path / "run"
    args = ["experiment", "smoke", "--out", str(out), "runtime.progress=false", "methods.seeds=[0]",
            "methods.cofine_lambdas=[0.1]", "methods.ui=false", "train.lora.top_layers=1",
            "warm_start.enabled=true", "warm_start.train.optim.epochs=3"]
    assert main(args) == 0
    res = json.loads((out / "results.json").read_text())
    assert "train/warm-s0" in res["run"]["subruns"] and "warm-s0" not in res["models"]
    assert "data/prefix-train" in res["run"]["subruns"]  # h_N of the training prompts once, before training
    warm = sha256_file(out / "runs" / "warm-s0" / "adapter" / "adapter_model.safetensors")
    for name in ("ua-l0-s0", "cofine-l0.1-s0"):
        assert json.loads((out / "runs" / name / "meta.json").read_text())["init_adapter_sha256"] == warm
    assert len(json.loads((out / "runs" / "warm-s0" / "log.jsonl").read_text().splitlines()[-1:][0])) and len(
        (out / "runs" / "warm-s0" / "log.jsonl").read_text().splitlines()) == 3
    (setup,) = (out / "prefix-cache").iterdir()  # one base model, one split: every sub-run shares it
    assert "split=1" in (setup / "MANIFEST.json").read_text()
    assert list(setup.glob("chunk-*.pt"))
    meta = json.loads((out / "runs" / "ua-l0-s0" / "adapter" / "cofine_adapter.json").read_text())
    assert meta["adapted_layers"] == [1]


def _grandchildren(pid: int) -> list[int]:
    """Processes whose parent is a child of ``pid`` (a worker's own processes), from /proc."""
    parents = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # gone meanwhile
        parents[int(stat.parent.name)] = int(fields[1])
    return [p for p, parent in parents.items() if parents.get(parent) == pid]


def _workers(pid: int) -> list[int]:
    """The sweep's spawned worker processes (not its resource tracker)."""
    return [c for c in children(pid) if "spawn_main" in cmdline(c)]


def _stop_when(cmd: list[str], needle: str, how: str, wait_for_grandchildren: bool = False) -> str:
    """Stop ``cmd`` as ``how`` says once a stderr line holds ``needle`` and both workers have run 2 s of
    CPU (or a worker has processes of its own); returns its stderr. It must exit 130 within 30 s of its
    own time, and no process of its session may be left."""
    if wait_for_grandchildren:  # the data sub-run's generation pool is up
        ready, what = (lambda proc: _grandchildren(proc.pid)), "a worker's generation pool starts"
    else:  # both workers are inside a sub-run (torch imported, tqdm's lock taken), however busy the CPU
        ready = lambda proc: len(w := _workers(proc.pid)) >= 2 and all(cpu_seconds(p) >= 2 for p in w)  # noqa: E731
        what = "both workers have run 2 s"
    stopped = stop_when_ready(cmd, needle, how, ready, what)
    assert stopped.rc == 130 and stopped.stopped_in < 30, (stopped.rc, stopped.stopped_in, stopped.err)
    assert not stopped.left, f"processes of the stopped sweep are still running 30 s later:\n{stopped.err}"
    return stopped.err


HOW = ["SIGTERM to the main process", "Ctrl-C to the process group"]
SMALL_SWEEP = ["runtime.parallel=2", "runtime.progress=false", "methods.seeds=[0]", "methods.cofine_lambdas=[0.1]",
               "methods.ui=false"]


@pytest.mark.parametrize("how", HOW)
def test_stopping_a_parallel_sweep_stops_its_workers_and_the_rerun_reuses_what_finished(tmp_path, how):
    """`kill PID` or a terminal's Ctrl-C while two workers run sub-runs: exit 130, one
    'interrupted' line, no traceback (a worker hit while starting up printed one, and so did a race in
    concurrent.futures), no worker left, nothing that the resource tracker calls leaked (tqdm's lock in a
    terminated worker was); the same command again reuses every finished sub-run."""
    import sys

    cmd = [sys.executable, "-m", "cofine.cli.main", "experiment", "smoke", "--out", str(tmp_path / "run"),
           *SMALL_SWEEP]
    err = _stop_when(cmd, "train ua-l0-s0: started", how)
    assert "cofine: interrupted" in err and "Traceback" not in err and "leaked" not in err, err
    finished = sorted(p.stem for p in (tmp_path / "run" / "done").glob("*.json"))
    assert "data-train" in finished and not (tmp_path / "run" / "results.json").exists(), finished
    again = _stop_when(cmd, ": started", how)  # the first sub-run it starts comes after the reused ones
    assert again.count("done earlier, reused") == len(finished), again


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="finds a worker's processes in Linux's /proc")
def test_stopping_a_sweep_while_a_worker_generates_data_stops_the_generation_pool_too(tmp_path):
    """A data sub-run in a worker runs its own pool of generation processes: they go with it, quietly (they
    died on a broken pipe with a traceback each)."""
    import sys

    cmd = [sys.executable, "-m", "cofine.cli.main", "experiment", "smoke", "--out", str(tmp_path / "run"),
           "data.n_train=3000", *SMALL_SWEEP]
    err = _stop_when(cmd, "data train: started", HOW[1], wait_for_grandchildren=True)
    assert "cofine: interrupted" in err and "Traceback" not in err and "leaked" not in err, err
