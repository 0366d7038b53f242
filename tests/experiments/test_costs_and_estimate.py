"""The a-priori cost table (costs.yaml) and the estimate `cofine experiment` prints before it starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from cofine.errors import CofineError
from cofine.experiments import load_experiment_config, plan_subruns
from cofine.experiments.sweep import (
    A_PRIORI_COSTS,
    A_PRIORI_PROVENANCE,
    _estimate,
    load_costs,
    opening_lines,
    plan_lines,
)


class CountingStages:
    """Only what the estimate reads: prompts per scenario and the examples of a training sub-run."""

    def mean_steps(self, subrun) -> float:
        return 8.0

    def train_examples(self, spec: dict, out: Path, steps: float) -> tuple[int, int]:
        return 2400, 2

    def check(self, subruns, out: Path) -> None:
        pass


def _cpu(monkeypatch, bf16: bool, avx512: bool) -> None:
    import cofine.scoring.device as device

    monkeypatch.setattr(device.torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(device, "cpu_supports_bf16", lambda: bf16)
    monkeypatch.setattr(device, "cpu_has_avx512", lambda: avx512)


def test_the_cost_table_is_data_with_each_rows_provenance():
    assert A_PRIORI_COSTS == {  # the figures --plan has always used
        "cpu-bf16": {"prompt": 0.13, "prompt_top": 0.04, "example": 0.5, "example_top": 0.2, "scenario": 0.005},
        "cpu-fp32": {"prompt": 0.73, "prompt_top": 0.165, "example": 2.2, "example_top": 0.48, "scenario": 0.005},
        "cpu-fp32-avx2": {"prompt": 1.17, "prompt_top": 0.4, "example": 4.7, "example_top": 1.0, "scenario": 0.005},
        "cuda": {"prompt": 0.01, "prompt_top": 0.005, "example": 0.04, "example_top": 0.02, "scenario": 0.005},
        "tiny": {"prompt": 0.004, "prompt_top": 0.004, "example": 0.0125, "example_top": 0.0125, "scenario": 0.005},
    }
    for row, prov in A_PRIORI_PROVENANCE.items():
        assert {"cpu", "date", "run", "measured"} <= set(prov), row
        assert len(prov["date"]) == 10 and prov["date"].startswith("20"), row


def test_a_bad_cost_table_is_an_error_naming_the_file_and_row(tmp_path):
    bad = tmp_path / "costs.yaml"
    bad.write_text("rows:\n  cpu-x: {prompt: 0.1, prompt_top: fast, example: 1, example_top: 1, scenario: 0}\n")
    with pytest.raises(CofineError, match=r"costs\.yaml: row 'cpu-x' needs a number >= 0 for each of prompt"):
        load_costs(bad)
    bad.write_text("cpu-x: 1\n")
    with pytest.raises(CofineError, match="no 'rows' mapping"):
        load_costs(bad)
    bad.write_text("rows:\n  cpu-x: {prompt: 0.1, prompt_top: 0.05, example: 1, example_top: 1, scenario: 0}\n"
                   "share_prefix: {prompt_scale: 0.5}\n")
    table = load_costs(bad)  # one read gives every block; a missing factor is 1 (or TextWorld's default)
    assert table.rows == {"cpu-x": {"prompt": 0.1, "prompt_top": 0.05, "example": 1.0, "example_top": 1.0,
                                    "scenario": 0.0}}
    assert table.share_prefix == {"prompt": 0.5, "prompt_top": 1.0}
    assert table.textworld == {"prompt_scale": 2.0, "game": 12.0, "cached_game": 0.4}


@pytest.mark.parametrize("bf16, avx512, row", [(True, True, "cpu-bf16"), (False, True, "cpu-fp32"),
                                               (False, False, "cpu-fp32-avx2")])
def test_the_opening_lines_give_the_plans_estimate_and_say_why_fp32_is_slower(monkeypatch, tmp_path, bf16, avx512,
                                                                               row):
    _cpu(monkeypatch, bf16, avx512)
    cfg = load_experiment_config("quick")
    subs, stages, out = plan_subruns(cfg, "embedded"), CountingStages(), tmp_path / "run"
    total = plan_lines(subs, cfg, stages, out)[-1]
    assert f"A_PRIORI_COSTS['{row}']" in total
    minutes = total.split("~")[1].split(" min")[0]
    lines = opening_lines(subs, cfg, stages, out)
    assert lines[0].startswith(f"cofine experiment quick: estimate ~{minutes} min on this machine (a-priori, from "
                               f"--plan's figures for {row}, 2 sub-runs at a time; an estimate")
    slower = [line for line in lines if "slower here" in line]
    if bf16:
        assert not slower
    else:
        (slower,) = slower
        assert "no native bf16" in slower and "computes in fp32" in slower
        assert ("without AVX-512" in slower) == (not avx512)
        monkeypatch.setattr("cofine.scoring.device.cpu_supports_bf16", lambda: True)
        bf16_minutes = plan_lines(subs, cfg, stages, out)[-1].split("~")[1].split(" min")[0]
        assert f"with native bf16 (e.g. AMX) the same plan is ~{bf16_minutes} min" in slower
        assert int(bf16_minutes) < int(minutes)
    assert "quicker: `cofine experiment smoke`" in lines[-1] and "about 2 min" in lines[-1]


def test_fp32_asked_for_is_said_as_the_reason_and_smoke_offers_nothing_quicker(monkeypatch, tmp_path):
    _cpu(monkeypatch, True, True)
    cfg = load_experiment_config("quick", ["dtype=fp32"])
    lines = opening_lines(plan_subruns(cfg, "embedded"), cfg, CountingStages(), tmp_path)
    assert any("slower here: dtype fp32 was asked for" in line for line in lines)
    cfg = load_experiment_config("smoke")
    (line,) = opening_lines(plan_subruns(cfg, "tiny"), cfg, CountingStages(), tmp_path)
    assert line.startswith("cofine experiment smoke: estimate ~") and "tiny" in line


def test_the_run_prints_the_estimate_first_once_the_folder_is_claimed(monkeypatch, tmp_path, capsys):
    import cofine.experiments.pipeline as pipeline
    from cofine.experiments import run_experiment

    class Started(Exception):
        pass

    def sweep(*args, **kwargs):
        raise Started(capsys.readouterr().err)

    monkeypatch.setattr(pipeline, "run_sweep", sweep)
    cfg = load_experiment_config("smoke")
    with pytest.raises(Started) as started:
        run_experiment(cfg, tmp_path / "run", stages=CountingStages(), estimate=True)
    assert str(started.value).startswith("cofine experiment smoke: estimate ~")
    assert (tmp_path / "run" / "config.yaml").is_file()  # after prepare_out: a refused folder prints no estimate
    with pytest.raises(Started) as started:
        run_experiment(cfg, tmp_path / "run2", stages=CountingStages())
    assert "estimate" not in str(started.value)


def test_the_cli_asks_the_run_for_its_estimate(monkeypatch, tmp_path):
    import cofine.experiments

    seen = {}

    def fake_run(cfg, out, command=None, estimate=False):
        seen.update(name=cfg.name, estimate=estimate)
        raise KeyboardInterrupt

    monkeypatch.setattr(cofine.experiments, "run_experiment", fake_run)
    from cofine.cli.main import main

    assert main(["experiment", "smoke", "--out", str(tmp_path / "run")]) == 130
    assert seen == {"name": "smoke", "estimate": True}


def test_measure_times_this_machine_and_scales_the_example_costs_by_the_same_ratio(tmp_path):
    from cofine.experiments.stages import RealStages

    cfg = load_experiment_config("smoke", ["train.lora.top_layers=1"])
    subs = plan_subruns(cfg, "tiny")
    row = A_PRIORI_COSTS["tiny"]
    costs, what = RealStages(cfg).measure_costs(subs, row)
    assert costs["prompt"] > 0 and costs["prompt_top"] > 0
    assert costs["example"] == pytest.approx(row["example"] * costs["prompt"] / row["prompt"])
    assert costs["example_top"] == pytest.approx(row["example_top"] * costs["prompt_top"] / row["prompt_top"])
    assert costs["scenario"] == row["scenario"]
    assert what.startswith("measured here on ") and "prompt_top" in what
    lines = plan_lines(subs, cfg, CountingStages(), tmp_path / "run", measured=(costs, what))
    assert lines[-1].startswith("total ~") and what in lines[-1] and "A_PRIORI_COSTS" not in lines[-1]
    doubled = {**costs, "prompt": 2 * costs["prompt"], "prompt_top": 2 * costs["prompt_top"]}

    def seconds(c: dict) -> dict[str, float]:  # the estimate's own figures (the printed minutes round to 0.0)
        each, _, _ = _estimate(subs, cfg, CountingStages(), tmp_path / "run", "tiny", c)
        return {s.key: v for s, v in each}

    base, slower = seconds(costs), seconds(doubled)
    assert base["score/pretrained"] > 0
    assert slower["score/pretrained"] == pytest.approx(2 * base["score/pretrained"])  # prompts only
    assert slower["data/prefix-train"] == pytest.approx(2 * base["data/prefix-train"])


def test_measure_times_as_many_processes_at_once_as_the_sweep_runs_sub_runs(tmp_path):
    from cofine.experiments.stages import RealStages

    cfg = load_experiment_config("smoke", ["runtime.parallel=2"])
    costs, what = RealStages(cfg).measure_costs(plan_subruns(cfg, "tiny"), A_PRIORI_COSTS["tiny"])
    assert costs["prompt"] > 0 and "2 process(es) at once" in what and "1 thread(s) each" in what
    # a process that cannot load the model fails the measurement at once, with its own error
    missing = plan_subruns(cfg, str(tmp_path / "no-such-model"))
    with pytest.raises(CofineError, match="no-such-model"):
        RealStages(cfg).measure_costs(missing, A_PRIORI_COSTS["tiny"])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["smoke", "--measure"], "--measure goes with --plan"),
        (["textworld-quick", "--plan", "--measure"], "--measure times BabyAI prompts"),
    ],
)
def test_measure_refuses_what_it_cannot_time(tmp_path, monkeypatch, capsys, argv, message):
    from cofine.cli.main import main

    monkeypatch.chdir(tmp_path)
    assert main(["experiment", *argv]) == 2
    err = capsys.readouterr().err
    assert "cofine: error:" in err and message in err
    assert not (tmp_path / "runs").exists()
