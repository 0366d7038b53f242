"""Algorithm 2 loop on the tiny random-weight model: run layout, resume = uninterrupted, bad inputs, NaN stop."""

import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from cofine.errors import CofineError
from cofine.io import read_jsonl, write_jsonl
from cofine.training import load_train_config, train

VOLATILE = ("seconds", "cal_seconds", "examples_per_s")


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    from cofine.envs import generate_dataset

    root = tmp_path_factory.mktemp("data")
    paths = {}
    for split, n in (("train", 8), ("cal", 4)):
        recs, _ = generate_dataset("babyai", split, n, seed=0, workers=1, progress=False)
        paths[split] = root / f"{split}.jsonl"
        write_jsonl(paths[split], recs)
    return paths


def tiny_cfg(datasets, *extra):
    return load_train_config(
        None,
        [
            "model.name=tiny",
            "model.dtype=fp32",  # bf16 elementwise ops are slow on CPU at this toy width
            f"data.train={datasets['train']}",
            f"data.cal={datasets['cal']}",
            "optim.epochs=3",
            "optim.steps_per_epoch=2",
            "optim.lr=1e-3",
            "conformal.K=2",
            "conformal.alpha=0.25",
            "curriculum.start_epochs=[1, 2, 3, 4]",
            "progress=false",
            *extra,
        ],
    )


def stable_log(run):
    return [{k: v for k, v in r.items() if k not in VOLATILE} for r in read_jsonl(run / "log.jsonl")]


def test_resume_reaches_the_uninterrupted_result(datasets, tmp_path):
    cfg = tiny_cfg(datasets)
    straight = train(cfg, tmp_path / "straight")
    for name in ("config.yaml", "versions.json", "log.jsonl", "curves.png", "calibration.json", "meta.json"):
        assert (straight / name).is_file(), name
    log = stable_log(straight)
    assert [r["epoch"] for r in log] == [1, 2, 3] and [r["family"] for r in log] == ["GoTo", "PickUp", "PickUpThenGoTo"]
    assert "cal" in log[0] and "cal" not in log[1] and "cal" in log[2]  # δ recomputed at epochs 1 and K+1 = 3
    assert all(r["steps"] == 2 and r["examples"] == 8 and 0 < r["delta"] <= 1 for r in log)
    assert all({"loss", "ce", "cp", "train_acc", "set_size"} <= set(r) for r in log)
    meta = json.loads((straight / "adapter" / "cofine_adapter.json").read_text())
    cal = json.loads((straight / "calibration.json").read_text())
    assert meta["base_model"] == "tiny:0" and meta["method"] == "cofine" and meta["lambda"] == pytest.approx(0.1)
    assert meta["delta"] == pytest.approx(cal["delta"]) and cal["kind"] == "cofine-calibration" and cal["n"] == 4

    part = train(cfg, tmp_path / "resumed", stop_after=1)
    assert not (part / "adapter").exists()
    assert json.loads((part / "checkpoint" / "latest.json").read_text())["epoch"] == 1
    train(cfg, part, resume=True)
    a = load_file(straight / "adapter" / "adapter_model.safetensors")
    b = load_file(part / "adapter" / "adapter_model.safetensors")
    assert a.keys() == b.keys() and len(a) > 0
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert stable_log(part) == log
    assert json.loads((part / "calibration.json").read_text())["delta"] == cal["delta"]
    # the trained adapter moved away from the LoRA init (B = 0) and loads through the scoring layer
    assert any(k.endswith("lora_B.weight") and a[k].abs().max() > 0 for k in a)
    from cofine.scoring import load_model

    loaded = load_model("tiny", adapter=str(straight / "adapter"))
    assert loaded.adapter_identity is not None
    with pytest.raises(CofineError, match="trained for base model tiny:0"):
        load_model("tiny:1", adapter=str(straight / "adapter"))
    # resuming a finished run is a no-op that returns it
    assert train(cfg, part, resume=True) == part


@pytest.mark.parametrize("method, term, dtype", [("ua", "ce", "fp32"), ("ui", "ui", "fp32")])
def test_baselines_train(datasets, tmp_path, method, term, dtype):
    cfg = tiny_cfg(datasets, f"method.name={method}", "optim.epochs=1", "optim.steps_per_epoch=1", f"model.dtype={dtype}")
    run = train(cfg, tmp_path / method)
    (rec,) = read_jsonl(run / "log.jsonl")
    assert term in rec and "cp" not in rec
    if method == "ua":
        assert rec["loss"] == pytest.approx(rec["ce"])
    else:
        assert rec["loss"] == pytest.approx(rec["ui"])


def test_run_dir_guards_keep_everything(datasets, tmp_path):
    cfg = tiny_cfg(datasets, "optim.epochs=1", "optim.steps_per_epoch=1")
    run = train(cfg, tmp_path / "run")
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    with pytest.raises(CofineError, match="already holds files; pass --resume"):
        train(cfg, run)
    with pytest.raises(CofineError, match=r"different config \(differs in: optim.lr, optim.seed\)"):
        train(tiny_cfg(datasets, "optim.epochs=1", "optim.steps_per_epoch=1", "optim.lr=1e-4", "optim.seed=3"), run, resume=True)
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
    # the data's identity is its content: a moved copy resumes, other content is refused
    moved = tmp_path / "moved" / "train.jsonl"
    moved.parent.mkdir()
    moved.write_bytes(datasets["train"].read_bytes())
    assert train(tiny_cfg(datasets, "optim.epochs=1", "optim.steps_per_epoch=1", f"data.train={moved}"), run, resume=True) == run
    recs = read_jsonl(datasets["train"])
    write_jsonl(moved, recs[:-1])
    with pytest.raises(CofineError, match=r"different inputs \(train_sha256 changed\)"):
        train(tiny_cfg(datasets, "optim.epochs=1", "optim.steps_per_epoch=1", f"data.train={moved}"), run, resume=True)
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
    other = tmp_path / "not-a-run"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(CofineError, match="does not hold a cofine run"):
        train(cfg, other, overwrite=True)
    assert (other / "notes.txt").read_text() == "keep me"


def test_bad_dataset_fails_before_touching_disk(datasets, tmp_path):
    recs = read_jsonl(datasets["train"])
    recs[1]["actions"][0] = 7
    bad = tmp_path / "bad.jsonl"
    write_jsonl(bad, recs)
    with pytest.raises(CofineError, match=f"{bad}:2 has action 7 outside 0..5"):
        train(tiny_cfg(datasets, f"data.train={bad}"), tmp_path / "run")
    assert not (tmp_path / "run").exists()
    only_goto = tmp_path / "goto.jsonl"
    write_jsonl(only_goto, [r for r in recs if r["family"] == "GoTo" and r is not recs[1]])
    with pytest.raises(CofineError, match="phase 2 \\(family PickUp.*no training data"):
        train(tiny_cfg(datasets, f"data.train={only_goto}"), tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_nan_loss_stops_and_keeps_last_checkpoint(datasets, tmp_path, monkeypatch):
    import cofine.training.loop as loop
    from cofine.training.losses import CrossEntropy

    class NanAtEpoch2(CrossEntropy):
        calls = 0

        def forward(self, logits, targets, delta):
            NanAtEpoch2.calls += 1
            loss, terms = super().forward(logits, targets, delta)
            return (loss * float("nan"), terms) if NanAtEpoch2.calls > 2 else (loss, terms)

    monkeypatch.setattr(loop, "make_loss", lambda *a, **k: NanAtEpoch2())
    with pytest.raises(CofineError, match="NaN/inf at epoch 2, step 1; the last good checkpoint \\(epoch 1\\) is kept"):
        train(tiny_cfg(datasets, "method.name=ua"), tmp_path / "run")
    run = tmp_path / "run"
    assert json.loads((run / "checkpoint" / "latest.json").read_text())["epoch"] == 1
    assert (run / "checkpoint" / "epoch-0001" / "trainable.pt").is_file()
    assert not (run / "adapter").exists() and len(read_jsonl(run / "log.jsonl")) == 1


def test_add_lora_freezes_base_and_keeps_fp32_adapter():
    from cofine.scoring import build_tiny
    from cofine.training.lora import add_lora, trainable_parameters

    model = build_tiny(0).to(torch.bfloat16)
    peft_model = add_lora(model, 4, 8, 0.0, ["q_proj", "v_proj"], seed=0)
    train = trainable_parameters(peft_model)
    names = [n for n, p in peft_model.named_parameters() if p.requires_grad]
    assert train and all(p.dtype == torch.float32 for p in train)
    assert all("lora_" in n and ("q_proj" in n or "v_proj" in n) for n in names)
    assert all(p.dtype == torch.bfloat16 for n, p in peft_model.named_parameters() if not p.requires_grad)
    with pytest.raises(CofineError, match="lora.targets \\['qkv'\\] are not modules"):
        add_lora(build_tiny(0), 4, 8, 0.0, ["qkv"], seed=0)


def test_top_layers_trains_only_the_top_and_resumes_from_the_prefix_cache(datasets, tmp_path):
    """lora.top_layers = 1 of the tiny model's 2: LoRA only in layer 1, h_1 cached on disk, resume equal."""
    extra = ("lora.top_layers=1", f"prefix_cache={tmp_path / 'prefix'}", "optim.schedule=cosine", "optim.warmup_steps=2")
    cfg = tiny_cfg(datasets, *extra)
    straight = train(cfg, tmp_path / "straight")
    adapter = load_file(straight / "adapter" / "adapter_model.safetensors")
    assert adapter and all(".layers.1." in k for k in adapter)  # nothing below the split is adapted
    meta = json.loads((straight / "adapter" / "cofine_adapter.json").read_text())
    assert meta["adapted_layers"] == [1]
    assert list((tmp_path / "prefix").glob("*/chunk-*.pt"))  # train and M_cal prefixes were stored
    part = tmp_path / "part"
    train(cfg, part, stop_after=1)
    train(cfg, part, resume=True)
    assert stable_log(part) == stable_log(straight)
    a, b = (load_file(r / "adapter" / "adapter_model.safetensors") for r in (straight, part))
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)


def test_lr_factor_warms_up_then_decays():
    from cofine.training.lora import lr_factor

    assert [lr_factor(s, 10, 2, "constant") for s in (0, 1, 2, 9)] == [0.5, 1.0, 1.0, 1.0]
    cos = [lr_factor(s, 10, 2, "cosine") for s in range(10)]
    assert cos[:2] == [0.5, 1.0] and cos[2] == 1.0 and all(x > y for x, y in zip(cos[2:-1], cos[3:], strict=True))
    assert 0.0 < cos[-1] < 0.05


@pytest.mark.parametrize(
    "bad, message",
    [
        ("optim.schedule=linear", "optim.schedule must be one of constant, cosine"),
        ("optim.warmup_steps=-1", "optim.warmup_steps must be >= 0"),
        ("lora.top_layers=0", "lora.top_layers must be >= 1 or null"),
    ],
)
def test_new_recipe_keys_are_checked(datasets, bad, message):
    with pytest.raises(CofineError, match=message):
        tiny_cfg(datasets, bad)


def test_top_layers_beyond_the_model_fails_before_the_run_folder_exists(datasets, tmp_path):
    with pytest.raises(CofineError, match="lora.top_layers 5 must be between 1 and the model's 2 layers"):
        train(tiny_cfg(datasets, "lora.top_layers=5"), tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_init_adapter_warm_starts_from_a_finished_run_and_checks_its_layout(datasets, tmp_path):
    warm = train(tiny_cfg(datasets, "lora.top_layers=1", "optim.epochs=1"), tmp_path / "warm")
    fork = train(tiny_cfg(datasets, "lora.top_layers=1", "optim.epochs=1", "optim.lr=1e-9", f"init_adapter={warm / 'adapter'}"),
                 tmp_path / "fork")
    a = load_file(warm / "adapter" / "adapter_model.safetensors")
    b = load_file(fork / "adapter" / "adapter_model.safetensors")
    assert a.keys() == b.keys()
    for k in a:  # lr ~ 0: the fork keeps the warm start's weights (a fresh LoRA would have B = 0)
        torch.testing.assert_close(b[k], a[k], rtol=0, atol=1e-6)
    assert any(a[k].abs().sum() > 0 for k in a if "lora_B" in k)
    assert "init_adapter_sha256" in json.loads((fork / "meta.json").read_text())
    with pytest.raises(CofineError, match="was trained for tiny:0 on layers \\[1\\], not tiny:0 on layers None"):
        train(tiny_cfg(datasets, f"init_adapter={warm / 'adapter'}"), tmp_path / "bad")
    with pytest.raises(CofineError, match="another LoRA layout"):
        train(tiny_cfg(datasets, "lora.top_layers=1", "lora.r=4", f"init_adapter={warm / 'adapter'}"), tmp_path / "bad2")
    with pytest.raises(CofineError, match="cannot read adapter_model.safetensors"):
        train(tiny_cfg(datasets, "lora.top_layers=1", f"init_adapter={tmp_path}"), tmp_path / "bad3")


def test_training_on_episodes_of_mixed_k_resumes_to_the_uninterrupted_result(tmp_path, mixed_k_episodes):
    """K = 2, 4, 6, 17 in one episode and so in one batch; a curriculum by group; stop, resume, same adapter."""
    from cofine.episodes import write_episodes

    write_episodes(tmp_path / "train.jsonl", mixed_k_episodes(6, 0, ("even", "odd")))
    write_episodes(tmp_path / "cal.jsonl", mixed_k_episodes(4, 1, ("even", "odd")))
    cfg = tiny_cfg({"train": tmp_path / "train.jsonl", "cal": tmp_path / "cal.jsonl"},
                   "curriculum.families=[even, odd]", "curriculum.start_epochs=[1, 2]", "curriculum.retain=[100, 100]")
    straight = train(cfg, tmp_path / "straight")
    log = stable_log(straight)
    assert [r["family"] for r in log] == ["even", "odd", "odd"] and all(0 <= r["delta"] <= 1 for r in log)
    assert all(1 <= r["set_size"] <= 17 for r in log)
    part = train(cfg, tmp_path / "resumed", stop_after=1)
    train(cfg, part, resume=True)
    a = load_file(straight / "adapter" / "adapter_model.safetensors")
    b = load_file(part / "adapter" / "adapter_model.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert stable_log(part) == log
    assert json.loads((part / "calibration.json").read_text())["n"] == 4


def test_training_refuses_an_episode_with_one_option(tmp_path):
    (tmp_path / "bad.jsonl").write_text('{"kind": "cofine-episodes", "schema": 1}\n'
                                        '{"id": "x", "group": "g", "steps": [{"prompt": "p", "options": ["only"], "answer": 0}]}\n')
    cfg = tiny_cfg({"train": tmp_path / "bad.jsonl", "cal": tmp_path / "bad.jsonl"}, "curriculum=off")
    with pytest.raises(CofineError, match=r"bad.jsonl:2: episode 'x' step 0: 1 option\(s\); a step needs at least 2"):
        train(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_the_run_vouches_for_the_bytes_it_trained_on(datasets, tmp_path, monkeypatch):
    """meta.json and calibration.json hold the sha256 of the M_train and M_cal bytes the run read, not of
    whatever the files hold later: a writer that replaces M_cal while the model loads cannot make the run
    vouch for data it never saw (and a --resume then refuses the changed file)."""
    import hashlib
    import shutil

    import cofine.training.loop as loop

    data = {k: tmp_path / f"{k}.jsonl" for k in ("train", "cal")}
    for k, path in data.items():
        shutil.copy(datasets[k], path)
    read = {k: hashlib.sha256(path.read_bytes()).hexdigest() for k, path in data.items()}
    real = loop._load

    def replace_cal_then_load(*a, **k):  # after both inputs were read, before anything uses them
        data["cal"].write_text("".join(data["cal"].read_text().splitlines(keepends=True)[:2]))
        return real(*a, **k)

    monkeypatch.setattr(loop, "_load", replace_cal_then_load)
    run = train(tiny_cfg(data), tmp_path / "run")
    meta = json.loads((run / "meta.json").read_text())
    assert (meta["train_sha256"], meta["cal_sha256"]) == (read["train"], read["cal"])
    assert json.loads((run / "calibration.json").read_text())["dataset_sha256"] == read["cal"]
    assert hashlib.sha256(data["cal"].read_bytes()).hexdigest() != read["cal"]
    with pytest.raises(CofineError, match="trained on different inputs .*cal_sha256"):
        train(tiny_cfg(data), run, resume=True)


def test_a_run_saved_before_a_newer_key_resumes_with_its_default(datasets, tmp_path):
    """config.yaml of a run written before model.share_prefix and labels existed: that run had their
    defaults, so --resume goes on; resuming with another value of them is refused."""
    import yaml

    run = train(tiny_cfg(datasets), tmp_path / "run", stop_after=1)
    saved = yaml.safe_load((run / "config.yaml").read_text())
    del saved["model"]["share_prefix"], saved["labels"]
    (run / "config.yaml").write_text(yaml.safe_dump(saved))
    with pytest.raises(CofineError, match="different config .*model.share_prefix"):
        train(tiny_cfg(datasets, "model.share_prefix=true"), run, resume=True)
    train(tiny_cfg(datasets), run, resume=True)
    assert [r["epoch"] for r in read_jsonl(run / "log.jsonl")] == [1, 2, 3]


def test_balanced_sampling_trains_on_the_rare_actions_and_resumes_to_the_same_run(datasets, tmp_path, monkeypatch):
    import cofine.training.loop as loop

    drawn = []
    real = loop.epoch_batches
    monkeypatch.setattr(loop, "epoch_batches", lambda *a, **k: drawn.append(real(*a, **k)) or drawn[-1])
    cfg = tiny_cfg(datasets, "optim.sampling=balanced", "optim.steps_per_epoch=20")
    straight = train(cfg, tmp_path / "straight")
    targets = np.concatenate([r["actions"] for r in read_jsonl(datasets["train"])])
    seen = np.unique(np.concatenate([b.ravel() for b in drawn]))  # the pairs of the phases' pools that were drawn
    plain = np.bincount(targets[seen], minlength=6)
    got = np.bincount(targets[np.concatenate([b.ravel() for b in drawn])], minlength=6)
    rare = int(np.argmin(np.where(plain > 0, plain, plain.max() + 1)))  # the rarest action of the pools
    assert got[rare] / got.sum() > plain[rare] / plain.sum()  # drawn more often than it occurs
    part = tmp_path / "part"
    train(cfg, part, stop_after=1)
    train(cfg, part, resume=True)
    assert stable_log(part) == stable_log(straight)
