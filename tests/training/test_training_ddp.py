"""Data-parallel training: `accelerate launch` with 2 CPU processes (gloo) = the single-process run."""

import json
import os
import socket
import subprocess
import sys

import pytest
from safetensors.torch import load_file

from cofine.io import read_jsonl, write_jsonl
from cofine.training import load_train_config, train

pytestmark = pytest.mark.slow

ARGS = [
    "--model", "tiny", "--dtype", "fp32", "--epochs", "2", "--steps-per-epoch", "2", "--alpha", "0.25",
    "--no-progress", "conformal.K=1", "curriculum=off", "optim.lr=1e-3",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("kind", ["babyai", "episodes"])
def test_two_process_ddp_matches_one_process(tmp_path, kind, mixed_k_episodes):
    from cofine.envs import generate_dataset

    paths = {}
    for split, n in (("train", 6), ("cal", 4)):
        paths[split] = tmp_path / f"{split}.jsonl"
        if kind == "episodes":
            from cofine.episodes import write_episodes

            write_episodes(paths[split], mixed_k_episodes(n, len(split)))
            continue
        recs, _ = generate_dataset("babyai", split, n, seed=2, workers=1, progress=False)
        write_jsonl(paths[split], recs)
    data = ["--train", str(paths["train"]), "--cal", str(paths["cal"])]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable, "-m", "accelerate.commands.launch", "--multi_gpu", "--num_processes", "2",
        "--num_machines", "1", "--mixed_precision", "no", "--dynamo_backend", "no",
        "--main_process_port", str(free_port()), "-m", "cofine.cli.main", "train", *data, *ARGS,
        "--out", str(tmp_path / "ddp"),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]

    # the same config in this (single) process
    from cofine.cli.main import build_parser
    from cofine.cli.train import flag_overrides, split_items

    args = build_parser().parse_args(["train", *data, *ARGS, "--out", str(tmp_path / "one")])
    _, overrides = split_items(args.items)
    train(load_train_config(None, flag_overrides(args) + overrides), tmp_path / "one")

    a = load_file(tmp_path / "one" / "adapter" / "adapter_model.safetensors")
    b = load_file(tmp_path / "ddp" / "adapter" / "adapter_model.safetensors")
    assert a.keys() == b.keys()
    # float reduction order differs (gloo all-reduce vs one batch) and with it the CPU's fp32 kernels; Adam
    # normalises near-zero gradients (lora_A's gradient is ~0 while lora_B ~ 0): allow half of one step
    # (lr = 1e-3; measured 1.1e-4 on an AVX2-only EPYC, below 1e-4 on the AVX-512 machines)
    assert max((a[k] - b[k]).abs().max().item() for k in a) < 5e-4
    assert max((a[k] - b[k]).abs().max().item() for k in a if "lora_B" in k) < 1e-6
    assert any(a[k].abs().max() > 0 for k in a if "lora_B" in k)  # it did train
    log_a, log_b = read_jsonl(tmp_path / "one" / "log.jsonl"), read_jsonl(tmp_path / "ddp" / "log.jsonl")
    for ra, rb in zip(log_a, log_b, strict=True):
        assert ra["delta"] == pytest.approx(rb["delta"], abs=1e-6)  # sharded M_cal scoring, same δ
        assert ra["loss"] == pytest.approx(rb["loss"], rel=1e-4)  # rank-averaged terms
    cal_a = json.loads((tmp_path / "one" / "calibration.json").read_text())
    cal_b = json.loads((tmp_path / "ddp" / "calibration.json").read_text())
    assert cal_a["delta"] == pytest.approx(cal_b["delta"], abs=1e-5)
