"""The experiment keys ``methods.labels`` (the truth models are trained on), ``data.expert`` (whose actions
label the scenarios) and ``share_prefix`` (every forward runs a batch's shared first tokens once):
validation, the sub-runs' specs, the estimate, the tables, and tiny sweeps that go through them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cofine.errors import CofineError
from cofine.experiments import load_experiment_config, plan_subruns
from cofine.experiments.stages import train_overrides
from cofine.experiments.sweep import (
    A_PRIORI_COSTS,
    COSTS,
    EXPERT,
    LABEL_TAGS,
    Group,
    Model,
    a_priori_seconds,
)

FEW = ["methods.seeds=[0]", "methods.cofine_lambdas=[0.1]", "methods.ui=false"]


@pytest.mark.parametrize("bad, says", [
    (["data.expert=oracle"], "data.expert: unknown expert 'oracle'"),
    (["data.distribution=textworld", "data.expert=optimal"], "data.expert applies to babyai only"),
])
def test_a_bad_expert_is_refused_naming_the_key(bad, says):
    with pytest.raises(CofineError, match=says):
        load_experiment_config("smoke", bad)


def test_the_bots_specs_are_unchanged_and_the_optimal_expert_reaches_every_babyai_data_split():
    bot = {s.key: s.spec for s in plan_subruns(load_experiment_config("smoke", FEW), "tiny")}
    opt = {s.key: s.spec for s in plan_subruns(load_experiment_config("smoke", [*FEW, "data.expert=optimal"]), "tiny")}
    assert bot.keys() == opt.keys()
    assert not any("expert" in spec for spec in bot.values())  # the default run's done-markers still match
    generated = [k for k, spec in bot.items() if k.startswith("data/") and "distribution" in spec]
    assert generated == ["data/train", "data/cal", "data/val", "data/ood"]
    for key, spec in opt.items():
        assert spec.get("expert") == ("optimal" if key in generated else None), key
        assert spec == {**bot[key], **({"expert": "optimal"} if key in generated else {})}


def test_share_prefix_reaches_the_prefix_pass_every_score_and_every_training_run(tmp_path):
    plain = plan_subruns(load_experiment_config("smoke", [*FEW, "train.lora.top_layers=1"]), "tiny")
    shared = plan_subruns(load_experiment_config("smoke", [*FEW, "train.lora.top_layers=1", "share_prefix=true"]), "tiny")
    assert not any("share_prefix" in s.spec for s in plain)
    model_runs = [s for s in shared if s.kind in ("train", "score") or "prefix_of" in s.spec]
    assert {s.key for s in model_runs} >= {"data/prefix-train", "score/pretrained", "train/ua-l0-s0",
                                           "score/cofine-l0.1-s0"}
    assert all(s.spec["share_prefix"] is True for s in model_runs)
    assert not any("share_prefix" in s.spec for s in shared if s not in model_runs)  # the scenarios do not change
    train = next(s for s in shared if s.kind == "train")
    assert "model.share_prefix=true" in train_overrides(train.spec, tmp_path / "data", {})
    assert not any(o.startswith("model.share_prefix") for o in train_overrides(
        next(s for s in plain if s.kind == "train").spec, tmp_path / "data", {}))


def test_share_prefix_cannot_be_set_per_training_run():
    cfg = load_experiment_config("smoke", [*FEW, "train.model.share_prefix=true"])
    train = next(s for s in plan_subruns(cfg, "tiny") if s.kind == "train")
    with pytest.raises(CofineError, match="train.model.share_prefix' is set by the experiment.*use 'share_prefix'"):
        train_overrides(train.spec, Path("data"), {})


def test_the_estimate_scales_the_prompt_costs_by_the_measured_factors_only():
    factors = COSTS.share_prefix
    assert 0 < factors["prompt"] < 1 and 0 < factors["prompt_top"] <= 1
    costs = A_PRIORI_COSTS["cpu-fp32-avx2"]
    steps = {"train": 8.0, "cal": 8.0, "val": 8.0, "ood": 8.0}
    over = ["train.lora.top_layers=4"]
    plain_cfg = load_experiment_config("quick", [*over, "share_prefix=false"])
    shared_cfg = load_experiment_config("quick", [*over, "share_prefix=true"])
    plain = {s.key: s for s in plan_subruns(plain_cfg, "embedded")}
    shared = {s.key: s for s in plan_subruns(shared_cfg, "embedded")}

    def seconds(cfg, sub):
        return a_priori_seconds(sub, cfg, costs, steps, lambda spec: (2400, 2))

    for key, prompt_unit in (("data/prefix-train", "prompt"), ("score/pretrained", "prompt"),
                             ("score/ua-l0-s0", "prompt_top")):
        assert seconds(shared_cfg, shared[key]) == pytest.approx(seconds(plain_cfg, plain[key]) * factors[prompt_unit])
    assert seconds(shared_cfg, shared["data/train"]) == seconds(plain_cfg, plain["data/train"])
    # training: its examples cost the same; only its δ passes over M_cal are scaled
    d = plain_cfg.data
    n_cal_prompts = 3 * 8.0 * (d.n_cal_train or d.n_cal)  # (recalibrations + 1) x steps x δ's scenarios
    saved = n_cal_prompts * costs["prompt_top"] * (1 - factors["prompt_top"])
    assert seconds(plain_cfg, plain["train/ua-l0-s0"]) - seconds(shared_cfg, shared["train/ua-l0-s0"]) == (
        pytest.approx(saved))


@pytest.mark.slow
def test_a_sweep_with_the_optimal_expert_and_shared_prefixes(tmp_path):
    """The tiny model through the whole sweep with both keys: the data follow the optimal expert, one
    prefix cache of the shared-prefix setup serves training and scoring, and the pre-trained scores
    match the plain path's within fp32 rounding."""
    from cofine.cli.main import main
    from cofine.envs import generate_dataset
    from cofine.experiments.stages import split_episodes
    from cofine.io import read_jsonl
    from cofine.scores_file import read_scores
    from cofine.scoring import Scorer, load_model

    out = tmp_path / "run"
    args = ["experiment", "smoke", "--out", str(out), "runtime.progress=false", *FEW, "data.n_train=24",
            "data.n_cal=12", "data.n_val=12", "data.n_ood=6", "train.lora.top_layers=1", "share_prefix=true",
            "data.expert=optimal"]
    assert main(args) == 0
    cfg = load_experiment_config("smoke", args[4:])
    val = read_jsonl(out / "data" / "val.jsonl")
    want, _ = generate_dataset("babyai", "val", 12, seed=cfg.data.seed, families=cfg.data.families, workers=1,
                               horizon_cap=cfg.data.horizon_cap, progress=False, expert="optimal")
    assert val == want and all(r["expert"] == "optimal" for r in val)
    assert all(a in step["optimal"] for r in val for a, step in zip(r["actions"], r["steps"], strict=True))

    (setup,) = (out / "prefix-cache").iterdir()  # the prefix pass, δ and every scoring share one setup
    assert json.loads((setup / "MANIFEST.json").read_text())["setup"].endswith("|shared-prefix")
    for name in ("ua-l0-s0", "cofine-l0.1-s0"):
        assert "share_prefix: true" in (out / "runs" / name / "config.yaml").read_text()

    header, rows = read_scores(out / "scores" / "pretrained" / "val.jsonl")
    loaded = load_model("tiny", dtype=cfg.dtype)
    plain = Scorer(loaded, progress=False).score_episodes(split_episodes(out / "data" / "val.jsonl", cfg.style))
    got = [np.asarray(row["probs"], dtype=np.float64) for row in rows]
    flat_plain = np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in plain])
    flat_got = np.concatenate([g.ravel() for g in got])
    assert flat_got.shape == flat_plain.shape
    assert np.nanmax(np.abs(flat_got - flat_plain)) < 1e-5


@pytest.mark.parametrize("labels, says", [
    ("[optimal_set]", "including expert"), ("[expert, expert]", "distinct"), ("[expert, oracle]", "distinct kinds of"),
])
def test_bad_label_kinds_are_refused(labels, says):
    with pytest.raises(CofineError, match=f"methods.labels .*{says}"):
        load_experiment_config("smoke", [f"methods.labels={labels}"])
    with pytest.raises(CofineError, match="optimal_set needs babyai data"):
        load_experiment_config("textworld-quick", ["methods.labels=[expert, optimal_set]"])


def test_the_label_kinds_are_the_training_layers():
    from cofine.training import TrainConfig
    from cofine.training.losses import LABELS

    assert TrainConfig().labels == EXPERT and {EXPERT, *LABEL_TAGS} == set(LABELS)


def test_another_label_kind_adds_ua_and_the_main_cofine_per_seed_and_leaves_the_papers_specs():
    cfg = [*FEW, "methods.seeds=[0, 1]", "methods.cofine_lambdas=[0.1, 0.5]"]
    plain = {s.key: s for s in plan_subruns(load_experiment_config("smoke", cfg), "tiny")}
    both = {s.key: s for s in plan_subruns(load_experiment_config("smoke", [*cfg, "methods.labels=[expert, optimal_set]"]),
                                           "tiny")}
    assert all(both[k].spec == s.spec for k, s in plain.items())  # a finished paper run extends in place
    added = sorted(set(both) - set(plain))
    assert added == sorted(f"{kind}/{m}-s{seed}-oset" for kind in ("train", "score") for m in ("ua-l0", "cofine-l0.1")
                           for seed in (0, 1))
    train = both["train/cofine-l0.1-s1-oset"]
    assert train.spec["labels"] == "optimal_set" and train.model == Model("cofine", 0.1, 1, "optimal_set")
    assert "labels=optimal_set" in train_overrides(train.spec, Path("data"), {})
    assert not any(o.startswith("labels=") for o in train_overrides(plain["train/ua-l0-s0"].spec, Path("data"), {}))
    own = load_experiment_config("smoke", [*FEW, "train.labels=optimal_set"])
    with pytest.raises(CofineError, match="train.labels' is set by the experiment.*use 'methods.labels'"):
        train_overrides(next(s for s in plan_subruns(own, "tiny") if s.kind == "train").spec, Path("data"), {})


def test_a_groups_key_names_its_labels_and_reads_back():
    for g in (Group("ua"), Group("cofine", 0.1), Group("ua", None, "optimal_set"), Group("cofine", 0.5, "optimal_set")):
        assert Group.parse(g.key) == g
    assert Group("cofine", 0.1, "optimal_set").key == "cofine-l0.1+oset"
    assert Group("ua", None, "optimal_set").label == "UA, O(t) labels"
    order = sorted([Group("cofine", 0.1, "optimal_set"), Group("ua", None, "optimal_set"), Group("cofine", 0.1),
                    Group("ua"), Group("pretrained")], key=lambda g: g.rank)
    assert [g.key for g in order] == ["pretrained", "ua", "cofine-l0.1", "ua+oset", "cofine-l0.1+oset"]


@pytest.mark.slow
def test_a_finished_run_extended_with_optimal_set_labels_reuses_it_and_compares_both(tmp_path, capsys):
    from cofine.cli.main import main
    from cofine.experiments.analysis import Analysis
    from cofine.experiments.tables import render_table

    out = tmp_path / "run"
    args = ["experiment", "smoke", "--out", str(out), "runtime.progress=false", *FEW, "data.n_train=24",
            "data.n_cal=30", "data.n_val=12", "data.n_ood=0"]
    assert main(args) == 0
    first = json.loads((out / "results.json").read_text())
    capsys.readouterr()
    assert main([*args, "methods.labels=[expert, optimal_set]"]) == 0
    err = capsys.readouterr().err
    assert err.count("done earlier, reused") == len(first["run"]["subruns"])
    res = json.loads((out / "results.json").read_text())
    t1 = res["tables"]["table1"]
    assert [r["label"] for r in t1["rows"]] == ["Pre-trained", "UA", "Ours (λ=0.1)", "UA, O(t) labels",
                                                "Ours (λ=0.1), O(t) labels"]
    assert t1["rows"][:3] == first["tables"]["table1"]["rows"] and t1["differences"] == first["tables"]["table1"]["differences"]
    assert [(c["b"], c["a"]) for c in t1["comparisons"]] == [("cofine-l0.1+oset", "ua+oset"), ("ua+oset", "ua"),
                                                            ("cofine-l0.1+oset", "cofine-l0.1")]
    assert t1["rows"][3]["rel"] is not None  # against the paper's UA, like every other row
    for c in t1["comparisons"]:
        assert set(c["ci"]) >= {"set_size", "help_rate", "coverage"}
    text = render_table("table1", Analysis.from_json(res).tables["table1"], 0.95, 12)
    assert "_ua+oset − ua, paired 95% bootstrap" in text and "_cofine-l0.1+oset − ua+oset, paired" in text
    cfg = json.loads((out / "runs" / "ua-l0-s0-oset" / "meta.json").read_text())
    assert cfg["base_model"] == "tiny:0"
    assert "labels: optimal_set" in (out / "runs" / "ua-l0-s0-oset" / "config.yaml").read_text()
    assert "labels: expert" in (out / "runs" / "ua-l0-s0" / "config.yaml").read_text()
