"""Experiment configs and presets: bad input gives one clear error naming the key/preset and the fix."""

from __future__ import annotations

from pathlib import Path

import pytest

from cofine.cli.main import main
from cofine.config import diff_keys
from cofine.errors import CofineError
from cofine.experiments import load_experiment_config, presets
from cofine.experiments.stages import train_overrides
from cofine.scoring.models import resolve_model

PRESETS = ("smoke", "quick", "cpu", "paper")


def test_all_presets_load_and_name_their_command():
    assert set(PRESETS) <= set(presets())
    for name in PRESETS:
        cfg = load_experiment_config(name)
        assert cfg.name == name
        from cofine.experiments.config import resolve_config_path

        first = resolve_config_path(name).read_text().splitlines()[0]
        assert first.startswith("# cofine experiment ") and name in first


def test_presets_keep_the_papers_protocol():
    paper = load_experiment_config("paper")
    d = paper.data
    assert (d.n_train, d.n_cal, d.n_val, d.n_ood) == (4000, 400, 400, 80)
    assert paper.methods.seeds == [0, 1, 2] and paper.methods.cofine_lambdas == [0.1, 0.3, 0.5]
    assert paper.eval.coverage == 0.95 and paper.eval.table2_coverages == [0.85, 0.90, 0.96]
    assert paper.style == "paper" and not paper.warm_start.enabled  # Appendix A prompt, models from the base
    assert "lora" not in paper.train and paper.train["optim"]["lr"] == 5e-5
    for name in ("quick", "cpu"):  # the issue-10 CPU recipe
        cfg = load_experiment_config(name)
        assert cfg.style == "focus" and cfg.train["lora"]["top_layers"] == 4 and cfg.share_prefix
    assert not paper.share_prefix and not load_experiment_config("smoke").share_prefix
    # balanced draws measured on quick over three seeds; cpu's warm starts not yet
    assert load_experiment_config("quick").train["optim"]["sampling"] == "balanced"
    assert "sampling" not in load_experiment_config("cpu").train["optim"]
    assert load_experiment_config("cpu").warm_start.enabled
    assert load_experiment_config("smoke").model == "tiny"


def test_unknown_key_and_wrong_type(tmp_path):
    with pytest.raises(CofineError, match="unknown config key 'data.n_tran'.*valid keys:.*n_train"):
        load_experiment_config("smoke", ["data.n_tran=5"])
    with pytest.raises(CofineError, match="'data.n_val' must be an integer"):
        load_experiment_config("smoke", ["data.n_val=many"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nmethods:\n  seeds: 3\n")
    with pytest.raises(CofineError, match="'methods.seeds' must be a list"):
        load_experiment_config(str(bad))


def test_value_checks():
    with pytest.raises(CofineError, match=r"coverage level 1.5 must be in \(0, 1\)"):
        load_experiment_config("smoke", ["eval.coverage=1.5"])
    with pytest.raises(CofineError, match="main_lambda=0.2 must be one of"):
        load_experiment_config("smoke", ["methods.main_lambda=0.2"])
    with pytest.raises(CofineError, match="eval.spread"):
        load_experiment_config("smoke", ["eval.spread=iqr"])
    with pytest.raises(CofineError, match="style 'fancy' is not a prompt style; choose one of paper, compact, focus"):
        load_experiment_config("smoke", ["style=fancy"])


def test_unknown_preset_lists_the_presets():
    with pytest.raises(CofineError, match="unknown experiment preset 'smok'; presets: .*smoke"):
        load_experiment_config("smok")
    with pytest.raises(CofineError, match="does not exist"):
        load_experiment_config("nowhere/x.yaml")


def test_cli_reports_errors_on_one_line(capsys):
    assert main(["experiment", "nosuchpreset"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cofine: error: unknown experiment preset 'nosuchpreset'") and "\n" not in err
    assert main(["experiment", "smoke", "data.bogus=1"]) == 2
    assert "unknown config key 'data.bogus'" in capsys.readouterr().err
    assert main(["experiment", "smoke", "dtype=fp16", "--plan"]) == 2  # the experiment's own key, not train.*
    assert "cofine: error: dtype 'fp16' is not one of auto, bf16, fp32; fix dtype in the config" in capsys.readouterr().err
    assert main(["experiment", "smoke", "train.optim.lrr=1", "--plan"]) == 2
    err = capsys.readouterr().err
    assert "train.*: unknown config key 'optim.lrr'" in err and "train.<key>" in err


def test_train_section_cannot_override_what_the_experiment_sets():
    cfg = load_experiment_config("smoke", ["train.method.name=ui"])
    spec = {
        "train": cfg.train,
        "model": "tiny",
        "dtype": None,
        "style": "compact",
        "seed": 0,
        "method": "ua",
        "lambda": 0.0,
        "alpha": 0.05,
    }
    with pytest.raises(CofineError, match="'train.method.name' is set by the experiment.*methods"):
        train_overrides(spec, Path("d"), {})
    spec["train"] = {"optim": {"lr": 5e-5, "epochs": 2}, "curriculum": None}
    ov = train_overrides(spec, Path("d"), {"progress": False})
    assert "optim.lr=5.0e-05" in ov and "curriculum=null" in ov and "method.name=ua" in ov


def test_diff_keys_and_model_resolution(tmp_path):
    assert diff_keys({"a": {"b": 1, "c": 2}}, {"a": {"b": 1, "c": 3}, "d": 0}) == ["a.c", "d"]
    assert resolve_model("tiny", "embedded") == ("tiny", None)
    local = tmp_path / "gemma"
    local.mkdir()
    assert resolve_model(str(local), "embedded")[0] == str(local)
    model, note = resolve_model("no-such-org/no-such-model-xyz", "embedded")
    assert model == "embedded" and "fallback" in note
    assert resolve_model("no-such-org/no-such-model-xyz", None) == ("no-such-org/no-such-model-xyz", None)


def test_cli_plan_accepts_options_before_and_after_overrides(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default --out, runs/experiments/<name>, is then this test's own
    assert main(["experiment", "smoke", "--plan", "--out", str(tmp_path / "o"), "methods.seeds=[0]"]) == 0
    out = capsys.readouterr().out
    assert "train/ua-l0-s0" in out and "train/ua-l0-s1" not in out and "a-priori estimate" in out
    assert not (tmp_path / "o").exists()  # --plan runs nothing
    assert main(["experiment", "--plan", "smoke", "data.n_val=5"]) == 0
    assert main(["experiment", "smoke", "--bogus"]) == 2


def test_parallel_must_be_positive():
    with pytest.raises(CofineError, match="runtime.parallel"):
        load_experiment_config("smoke", ["runtime.parallel=0"])


def test_bad_family_or_missing_model_fails_before_the_run_folder_is_claimed(tmp_path, capsys):
    with pytest.raises(CofineError, match=r"data.families: unknown mission family 'Foo'; choose from GoTo"):
        load_experiment_config("smoke", ["data.families=[Foo]"])
    out = tmp_path / "run"
    assert main(["experiment", "smoke", "--out", str(out), f"model={tmp_path / 'nosuch'}"]) == 2
    assert "does not exist; pass an existing folder" in capsys.readouterr().err
    assert not out.exists()  # nothing claimed: the fixed command may use the same --out


def test_plan_costs_row_follows_the_dtype_auto_resolves_to(monkeypatch, capsys, tmp_path):
    monkeypatch.chdir(tmp_path)  # not a checkout whose runs/experiments/quick holds a finished run
    import cofine.scoring.device as device
    from cofine.experiments.sweep import A_PRIORI_COSTS, a_priori_row

    monkeypatch.setattr(device.torch.cuda, "is_available", lambda: False)
    cfg = load_experiment_config("quick")
    monkeypatch.setattr(device, "cpu_has_avx512", lambda: True)
    monkeypatch.setattr(device, "cpu_supports_bf16", lambda: True)
    assert a_priori_row(cfg) == "cpu-bf16"
    assert a_priori_row(load_experiment_config("quick", ["dtype=fp32"])) == "cpu-fp32"
    monkeypatch.setattr(device, "cpu_supports_bf16", lambda: False)
    assert a_priori_row(cfg) == "cpu-fp32"
    monkeypatch.setattr(device, "cpu_has_avx512", lambda: False)
    assert a_priori_row(cfg) == "cpu-fp32-avx2"
    assert a_priori_row(load_experiment_config("smoke")) == "tiny"
    assert set(A_PRIORI_COSTS) == {"cpu-bf16", "cpu-fp32", "cpu-fp32-avx2", "cuda", "tiny"}
    # the same plan costs more where the CPU computes in fp32, and the total names the row it used
    totals = {}
    for row, bf16, avx512 in (("cpu-bf16", True, True), ("cpu-fp32", False, True), ("cpu-fp32-avx2", False, False)):
        monkeypatch.setattr(device, "cpu_supports_bf16", lambda bf16=bf16: bf16)
        monkeypatch.setattr(device, "cpu_has_avx512", lambda avx512=avx512: avx512)
        assert main(["experiment", "quick", "--plan"]) == 0
        last = capsys.readouterr().out.strip().splitlines()[-1]
        assert f"A_PRIORI_COSTS['{row}']" in last
        totals[row] = int(last.split("~")[1].split(" min")[0])
    assert totals["cpu-fp32"] > 2 * totals["cpu-bf16"] and totals["cpu-fp32-avx2"] > 1.5 * totals["cpu-fp32"]


def test_plan_counts_the_steps_of_the_scenarios_the_sweep_will_generate():
    from cofine.envs import generate_dataset
    from cofine.experiments import plan_subruns
    from cofine.experiments.stages import PLAN_SAMPLE, RealStages

    def steps(families: str, n_train: int) -> tuple[float, float]:
        cfg = load_experiment_config("smoke", [f"data.families=[{families}]", f"data.n_train={n_train}"])
        train = next(s for s in plan_subruns(cfg, "tiny") if s.key == "data/train")
        records, _ = generate_dataset("babyai", "train", n_train, seed=cfg.data.seed, families=[families],
                                      workers=1, progress=False)
        first = records[:PLAN_SAMPLE]  # the sample is the split's own first scenarios
        return RealStages(cfg).mean_steps(train), sum(len(r["actions"]) for r in first) / len(first)

    got, want = steps("GoTo", PLAN_SAMPLE + 8)
    assert got == want
    long, want_long = steps("PickUpThenGoTo", 6)  # fewer scenarios than the sample: all of them
    assert long == want_long and long > got  # the plan follows the families' horizons
