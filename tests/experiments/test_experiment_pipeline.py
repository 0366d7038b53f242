"""The experiment sweep with fake stage functions: planning, resume, config errors, disk full, report."""

from __future__ import annotations

import errno
import json
import os
import zlib
from pathlib import Path

import numpy as np
import pytest

from cofine.errors import CofineError
from cofine.experiments import load_experiment_config, plan_subruns, run_experiment
from cofine.experiments.sweep import Progress, SubRun, run_sweep
from cofine.io import atomic_write_json, is_disk_full, write_jsonl
from cofine.scores_file import write_scores

FAMS = ("GoTo", "PickUp", "PickUpThenGoTo", "PutNext")
BOOST = {"pretrained": 0.0, "ua": 3.0, "ui": 0.2, "cofine": 3.6}


class FakeStages:
    """Stands in for envs/training/scoring (every member of ``sweep.Stages``): synthetic scenarios, logs
    and scores (better for CoFine)."""

    def __init__(self, fail_on: str | None = None, exc: BaseException | None = None):
        self.calls: list[str] = []
        self.fail_on, self.exc = fail_on, exc

    def check(self, subruns, out: Path) -> None:
        assert all(sr.kind in ("data", "train", "score") for sr in subruns)

    def worker_init(self) -> None:
        pass

    def mean_steps(self, sr) -> float:
        return 4.5  # the mean of data()'s horizons 2..7

    def train_examples(self, spec: dict, out: Path, steps: float) -> tuple[int, int]:
        return 16, 2

    def machine(self) -> str:
        return "fake machine"

    def __call__(self, sr, out: Path) -> dict:
        self.calls.append(sr.key)
        if sr.key == self.fail_on:
            raise self.exc
        return getattr(self, sr.kind)(sr, out)

    def data(self, sr, out):
        rng = np.random.default_rng(zlib.crc32(sr.name.encode()))  # same data in every process
        recs = []
        for i in range(sr.spec["n"]):
            h = int(rng.integers(2, 8))
            recs.append(
                {"id": f"{sr.name}-{i}", "family": FAMS[i % 4], "actions": rng.integers(0, 6, h).tolist()}
            )
        write_jsonl(out / "data" / f"{sr.name}.jsonl", recs)
        return {"n": len(recs)}

    def train(self, sr, out):
        d = out / "runs" / sr.name
        rows = [{"epoch": e, "loss": 1.0 / e, "ce": 0.9 / e, "delta": 0.1 + 0.01 * e} for e in range(1, 4)]
        write_jsonl(d / "log.jsonl", rows)
        atomic_write_json(d / "adapter" / "cofine_adapter.json", {"delta": 0.13})
        return {"delta": 0.13}

    def score(self, sr, out):
        from cofine.io import read_jsonl

        method, lam, seed = sr.model.method, sr.model.lam or 0.0, sr.model.seed or 0
        for split in sr.spec["splits"]:
            rng = np.random.default_rng([seed, zlib.crc32(split.encode()), int(100 * lam)])
            recs = []
            for r in read_jsonl(out / "data" / f"{split}.jsonl"):
                a = np.asarray(r["actions"])
                logits = rng.normal(size=(len(a), 6))
                logits[np.arange(len(a)), a] += BOOST[method] + lam
                p = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
                recs.append({"id": r["id"], "family": r["family"], "actions": r["actions"], "probs": p})
            header = {"model": "fake:base", "adapter": sr.spec["adapter"], "prompt_style": "compact"}
            write_scores(out / "scores" / sr.name / f"{split}.jsonl", header, recs, overwrite=True)
        return {}


SMALL = [
    "data.n_train=8",
    "data.n_cal=60",
    "data.n_val=40",
    "data.n_ood=20",
    "methods.seeds=[0,1]",
    "runtime.progress=false",
]


FEW = ["methods.cofine_lambdas=[0.1]"]  # 13 sub-runs: the worker-pool tests spawn one process per sub-run


def _cfg(extra=()):
    return load_experiment_config("smoke", SMALL + list(extra))


def _ran(res: dict, cfg) -> list[str]:
    """The sub-runs a run executed, in plan order (a stage's own call list stays in its worker on Ray)."""
    subs = res["run"]["subruns"]
    return [s.key for s in plan_subruns(cfg, "tiny") if s.key in subs and subs[s.key]["ran"]]


def test_plan_orders_data_train_score_and_names_runs():
    cfg = _cfg()
    subs = plan_subruns(cfg, "tiny")
    keys = [s.key for s in subs]
    assert keys[:4] == ["data/train", "data/cal", "data/val", "data/ood"]
    assert "train/ua-l0-s1" in keys and "train/cofine-l0.3-s0" in keys and "score/pretrained" in keys
    for s in subs:  # every dependency is planned before the sub-run that needs it
        assert all(keys.index(d) < keys.index(s.key) for d in s.deps)
    n_trained = 2 * (2 + len(cfg.methods.cofine_lambdas))  # UA, UI, CoFine λ... with 2 seeds
    assert sum(s.kind == "train" for s in subs) == n_trained


def test_ablation_seeds_only_change_the_other_lambdas():
    cfg = _cfg(["methods.ablation_seeds=[0]"])
    names = {s.name for s in plan_subruns(cfg, "tiny") if s.kind == "train"}
    assert {"cofine-l0.1-s0", "cofine-l0.1-s1", "cofine-l0.5-s0"} <= names
    assert "cofine-l0.5-s1" not in names


def test_sweep_with_fake_stages_writes_tables_report_and_reuses_subruns(tmp_path, backend):
    cfg = _cfg(backend)
    out = tmp_path / "exp"
    res = run_experiment(cfg, out, stages=FakeStages())
    n = len(_ran(res, cfg))
    assert n == len(plan_subruns(cfg, "tiny"))
    t1 = res["tables"]["table1"]["rows"]
    assert [r["label"] for r in t1] == ["Pre-trained", "UA", "UI", "Ours (λ=0.1)"]
    ours, ua = t1[3], t1[1]
    assert ours["n_seeds"] == 2 and ua["rel"] is None
    exp_rel = (ours["stats"]["help_rate"]["mean"] - ua["stats"]["help_rate"]["mean"]) / ua["stats"][
        "help_rate"
    ]["mean"]
    assert ours["rel"]["help_rate"] == pytest.approx(100 * exp_rel)
    assert [b["coverage_target"] for b in res["tables"]["table2"]["levels"]] == [0.85, 0.90, 0.96]
    assert [r["label"] for r in res["tables"]["table3"]["rows"]] == ["UA", "λ=0.5", "λ=0.3", "λ=0.1"]
    assert res["tables"]["table4"]["split"] == "ood"
    # conformal guarantee on exchangeable fake data: coverage near 1-α, not far below
    for r in t1:
        assert r["stats"]["coverage"]["mean"] >= 0.80
    report = (out / "REPORT.md").read_text()
    for title in (
        "**Table 1.**",
        "**Table 2.**",
        "**Table 3.**",
        "**Table 4.**",
        "Appendix A",
        "alpha_curves.png",
    ):
        assert title in report
    for f in ("alpha_curves.png", "training_curves.png", "help_rate_per_family.png", "set_size_hist.png"):
        assert (out / f).stat().st_size > 1000
    saved = json.loads((out / "results.json").read_text())
    assert saved["tables"]["table1"]["rows"][1]["label"] == "UA"
    # the report written from the typed analysis is the one results.json gives back (to_json/from_json)
    from cofine.experiments.report import render_report

    assert render_report(saved, {f: out / f for f in saved["figures"]}) == report
    # second run: everything reused, nothing executed again
    res2 = run_experiment(cfg, out, stages=FakeStages())
    assert _ran(res2, cfg) == []
    assert res2["run"]["n_reused"] == n
    assert res2["tables"]["table1"] == res["tables"]["table1"]


class PidStages(FakeStages):
    """FakeStages that report the process they ran in and whether their dependencies were done."""

    def __call__(self, sr, out: Path) -> dict:
        deps_done = all((out / "done" / f"{d.replace('/', '-')}.json").is_file() for d in sr.deps)
        return {**super().__call__(sr, out), "pid": os.getpid(), "deps_done": deps_done}


def test_parallel_sweep_runs_in_workers_after_deps_and_matches_sequential(tmp_path, backend):
    seq = run_experiment(_cfg(FEW), tmp_path / "seq", stages=FakeStages())
    cfg = _cfg([*FEW, "runtime.parallel=2", *backend])
    par = run_experiment(cfg, tmp_path / "par", stages=PidStages())
    subs = par["run"]["subruns"]
    assert len(subs) == len(plan_subruns(cfg, "tiny")) and all(s["ran"] for s in subs.values())
    assert all(s["summary"]["deps_done"] for s in subs.values())
    assert os.getpid() not in {s["summary"]["pid"] for s in subs.values()}
    nodes = {s["node"]["node"] for s in subs.values()}  # the Ray node each ran on; none on the local backend
    assert (None not in nodes) if backend else nodes == {None}
    assert par["tables"] == seq["tables"]
    again = run_experiment(cfg, tmp_path / "par", stages=PidStages())
    assert again["run"]["n_reused"] == len(subs)


def test_parallel_sweep_failure_keeps_finished_subruns_and_resumes(tmp_path, backend):
    cfg = _cfg([*FEW, "runtime.parallel=2", *backend])
    out = tmp_path / "exp"
    boom = OSError(errno.ENOSPC, "No space left on device")
    with pytest.raises(CofineError, match="disk full while running sub-run train/ua-l0-s1.*free space"):
        run_experiment(cfg, out, stages=PidStages(fail_on="train/ua-l0-s1", exc=boom))
    done = {p.name for p in (out / "done").iterdir()}
    assert "train-ua-l0-s0.json" in done and "train-ua-l0-s1.json" not in done
    assert "score-ua-l0-s1.json" not in done  # depends on the failed one: never started
    res = run_experiment(cfg, out, stages=PidStages())
    ran = [k for k, s in res["run"]["subruns"].items() if s["ran"]]
    assert "train/ua-l0-s1" in ran and "train/ua-l0-s0" not in ran


class DyingStages(PidStages):
    """Its worker process exits abruptly (as if killed) on ``fail_on``."""

    def __call__(self, sr, out: Path) -> dict:
        if sr.key == self.fail_on:
            os._exit(3)
        return super().__call__(sr, out)


def test_parallel_sweep_names_the_subruns_of_a_dead_worker_and_resumes_with_other_parallel(tmp_path):
    out = tmp_path / "exp"
    # the sub-runs in flight are listed in the order the broken futures come back, and the pool kills the
    # healthy worker too, so only "train/ua-l0-s1 is named" and "its deps had finished" are certain
    with pytest.raises(CofineError, match=r"worker process died while running [^(]*train/ua-l0-s1[^(]* \(.*same command again"):
        run_experiment(_cfg([*FEW, "runtime.parallel=2"]), out, stages=DyingStages(fail_on="train/ua-l0-s1"))
    assert all((out / "done" / f"data-{s}.json").is_file() for s in ("train", "cal"))  # deps of ua-l0-s1
    assert not (out / "done" / "train-ua-l0-s1.json").exists()
    res = run_experiment(_cfg(FEW), out, stages=FakeStages())  # runtime.* may change between resumes
    subs = res["run"]["subruns"]
    assert subs["train/ua-l0-s1"]["ran"] and not subs["data/train"]["ran"]


def test_parallel_plan_with_a_dependency_cycle_is_refused(tmp_path, backend):
    from cofine.experiments.config import RuntimeSection

    subs = [
        SubRun("data", "a", {"n": 1}, ("data/c",)),
        SubRun("data", "b", {"n": 1}, ("data/a",)),
        SubRun("data", "c", {"n": 1}, ("data/b",)),
        SubRun("data", "d", {"n": 1}),
    ]
    (tmp_path / "data").mkdir()
    with pytest.raises(CofineError, match="data/a, data/b, data/c wait on each other"):
        run_sweep(subs, tmp_path, FakeStages(), runtime=RuntimeSection(parallel=2, backend="ray" if backend else "local"))
    assert (tmp_path / "done" / "data-d.json").is_file()  # what could run, ran


class BreakingPool:
    """Stands in for ProcessPoolExecutor: runs sub-runs inline, then breaks the way a killed worker does.

    Call n of ``submit`` (1-based) does what ``plan[n]`` says: "run" = done future, "hang" = a future that
    never finishes (its worker is the one that died), "break" = raise BrokenProcessPool at submit,
    "broken" = a future whose result raises BrokenProcessPool.
    """

    plan: dict[int, str] = {}

    def __init__(self, *args, **kwargs):
        self.calls, self._processes = 0, {}

    def submit(self, fn, *args):
        from concurrent.futures import Future
        from concurrent.futures.process import BrokenProcessPool

        self.calls += 1
        what, fut = self.plan.get(self.calls, "run"), Future()
        if what == "break":
            raise BrokenProcessPool("a child process terminated abruptly")
        if what == "run":
            fut.set_result(fn(*args))
        elif what == "broken":
            fut.set_exception(BrokenProcessPool("a child process terminated abruptly"))
        return fut

    def shutdown(self, wait=True, cancel_futures=False):
        pass


@pytest.mark.parametrize("how", ["break", "broken"])
def test_a_pool_broken_at_submit_or_at_result_names_the_lost_subruns_and_keeps_the_finished(tmp_path, monkeypatch, how):
    import concurrent.futures

    # parallel=2: a and b are submitted together; a finishes, b's worker dies; the break shows at c's
    # submit ("break", the CI race: the pool is marked broken before b's future is seen) or at b's result
    monkeypatch.setattr(BreakingPool, "plan", {2: "hang", 3: "break"} if how == "break" else {2: "broken"})
    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", BreakingPool)
    subs = [SubRun("data", n, {"n": 1}) for n in ("a", "b", "c", "d")]
    (tmp_path / "data").mkdir()
    with pytest.raises(CofineError, match=r"worker process died while running data/b \(.*same command again"):
        run_sweep(subs, tmp_path, FakeStages(), parallel=2)
    assert (tmp_path / "done" / "data-a.json").is_file()


def test_different_config_in_the_same_out_dir_is_refused(tmp_path):
    out = tmp_path / "exp"
    run_experiment(_cfg(), out, stages=FakeStages())
    with pytest.raises(CofineError, match=r"different config \(data.n_val: 40 -> 41\).*new --out"):
        run_experiment(_cfg(["data.n_val=41"]), out, stages=FakeStages())
    # runtime keys may change between resumes
    run_experiment(_cfg(["runtime.score_batch_size=3"]), out, stages=FakeStages())
    # so may the analysis-only eval keys: the tables are rebuilt from the scores on disk, nothing re-runs
    fake = FakeStages()
    res = run_experiment(_cfg(["eval.spread=minmax", "eval.table2_coverages=[0.85,0.9]"]), out, stages=fake)
    assert fake.calls == [] and [b["coverage_target"] for b in res["tables"]["table2"]["levels"]] == [0.85, 0.9]
    with pytest.raises(CofineError, match=r"different config \(eval.coverage: 0.95 -> 0.9\)"):
        run_experiment(_cfg(["eval.coverage=0.9"]), out, stages=FakeStages())  # CoFine trains at 1−α


def test_a_folder_saved_before_the_newer_keys_resumes_with_their_defaults(tmp_path):
    """experiment.json written before share_prefix, data.expert and data.distribution existed: those runs
    had the defaults, so the same config resumes; another value is a different config."""
    out = tmp_path / "exp"
    run_experiment(_cfg(), out, stages=FakeStages())
    state = json.loads((out / "experiment.json").read_text())
    del state["config"]["share_prefix"], state["config"]["data"]["expert"], state["config"]["data"]["distribution"]
    (out / "experiment.json").write_text(json.dumps(state))
    fake = FakeStages()
    run_experiment(_cfg(), out, stages=fake)
    assert fake.calls == []
    with pytest.raises(CofineError, match=r"different config \(share_prefix: false -> true\).*add `share_prefix=false`"):
        run_experiment(_cfg(["share_prefix=true"]), out, stages=FakeStages())
    with pytest.raises(CofineError, match=r'different config \(data.expert: "bot" -> "optimal"\).*add `data.expert=bot`'):
        run_experiment(_cfg(["data.expert=optimal"]), out, stages=FakeStages())


def test_the_refusal_names_the_overrides_that_resume_the_saved_run(tmp_path):
    """A preset whose default changed since the folder was made: the error gives back the saved values as
    overrides, and adding them resumes without re-running anything."""
    out = tmp_path / "exp"
    run_experiment(_cfg(["data.n_val=41", "share_prefix=true"]), out, stages=FakeStages())
    with pytest.raises(CofineError) as err:
        run_experiment(_cfg(), out, stages=FakeStages())
    hint = str(err.value).split("add `")[1].split("`")[0]
    assert hint == "data.n_val=41 share_prefix=true"
    fake = FakeStages()
    run_experiment(_cfg(hint.split()), out, stages=fake)
    assert fake.calls == []
    # a key the saved run did not set has no value to give back: the folder's own config resumes it
    with pytest.raises(CofineError, match=r"different config \(train.optim.warmup_steps: .*its own config: "
                                          r"`cofine experiment .*config.yaml --out .*exp`") as err:
        run_experiment(_cfg(["data.n_val=41", "share_prefix=true", "train.optim.warmup_steps=3"]), out,
                       stages=FakeStages())
    own = str(err.value).split("`cofine experiment ")[1].split(" --out")[0]
    fake = FakeStages()
    run_experiment(load_experiment_config(own), out, stages=fake)
    assert fake.calls == []


def test_more_seeds_or_lambdas_extend_a_run_in_its_own_folder(tmp_path, backend):
    out = tmp_path / "exp"
    first = run_experiment(_cfg([*FEW, *backend]), out, stages=FakeStages())
    cfg = _cfg([*FEW, "methods.seeds=[0,1,2]", *backend])
    more = run_experiment(cfg, out, stages=FakeStages())
    assert _ran(more, cfg) == ["train/ua-l0-s2", "score/ua-l0-s2", "train/ui-s2", "score/ui-s2",
                               "train/cofine-l0.1-s2", "score/cofine-l0.1-s2"]  # only the new seed's models
    assert more["run"]["n_reused"] == first["run"]["n_subruns"]
    assert {r["n_seeds"] for r in more["tables"]["table1"]["rows"] if r["group"] != "pretrained"} == {3}
    cfg = _cfg(["methods.cofine_lambdas=[0.1,0.5]", *backend])
    lam = run_experiment(cfg, out, stages=FakeStages())
    assert _ran(lam, cfg) == ["train/cofine-l0.5-s0", "score/cofine-l0.5-s0", "train/cofine-l0.5-s1",
                              "score/cofine-l0.5-s1"]
    assert [r["label"] for r in lam["tables"]["table3"]["rows"]] == ["UA", "λ=0.5", "λ=0.1"]
    again = run_experiment(_cfg([*FEW, *backend]), out, stages=FakeStages())  # back to the first config
    assert again["tables"] == first["tables"] and _ran(again, _cfg(FEW)) == []  # nothing runs, the same tables


def test_plan_of_a_run_folder_marks_what_it_holds_and_totals_the_rest(tmp_path):
    from cofine.experiments.pipeline import check_out
    from cofine.experiments.sweep import plan_lines

    def plan(cfg) -> list[str]:
        check_out(cfg, out, "tiny")
        return plan_lines(plan_subruns(cfg, "tiny"), cfg, FakeStages(), out)

    out = tmp_path / "exp"
    fresh = plan(_cfg(FEW))
    assert not any("reused" in line for line in fresh) and not out.exists()
    run_experiment(_cfg(FEW), out, stages=FakeStages())
    more = plan(_cfg([*FEW, "methods.seeds=[0,1,2]"]))
    todo = [line.split(". ")[1].split()[0] for line in more[:-1] if "reused" not in line]
    assert todo == ["train/ua-l0-s2", "score/ua-l0-s2", "train/ui-s2", "score/ui-s2",
                    "train/cofine-l0.1-s2", "score/cofine-l0.1-s2"]  # what the run would run (the test above)
    n_done = len(plan_subruns(_cfg(FEW), "tiny"))
    assert f"({n_done} of {n_done + 6} sub-runs done in {out}, reused)" in more[-1]
    total = lambda lines: int(lines[-1].split("~")[1].split(" min")[0])  # noqa: E731
    assert total(plan(_cfg(FEW))) == 0 < total(fresh)
    with pytest.raises(CofineError, match=r"holds a run of a different config \(data.n_val: 40 -> 30\)"):
        plan(_cfg(["data.n_val=30"]))  # --plan refuses what the run would refuse


def test_non_experiment_folder_is_refused(tmp_path):
    (tmp_path / "x.txt").write_text("mine")
    with pytest.raises(CofineError, match="not empty and holds no cofine experiment"):
        run_experiment(_cfg(), tmp_path, stages=FakeStages())
    with pytest.raises(CofineError, match="is a file, not a folder"):
        run_experiment(_cfg(), tmp_path / "x.txt", stages=FakeStages())
    assert (tmp_path / "x.txt").read_text() == "mine"


def test_corrupt_experiment_state_is_refused_and_kept(tmp_path):
    out = tmp_path / "exp"
    run_experiment(_cfg(), out, stages=FakeStages())
    (out / "experiment.json").write_text('{"kind": "cofine-exp')
    with pytest.raises(CofineError, match=r"experiment.json is not valid JSON .*restore it, or pass a new --out"):
        run_experiment(_cfg(), out, stages=FakeStages())
    assert (out / "experiment.json").read_text() == '{"kind": "cofine-exp'


def test_disk_full_keeps_finished_subruns_and_resumes(tmp_path, backend):
    cfg = _cfg(backend)
    out = tmp_path / "exp"
    boom = OSError(errno.ENOSPC, "No space left on device")
    with pytest.raises(CofineError, match="disk full while running sub-run train/ua-l0-s1.*free space"):
        run_experiment(cfg, out, stages=FakeStages(fail_on="train/ua-l0-s1", exc=boom))
    done = sorted(p.name for p in (out / "done").iterdir())
    assert "train-ua-l0-s0.json" in done and "train-ua-l0-s1.json" not in done
    before = (out / "done" / "train-ua-l0-s0.json").read_bytes()
    res = run_experiment(cfg, out, stages=FakeStages())
    assert _ran(res, cfg) == [s.key for s in plan_subruns(cfg, "tiny")  # picks up exactly where it stopped
                              if f"{s.kind}-{s.name}.json" not in done]
    assert "train/ua-l0-s1" in _ran(res, cfg)
    assert (out / "done" / "train-ua-l0-s0.json").read_bytes() == before


def test_disk_full_is_recognised_through_wrapping():
    inner = OSError(errno.ENOSPC, "No space left on device")
    try:
        try:
            raise inner
        except OSError as e:
            raise RuntimeError("file write failed") from e
    except RuntimeError as outer:
        assert is_disk_full(outer)
    assert not is_disk_full(RuntimeError("other"))


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full (Linux)")
def test_checkpoint_write_on_full_disk_is_recognised():
    """torch.save's own errors carry no errno; checkpoints are written so that ENOSPC survives (as the
    cause of the CofineError naming the file)."""
    import torch

    from cofine.training.checkpoint import _save

    with pytest.raises(CofineError, match="/dev/full: No space left on device") as info:
        _save({"w": torch.zeros(1000)}, Path("/dev/full"))
    assert is_disk_full(info.value)


def test_disk_full_while_writing_the_report_names_the_fix(tmp_path, monkeypatch):
    import cofine.experiments.pipeline as pipeline

    def full(*a, **k):
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError as e:  # what atomic_open does when its temp file cannot be made
            raise CofineError(
                "cannot write REPORT.md: No space left on device; choose a writable path"
            ) from e

    monkeypatch.setattr(pipeline, "write_report", full)
    out = tmp_path / "exp"
    with pytest.raises(CofineError, match="disk full while writing to .*finished sub-runs are kept"):
        run_experiment(_cfg(), out, stages=FakeStages())
    assert any((out / "done").iterdir())


def test_eta_is_measured_per_class_counts_every_unfinished_subrun_and_the_rest_of_the_running_ones(monkeypatch):
    from cofine.experiments import sweep

    clock = [1000.0]
    monkeypatch.setattr(sweep.time, "monotonic", lambda: clock[0])
    a, c = SubRun("train", "a", {}), SubRun("train", "c", {})
    b = SubRun("score", "a", {}, ("train/a",))
    d = SubRun("train", "d", {})
    prog = Progress([a, b, c, d], parallel=2, stream=False)
    assert prog.eta() == (0.0, ["score", "train"])  # nothing timed: no figure, the classes are named
    prog.say(1, a, "started")
    prog.say(3, c, "started")  # c starts before b (b waits on a)
    clock[0] += 40.0
    prog.record(a, 40.0)  # one train took 40 s: c (40 s in) has 0 left, d 40 s; score not timed yet
    assert prog.eta() == (pytest.approx(40.0 / 2), ["score"])
    prog.record(SubRun("score", "x", {}), 10.0)
    assert prog.eta() == (pytest.approx((40.0 + 10.0) / 2), [])
    clock[0] += 5.0  # c runs past the mean: never negative
    assert prog.eta()[0] == pytest.approx((40.0 + 10.0) / 2)


def test_invocation_history_keeps_the_wall_clock_of_the_runs_that_ran_subruns(tmp_path, capsys):
    out = tmp_path / "exp"
    first = run_experiment(_cfg(), out, stages=FakeStages())
    again = run_experiment(_cfg(), out, stages=FakeStages())  # everything reused: a re-analysis
    hist = again["run"]["invocations"]
    assert [h["n_ran"] for h in hist] == [first["run"]["n_subruns"], 0]
    assert hist[0]["elapsed_s"] == first["run"]["elapsed_s"]
    assert json.loads((out / "invocations.json").read_text())["invocations"] == hist
    # a folder from before the history: it starts from the last results.json
    (out / "invocations.json").unlink()
    third = run_experiment(_cfg(), out, stages=FakeStages())
    assert [h["n_ran"] for h in third["run"]["invocations"]] == [0, 0]
    (out / "invocations.json").write_text("{not json")  # a finished sweep never fails over its history
    fourth = run_experiment(_cfg(), out, stages=FakeStages())
    assert [h["n_ran"] for h in fourth["run"]["invocations"]] == [0]
    assert "invocations.json is not valid JSON" in capsys.readouterr().err.replace("\n", " ")
    (out / "invocations.json").write_text('{"other": 1}')
    run_experiment(_cfg(), out, stages=FakeStages())
    assert "invocations.json lacks the invocation fields; starting a new wall-clock history" in capsys.readouterr().err

