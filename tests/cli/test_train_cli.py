"""`cofine train` CLI: flag/override mapping, bad inputs (exit 2, one line, nothing written), a tiny run."""

import json

import pytest

from cofine.cli.main import build_parser, main, parse_args
from cofine.cli.train import flag_overrides, split_items
from cofine.errors import CofineError
from cofine.io import read_jsonl, write_jsonl
from cofine.training import load_train_config


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from cofine.envs import generate_dataset

    root = tmp_path_factory.mktemp("cli-data")
    out = {}
    for split, n in (("train", 4), ("cal", 4)):
        recs, _ = generate_dataset("babyai", split, n, seed=1, workers=1, progress=False)
        out[split] = root / f"{split}.jsonl"
        write_jsonl(out[split], recs)
    return out


def parse(*argv):
    return build_parser().parse_args(["train", *argv])


def test_flags_map_to_config_keys(tmp_path):
    args = parse(
        "configs/train/default.yaml", "optim.lr=1e-4", "--method", "ui", "--lambda", "0.3", "--train", "a b.jsonl",
        "--cal", "c.jsonl", "--out", str(tmp_path), "--model", "tiny:2", "--style", "compact", "--epochs", "3",
        "--no-progress",
    )
    config, overrides = split_items(args.items)
    assert config == "configs/train/default.yaml" and overrides == ["optim.lr=1e-4"]
    cfg = load_train_config(config, flag_overrides(args) + overrides)
    assert (cfg.method.name, cfg.method.lam, cfg.model.name, cfg.data.style) == ("ui", 0.3, "tiny:2", "compact")
    assert (cfg.data.train, cfg.data.cal, cfg.optim.epochs, cfg.optim.lr) == ("a b.jsonl", "c.jsonl", 3, 1e-4)
    assert cfg.progress is False
    with pytest.raises(CofineError, match="at most one CONFIG.yaml"):
        split_items(["a.yaml", "b.yaml"])


def test_overrides_may_follow_options(tmp_path):
    args = parse_args(["train", "configs/train/default.yaml", "--out", str(tmp_path), "optim.lr=1e-4", "seed=3"])
    assert split_items(args.items) == ("configs/train/default.yaml", ["optim.lr=1e-4", "seed=3"])
    with pytest.raises(SystemExit):  # an unknown option is still refused
        parse_args(["train", "--out", str(tmp_path), "--no-such-flag"])


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--lambda", "-1"], "lambda must be >= 0"),
        (["conformal.K=0"], "conformal.K"),
        (["curriculum.families=[GoTo, Dance, PickUpThenGoTo, PutNext]"], "unknown mission family 'Dance'"),
        (["--method", "ua", "--lambda", "0.5"], "λ = 0 baseline"),
        (["--resume", "--overwrite"], "exclude each other"),
        (["missing.yaml"], "config file missing.yaml does not exist"),
    ],
)
def test_bad_inputs_exit_2_with_one_line(data, tmp_path, capsys, extra, message):
    out = tmp_path / "run"
    rc = main(["train", "--train", str(data["train"]), "--cal", str(data["cal"]), "--out", str(out), *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("cofine: error: ") and message in err and "\n" not in err
    assert not out.exists()


def test_cli_tiny_run_then_resume_of_finished_run(data, tmp_path, capsys):
    out = tmp_path / "run"
    argv = [
        "train", "--method", "cofine", "--lambda", "0.2", "--train", str(data["train"]), "--cal", str(data["cal"]),
        "--out", str(out), "--model", "tiny", "--dtype", "fp32", "--epochs", "1", "--steps-per-epoch", "1",
        "--alpha", "0.25", "--no-progress",
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "finished in" in printed and "final δ" in printed and str(out / "adapter") in printed
    meta = json.loads((out / "adapter" / "cofine_adapter.json").read_text())
    assert meta["lambda"] == pytest.approx(0.2) and meta["run_config"]["optim"]["epochs"] == 1
    assert len(read_jsonl(out / "log.jsonl")) == 1
    assert main(argv) == 2  # exists, no --resume/--overwrite
    assert "already holds files" in capsys.readouterr().err
    assert main([*argv, "--resume"]) == 0  # finished: returns at once
    assert main([*argv[:-1], "--epochs", "2", "--resume"]) == 2
    assert "differs in: optim.epochs" in capsys.readouterr().err
