"""Hostile inputs to the command line: each case is one `cofine` invocation on files a test writes, and
must end with its expected exit status and, for a refusal, exactly one `cofine: error:` line on stderr
naming the input, no traceback, and no file left behind (argparse's own usage errors: exit 2, its
usage line and one error line).

Under pytest each case runs in-process through ``cofine.cli.main.main``. Run as a script, each runs as
a real `cofine` child process and the outcomes are printed as the Markdown table of
docs/results/hostile-inputs.md; ``--src DIR`` puts another checkout's ``src`` first on PYTHONPATH, to
see what an older commit did with the same inputs:

    .venv/bin/python tests/test_hostile_inputs.py [--src /path/to/old/checkout/src] [--only NAME,...]
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from records import dataset_text as dataset  # n scenario records, ids babyai-val-00000...

HEAD = {"kind": "cofine-scores", "schema": 1, "model": "tiny:0", "adapter": None, "prompt_style": "paper",
        "dataset": "d.jsonl", "dataset_sha256": None, "n_scenarios": 2}  # fmt: skip
SREC = {"id": "s0", "family": "GoTo", "actions": [1, 2], "probs": [[0.5, 0.5, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0]]}
CALIB = {"kind": "cofine-calibration", "schema": 1, "alpha": 0.1, "delta": 0.2, "qhat": 0.8, "k": 10, "n": 10,
         "full_sets": False, "model": "tiny:0", "adapter": None, "prompt_style": "paper"}  # fmt: skip
EP_HEAD = {"kind": "cofine-episodes", "schema": 1}
STEP = {"prompt": "Pick one.\n0: a\n1: b\nAnswer:", "options": ["a", "b"], "answer": 1}


def scores(recs: list[dict] | None = None, **head) -> str:
    recs = recs if recs is not None else [dict(SREC, id=f"s{i}") for i in range(2)]
    return "".join(json.dumps(x) + "\n" for x in [{**HEAD, "n_scenarios": len(recs), **head}, *recs])


def episodes(*eps: dict) -> str:
    eps = eps or ({"id": "e0", "group": "g", "steps": [STEP]},)
    return "".join(json.dumps(x) + "\n" for x in [EP_HEAD, *eps])


def calib(**edit) -> str:
    return json.dumps({**CALIB, **edit})


@dataclass
class Case:
    name: str
    what: str  # the hostile input, in words
    argv: Callable[[Path], list[str]]  # argv after `cofine`, given the case's folder (files written there)
    files: dict[str, str | bytes | Callable[[Path], None]] = field(default_factory=dict)
    rc: int = 2
    match: str = ""  # regex the error line must contain
    argparse: bool = False  # refused by argparse (usage line + error line), not by cofine
    keep: tuple[str, ...] = ()  # files the run may leave besides those it was given


def _link(target: str, name: str) -> Callable[[Path], None]:
    def make(d: Path) -> None:
        os.symlink(target if target.startswith("/") else d / target, d / name)

    return make


def _fifo(name: str) -> Callable[[Path], None]:
    return lambda d: os.mkfifo(d / name)


def _mkdir(name: str) -> Callable[[Path], None]:
    return lambda d: (d / name).mkdir()


def _adapter(cfg: dict | None = None, weights: bytes | None = None, meta: dict | None = None,
             weights_name: str = "adapter_model.safetensors"):
    def make(d: Path) -> None:
        a = d / "ad"
        a.mkdir()
        (a / "cofine_adapter.json").write_text(json.dumps(
            meta or {"base_model": "tiny:0", "delta": 0.5, "alpha": 0.05, "method": "cofine"}))
        (a / "adapter_config.json").write_text(json.dumps(cfg or {
            "peft_type": "LORA", "r": 4, "lora_alpha": 8, "target_modules": ["q_proj"], "task_type": "CAUSAL_LM"}))
        (a / weights_name).write_bytes(weights if weights is not None else _safetensors())

    return make


def _safetensors() -> bytes:
    """A well-formed safetensors file of one tensor that no model has ("renamed" weights)."""
    import torch
    from safetensors.torch import save

    return save({"base_model.model.nowhere.lora_A.weight": torch.zeros(4, 8)})


def _score(*extra: str) -> Callable[[Path], list[str]]:
    return lambda d: ["score", str(d / "d.jsonl"), "--out", str(d / "s.jsonl"), "--model", "tiny:0",
                      "--no-progress", *extra]


def _cal(name: str = "s.jsonl", *extra: str) -> Callable[[Path], list[str]]:
    return lambda d: ["calibrate", str(d / name), "--alpha", "0.2", "--out", str(d / "c.json"), *extra]


def _eval(*extra: str) -> Callable[[Path], list[str]]:
    return lambda d: ["evaluate", "--calibration", str(d / "c.json"), str(d / "s.jsonl"), *extra]


def _train(*items: str) -> Callable[[Path], list[str]]:
    return lambda d: ["train", str(d / "t.yaml"), "--train", str(d / "d.jsonl"), "--cal", str(d / "d.jsonl"),
                      "--out", str(d / "run"), "--model", "tiny:0", "--no-progress", *items]


def _summ(*extra: str) -> Callable[[Path], list[str]]:
    return lambda d: ["interventions", str(d / "log.jsonl"), *extra]


LOG_EP = {"kind": "cofine-episode", "run": "r", "scenario": "s", "n_steps": 3, "outcome": "success",
          "success": True, "n_help_requests": 1, "n_helped": 1}  # fmt: skip

# The issue's own cases that a command line reproduces (web helper, signals, adapters with trained
# tensors and the lock symlink have their own tests, named in docs/results/hostile-inputs.md).
ISSUE = [
    Case("issue-lock-symlink", "a symlink at the lock path of --out, pointing at a victim file",
         _score(), {"d.jsonl": dataset(), "victim.txt": "precious\n", ".s.jsonl.lock": _link("victim.txt", ".s.jsonl.lock")},
         match="symbolic link"),
    Case("issue-interventions-out-is-log", "`interventions LOG --out LOG --overwrite`",
         lambda d: ["interventions", str(d / "log.jsonl"), "--out", str(d / "log.jsonl"), "--overwrite"],
         {"log.jsonl": json.dumps(LOG_EP) + "\n"}, match="input"),
    Case("issue-deep-json-dataset", "a dataset line 100,000 `[` deep", lambda d: ["data", "stats", str(d / "d.jsonl")],
         {"d.jsonl": '{"a": ' + "[" * 100_000 + "]" * 100_000 + "}\n"}, match="nested too deeply"),
    Case("issue-huge-int-scores", "an integer of 5,000 digits in a scores file", _cal(),
         {"s.jsonl": scores([dict(SREC, actions=[1, int("9" * 20)])]).replace("9" * 20, "9" * 5000)},
         match="refused"),
    Case("issue-deep-yaml", "a train YAML 100,000 `[` deep", _train(), {"t.yaml": "optim: " + "[" * 100_000 + "\n",
                                                                       "d.jsonl": dataset()}, match="nested"),
    Case("issue-alias-bomb-experiment", "a billion-laughs alias bomb under `train:` in an experiment YAML",
         lambda d: ["experiment", str(d / "e.yaml"), "--out", str(d / "run"), "--plan"],
         {"e.yaml": "train:\n  a: &a [1,1,1,1,1,1,1,1,1]\n  b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]\n"
                    "  c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]\n  d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]\n"
                    "  e: [*d,*d,*d,*d,*d,*d,*d,*d,*d]\n"}, match="alias"),
    Case("issue-calibration-delta-twice", 'a calibration file with "delta" twice', _eval(),
         {"c.json": calib().replace('"delta": 0.2,', '"delta": 0.2, "delta": 0.9,'), "s.jsonl": scores()},
         match="twice"),
    Case("issue-log-missing-field", "an interventions log episode without `n_steps`", _summ(),
         {"log.jsonl": json.dumps({k: v for k, v in LOG_EP.items() if k != "n_steps"}) + "\n"}, match="n_steps"),
    Case("issue-log-swapped-type", 'an interventions log with `n_helped: "no"`', _summ(),
         {"log.jsonl": json.dumps(dict(LOG_EP, n_helped="no")) + "\n"}, match="'n_helped' must be a count >= 0, got 'no'"),
    Case("issue-log-negative", "an interventions log with `n_help_requests: -5`", _summ(),
         {"log.jsonl": json.dumps(dict(LOG_EP, n_help_requests=-5)) + "\n"}, match="n_help_requests"),
    Case("issue-qhat-nan", "a calibration file with `qhat: NaN`", _eval(),
         {"c.json": calib().replace('"qhat": 0.8', '"qhat": NaN'), "s.jsonl": scores()}, match="NaN"),
    Case("issue-qhat-not-1-delta", "a calibration file with qhat 0.5 and delta 0.2", _eval(),
         {"c.json": calib(qhat=0.5), "s.jsonl": scores()}, match="1 - delta"),
    Case("issue-adapter-r-string", 'an adapter whose config has `r: "4"`', _score("--adapter", "ad"),
         {"d.jsonl": dataset(), "ad": _adapter({"peft_type": "LORA", "r": "4", "lora_alpha": 8,
                                                 "target_modules": ["q_proj"], "task_type": "CAUSAL_LM"})},
         match="'r'"),
    Case("issue-adapter-garbage-bin", "an adapter whose adapter_model.bin is garbage", _score("--adapter", "ad"),
         {"d.jsonl": dataset(), "ad": _adapter(weights=b"garbage" * 10, weights_name="adapter_model.bin")},
         match="adapter_model.bin"),
    Case("issue-env-id-cartpole", 'a dataset with `env_id: "CartPole-v1"`', lambda d: ["data", "stats", str(d / "d.jsonl")],
         {"d.jsonl": dataset(env_id="CartPole-v1")}, match="env_id"),
    Case("issue-lone-surrogate", "a lone surrogate `\\ud800` in a mission", _score(),
         {"d.jsonl": dataset().replace("go to the red ball", "go to the \\ud800 ball")}, match="surrogate"),
    Case("issue-experiment-json-nan", 'an experiment folder whose experiment.json is `{"config": NaN}`',
         lambda d: ["experiment", "smoke", "--out", str(d / "run")],
         {"run": _mkdir("run"), "run/experiment.json": '{"kind": "cofine-experiment", "config": NaN}'},
         match="NaN"),
    Case("issue-yaml-int-and-str-keys", "a train YAML with an unknown int key and an unknown str key", _train(),
         {"t.yaml": "1: a\nzz: b\n", "d.jsonl": dataset()}, match="unknown|not a setting|key"),
    Case("issue-device-mps", "`score --device mps`", _score("--device", "mps"), {"d.jsonl": dataset()},
         match="device"),
    Case("issue-device-meta", "`score --device meta`", _score("--device", "meta"), {"d.jsonl": dataset()},
         match="device"),
    Case("issue-seed-overflow", "`train --seed 99999999999999999999999`",
         _train("--seed", "99999999999999999999999", "curriculum=off"),
         {"t.yaml": "optim:\n  lr: 1.0e-3\n", "d.jsonl": dataset()}, match="seed"),
    Case("issue-tiny-seed-overflow", "`--model tiny:99999999999999999999999`",
         lambda d: ["score", str(d / "d.jsonl"), "--out", str(d / "s.jsonl"), "--model",
                    "tiny:99999999999999999999999"], {"d.jsonl": dataset()}, match="tiny"),
    Case("issue-batch-episodes-0", "`plan --batch-episodes 0`",
         lambda d: ["plan", "--calibration", str(d / "c.json"), "--dataset", str(d / "d.jsonl"), "--model",
                    "tiny:0", "--oracle", "--batch-episodes", "0"], {"c.json": calib(), "d.jsonl": dataset(1)},
         match="batch-episodes"),
    Case("issue-abandon-after-nan", "`plan --abandon-after nan`",
         lambda d: ["plan", "--calibration", str(d / "c.json"), "--dataset", str(d / "d.jsonl"), "--model",
                    "tiny:0", "--abandon-after", "nan"], {"c.json": calib(), "d.jsonl": dataset(1)},
         match="abandon-after"),
    Case("issue-interventions-fifo", "`plan --interventions F` where F is a FIFO",
         lambda d: ["plan", "--calibration", str(d / "c.json"), "--dataset", str(d / "d.jsonl"), "--model",
                    "tiny:0", "--interventions", str(d / "f.jsonl")],
         {"c.json": calib(), "d.jsonl": dataset(1), "f.jsonl": _fifo("f.jsonl")}, match="FIFO|not a regular"),
]

NEW = [
    # ---- files that are not what they claim
    Case("empty-dataset", "an empty dataset file", lambda d: ["data", "stats", str(d / "d.jsonl")],
         {"d.jsonl": ""}, match="no scenarios|empty"),
    Case("blank-lines-dataset", "a dataset of blank lines only", lambda d: ["data", "stats", str(d / "d.jsonl")],
         {"d.jsonl": "\n \n\t\n"}, match="no scenarios|empty"),
    Case("bom-dataset", "a dataset starting with a UTF-8 byte-order mark", _score(),
         {"d.jsonl": "\ufeff" + dataset()}, match="d.jsonl starts with a UTF-8 byte-order mark.*save it as plain UTF-8"),
    Case("bom-calibration", "a calibration file starting with a UTF-8 byte-order mark", _eval(),
         {"c.json": "\ufeff" + calib(), "s.jsonl": scores()}, match="c.json starts with a UTF-8 byte-order mark"),
    Case("array-line-dataset", "a dataset line that is a JSON array", lambda d: ["data", "stats", str(d / "d.jsonl")],
         {"d.jsonl": "[1, 2, 3]\n"}, match="d.jsonl:1"),
    Case("trailing-garbage-line", "a dataset line with text after its object", _score(),
         {"d.jsonl": dataset(1).rstrip("\n") + " trailing\n"}, match="d.jsonl:1"),
    Case("two-objects-one-line", "two JSON objects on one dataset line", _score(),
         {"d.jsonl": dataset(1).rstrip("\n") + dataset(1)}, match="d.jsonl:1"),
    Case("dataset-is-directory", "the dataset path is a folder", _score(), {"d.jsonl": _mkdir("d.jsonl")},
         match="d.jsonl"),
    Case("dataset-missing", "the dataset does not exist", _score(), {}, match="does not exist"),
    Case("dataset-dev-null", "the dataset is /dev/null", lambda d: ["data", "stats", "/dev/null"],
         match="/dev/null"),
    Case("dataset-is-scores", "`data stats` on a scores file", lambda d: ["data", "stats", str(d / "s.jsonl")],
         {"s.jsonl": scores()}, match="s.jsonl:1"),
    Case("scores-as-dataset", "`score` given a scores file as its dataset",
         lambda d: ["score", str(d / "x.jsonl"), "--out", str(d / "s.jsonl"), "--model", "tiny:0"],
         {"x.jsonl": scores()}, match="x.jsonl:1"),
    Case("dataset-as-scores", "`calibrate` given a dataset as its scores", _cal("d.jsonl"),
         {"d.jsonl": dataset()}, match="d.jsonl:1"),
    Case("calibration-is-array", "a calibration file holding a JSON array", _eval(),
         {"c.json": "[1, 2]", "s.jsonl": scores()}, match="JSON object"),
    Case("calibration-empty", "an empty calibration file", _eval(), {"c.json": "", "s.jsonl": scores()},
         match="c.json"),
    # ---- datasets, field by field
    Case("horizon-zero", "a scenario with no actions", _score(),
         {"d.jsonl": dataset(horizon=0, actions=[], action_names=[], steps=[])}, match="actions"),
    Case("action-out-of-range", "an expert action 6 (options are 0..5)", _score(),
         {"d.jsonl": dataset(actions=[2, 6])}, match="outside 0..5"),
    Case("action-bool", "an expert action `true`", _score(), {"d.jsonl": dataset(actions=[2, True])},
         match="action"),
    Case("seed-negative", "a scenario seed -1", lambda d: ["data", "stats", str(d / "d.jsonl")],
         {"d.jsonl": dataset(seed=-1)}, match="seed"),
    Case("seed-float", "a scenario seed 7.5", lambda d: ["data", "stats", str(d / "d.jsonl")],
         {"d.jsonl": dataset(seed=7.5)}, match="seed"),
    Case("family-unknown", 'a scenario of family "Fly"', _score(), {"d.jsonl": dataset(family="Fly")},
         match="family"),
    Case("schema-future", "a dataset record of schema 99", _score(), {"d.jsonl": dataset(schema=99)},
         match="schema"),
    Case("duplicate-scenario", "the same scenario id twice", _score(),
         {"d.jsonl": dataset(1) + dataset(1)}, match="repeats scenario"),
    Case("percept-not-triple", "a percept that is a bare string", _score(),
         {"d.jsonl": dataset(steps=[{"percepts": ["wall"], "carrying": None}] * 2)}, match="d.jsonl:1"),
    Case("meta-mismatch", "a dataset whose .meta.json holds another file's sha256", _score(),
         {"d.jsonl": dataset(), "d.jsonl.meta.json": json.dumps({"kind": "cofine-dataset-meta", "sha256": "0" * 64})},
         match="meta"),
    Case("meta-not-json", "a dataset whose .meta.json is not JSON", lambda d: ["data", "stats", str(d / "d.jsonl")],
         {"d.jsonl": dataset(), "d.jsonl.meta.json": "{not json"}, match="meta"),
    Case("crlf-dataset", "a dataset with CRLF line ends (Windows editor)", lambda d: ["data", "stats", str(d / "d.jsonl")],
         {"d.jsonl": dataset().replace("\n", "\r\n")}, rc=0),
    # ---- scores files
    Case("scores-count-short", "a scores header that says 3 scenarios over 2 lines", _cal(),
         {"s.jsonl": scores(n_scenarios=3)}, match="header says 3"),
    Case("scores-row-sums-2", "a probability row summing to 2", _cal(),
         {"s.jsonl": scores([dict(SREC, probs=[[1, 1, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0]])])}, match="sum to 1"),
    Case("scores-negative-prob", "a negative probability", _cal(),
         {"s.jsonl": scores([dict(SREC, probs=[[1.5, -0.5, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0]])])},
         match="non-negative"),
    Case("scores-37-options", "a schema-2 row of 37 options", _cal(),
         {"s.jsonl": scores([dict(SREC, actions=[1], probs=[[1 / 37] * 37])], schema=2)}, match="options"),
    Case("scores-one-option", "a schema-2 row of 1 option", _cal(),
         {"s.jsonl": scores([dict(SREC, actions=[0], probs=[[1.0]])], schema=2)}, match="options"),
    Case("scores-empty-id", 'a scores record with id ""', _cal(), {"s.jsonl": scores([dict(SREC, id="")])},
         match="id"),
    Case("scores-schema-3", "a scores header of schema 3", _cal(), {"s.jsonl": scores(schema=3)}, match="schema"),
    Case("scores-header-only", "a scores file with a header and no records", _cal(),
         {"s.jsonl": scores([])}, match="s.jsonl|scenario"),
    # ---- calibration files
    Case("alpha-zero", "a calibration file with alpha 0", _eval(), {"c.json": calib(alpha=0), "s.jsonl": scores()},
         match="alpha"),
    Case("delta-negative", "a calibration file with delta -0.1 (qhat 1.1)", _eval(),
         {"c.json": calib(delta=-0.1, qhat=1.1), "s.jsonl": scores()}, match="delta"),
    Case("k-zero", "a calibration file with k 0", _eval(), {"c.json": calib(k=0), "s.jsonl": scores()},
         match="k 0"),
    Case("full-sets-string", 'a calibration file with full_sets "no"', _eval(),
         {"c.json": calib(full_sets="no"), "s.jsonl": scores()}, match="full_sets"),
    Case("calibration-wrong-kind", "a calibration file of another kind", _eval(),
         {"c.json": calib(kind="cofine-scores"), "s.jsonl": scores()}, match="kind"),
    # ---- flags
    Case("alpha-flag-2", "`calibrate --alpha 2`",
         lambda d: ["calibrate", str(d / "s.jsonl"), "--alpha", "2", "--out", str(d / "c.json")],
         {"s.jsonl": scores()}, match="alpha"),
    Case("alpha-flag-nan", "`calibrate --alpha nan`",
         lambda d: ["calibrate", str(d / "s.jsonl"), "--alpha", "nan", "--out", str(d / "c.json")],
         {"s.jsonl": scores()}, match="alpha"),
    Case("alpha-flag-word", "`calibrate --alpha ten`",
         lambda d: ["calibrate", str(d / "s.jsonl"), "--alpha", "ten", "--out", str(d / "c.json")],
         {"s.jsonl": scores()}, argparse=True),
    Case("batch-size-0", "`score --batch-size 0`", _score("--batch-size", "0"), {"d.jsonl": dataset()},
         match="batch-size"),
    Case("max-tokens-negative", "`score --max-tokens -5`", _score("--max-tokens", "-5"), {"d.jsonl": dataset()},
         match="max-tokens"),
    Case("style-unknown", "`score --style fancy`", _score("--style", "fancy"), {"d.jsonl": dataset()},
         argparse=True),
    Case("n-zero", "`data generate --n 0`",
         lambda d: ["data", "generate", "--distribution", "babyai", "--split", "val", "--n", "0",
                    "--out", str(d / "o.jsonl")], match="--n"),
    Case("families-unknown", "`data generate --families Fly`",
         lambda d: ["data", "generate", "--distribution", "babyai", "--split", "val", "--n", "1",
                    "--families", "Fly", "--out", str(d / "o.jsonl")], match="Fly"),
    Case("distribution-unknown", "`data generate --distribution mars`",
         lambda d: ["data", "generate", "--distribution", "mars", "--split", "val", "--n", "1",
                    "--out", str(d / "o.jsonl")], match="mars"),
    Case("split-unknown", "`data generate --split test`",
         lambda d: ["data", "generate", "--distribution", "babyai", "--split", "test", "--n", "1",
                    "--out", str(d / "o.jsonl")], match="test"),
    Case("horizon-cap-0", "`data generate --horizon-cap 0`",
         lambda d: ["data", "generate", "--distribution", "babyai", "--split", "val", "--n", "1",
                    "--horizon-cap", "0", "--out", str(d / "o.jsonl")], match="horizon-cap"),
    Case("workers-negative", "`data generate --workers -2`",
         lambda d: ["data", "generate", "--distribution", "babyai", "--split", "val", "--n", "1",
                    "--workers", "-2", "--out", str(d / "o.jsonl")], match="workers"),
    Case("model-tiny-letters", "`--model tiny:abc`",
         lambda d: ["score", str(d / "d.jsonl"), "--out", str(d / "s.jsonl"), "--model", "tiny:abc"],
         {"d.jsonl": dataset()}, match="tiny"),
    Case("model-missing-folder", "`--model ./no-such-model`",
         lambda d: ["score", str(d / "d.jsonl"), "--out", str(d / "s.jsonl"), "--model", str(d / "no-such-model")],
         {"d.jsonl": dataset()}, match="no-such-model"),
    Case("model-folder-garbage-config", "`--model DIR` whose config.json is garbage",
         lambda d: ["score", str(d / "d.jsonl"), "--out", str(d / "s.jsonl"), "--model", str(d / "m")],
         {"d.jsonl": dataset(), "m": _mkdir("m"), "m/config.json": "{garbage"}, match="m"),
    Case("adapter-missing", "`--adapter` a folder that does not exist", _score("--adapter", "nope"),
         {"d.jsonl": dataset()}, match="nope"),
    Case("adapter-is-file", "`--adapter` a plain file", _score("--adapter", "ad"),
         {"d.jsonl": dataset(), "ad": "x"}, match="ad"),
    Case("adapter-r-zero", "an adapter with r 0", _score("--adapter", "ad"),
         {"d.jsonl": dataset(), "ad": _adapter({"peft_type": "LORA", "r": 0, "lora_alpha": 8,
                                                 "target_modules": ["q_proj"], "task_type": "CAUSAL_LM"})},
         match="'r'"),
    Case("adapter-garbage-safetensors", "an adapter whose safetensors file is 64 zero bytes",
         _score("--adapter", "ad"), {"d.jsonl": dataset(), "ad": _adapter(weights=b"\x00" * 64)},
         match="unreadable or truncated"),
    Case("adapter-other-base", "an adapter trained on another base model", _score("--adapter", "ad"),
         {"d.jsonl": dataset(), "ad": _adapter(meta={"base_model": "tiny:5", "delta": 0.5, "alpha": 0.05,
                                                      "method": "cofine"})}, match="tiny:5"),
    Case("adapter-renamed-keys", "an adapter whose tensors have names the model does not have",
         _score("--adapter", "ad"), {"d.jsonl": dataset(), "ad": _adapter()}, match="key"),
    # ---- outputs
    Case("out-is-directory", "`score --out` an existing folder",
         lambda d: ["score", str(d / "d.jsonl"), "--out", str(d / "o"), "--model", "tiny:0"],
         {"d.jsonl": dataset(), "o": _mkdir("o")}, match="folder|directory"),
    Case("out-parent-missing", "`score --out` in a folder that does not exist (it is created)",
         lambda d: ["score", str(d / "d.jsonl"), "--out", str(d / "no" / "s.jsonl"), "--model", "tiny:0"],
         {"d.jsonl": dataset()}, rc=0),
    Case("out-exists", "`calibrate --out` an existing file without --overwrite", _cal(),
         {"s.jsonl": scores(), "c.json": "keep me"}, match="exists"),
    Case("out-is-input", "`calibrate S --out S --overwrite`",
         lambda d: ["calibrate", str(d / "s.jsonl"), "--out", str(d / "s.jsonl"), "--overwrite"],
         {"s.jsonl": scores()}, match="input"),
    Case("out-is-input-by-symlink", "`score D --out L` where L is a symlink to D",
         lambda d: ["score", str(d / "d.jsonl"), "--out", str(d / "l.jsonl"), "--model", "tiny:0", "--overwrite"],
         {"d.jsonl": dataset(), "l.jsonl": _link("d.jsonl", "l.jsonl")}, match="input|link"),
    # never a device path itself: a cofine that renames onto it (as root) would replace the device node
    Case("out-link-to-dev-full", "`calibrate --out L` where L is a symlink to /dev/full",
         lambda d: ["calibrate", str(d / "s.jsonl"), "--out", str(d / "c.json"), "--overwrite"],
         {"s.jsonl": scores(), "c.json": _link("/dev/full", "c.json")}, match="device|link"),
    Case("out-fifo", "`calibrate --out F` where F is a FIFO", _cal("s.jsonl", "--overwrite"),
         {"s.jsonl": scores(), "c.json": _fifo("c.json")}, match="FIFO|not a regular"),
    Case("partial-is-file", "`score` whose resume folder name is taken by a plain file", _score(),
         {"d.jsonl": dataset(), ".s.jsonl.partial": "x"}, match="partial|cache"),
    Case("lock-is-directory", "`score` whose lock path is a folder", _score(),
         {"d.jsonl": dataset(), ".s.jsonl.lock": _mkdir(".s.jsonl.lock")}, match="lock file"),
    Case("generate-huge-seed", "`data generate --seed 99999999999999999999999` (Python seeds the envs: accepted)",
         lambda d: ["data", "generate", "--distribution", "babyai", "--split", "val", "--n", "1", "--no-progress",
                    "--seed", "99999999999999999999999", "--out", str(d / "o.jsonl")], rc=0),
    Case("plan-seed-huge", "`plan --seed 99999999999999999999999` (the env takes any integer seed: accepted)",
         lambda d: ["plan", "--calibration", str(d / "c.json"), "--model", "tiny:0", "--oracle",
                    "--seed", "99999999999999999999999"], {"c.json": calib()}, rc=0),
    # ---- episodes files
    Case("episode-one-option", "an episode step with one option", _score(),
         {"d.jsonl": episodes({"id": "e0", "group": "g", "steps": [dict(STEP, options=["a"], answer=0)]})},
         match="option"),
    Case("episode-answer-out-of-range", "an episode step whose answer is 5 of 2 options", _score(),
         {"d.jsonl": episodes({"id": "e0", "group": "g", "steps": [dict(STEP, answer=5)]})}, match="answer"),
    Case("episode-no-steps", "an episode with no steps", _score(),
         {"d.jsonl": episodes({"id": "e0", "group": "g", "steps": []})}, match="step"),
    Case("episodes-schema-9", "an episodes header of schema 9", _score(),
         {"d.jsonl": episodes().replace('"schema": 1', '"schema": 9')}, match="schema"),
    Case("episodes-header-only", "an episodes file with a header and no episodes", _score(),
         {"d.jsonl": json.dumps(EP_HEAD) + "\n"}, match="no episodes"),
    # ---- configs
    Case("train-yaml-list", "a train YAML whose top level is a list", _train(),
         {"t.yaml": "- a\n- b\n", "d.jsonl": dataset()}, match="mapping"),
    Case("train-yaml-lr-word", "a train YAML with `optim.lr: fast`", _train(),
         {"t.yaml": "optim:\n  lr: fast\n", "d.jsonl": dataset()}, match="lr"),
    Case("train-yaml-lr-negative", "a train YAML with `optim.lr: -1`", _train(),
         {"t.yaml": "optim:\n  lr: -1\n", "d.jsonl": dataset()}, match="lr"),
    Case("train-yaml-tab", "a train YAML indented with a tab", _train(),
         {"t.yaml": "optim:\n\tlr: 1e-3\n", "d.jsonl": dataset()}, match="t.yaml"),
    Case("train-yaml-python-tag", "a train YAML with a `!!python/object/apply` tag", _train(),
         {"t.yaml": "optim: !!python/object/apply:os.system ['true']\n", "d.jsonl": dataset()}, match="t.yaml"),
    Case("train-include-cycle", "a train YAML that includes itself", _train(),
         {"t.yaml": "include: t.yaml\n", "d.jsonl": dataset()}, match="cycle|include"),
    Case("train-include-missing", "a train YAML that includes a missing file", _train(),
         {"t.yaml": "include: nope.yaml\n", "d.jsonl": dataset()}, match="nope.yaml"),
    Case("train-override-unknown", "`train ... optim.lrr=1`", _train("optim.lrr=1"),
         {"t.yaml": "optim:\n  lr: 1.0e-3\n", "d.jsonl": dataset()}, match="lrr"),
    Case("train-override-deep", "`train ... a=[[[[...]]]]` 10,000 deep", _train("optim.lr=" + "[" * 10_000),
         {"t.yaml": "optim:\n  lr: 1.0e-3\n", "d.jsonl": dataset()}, match="nested|lr"),
    Case("experiment-unknown-preset", "`experiment no-such-preset`",
         lambda d: ["experiment", "no-such-preset", "--out", str(d / "run"), "--plan"], match="no-such-preset"),
    Case("experiment-override-type", "`experiment smoke runtime.parallel=abc`",
         lambda d: ["experiment", "smoke", "runtime.parallel=abc", "--out", str(d / "run"), "--plan"],
         match="parallel"),
    Case("experiment-out-is-file", "`experiment smoke --out F` where F is a file",
         lambda d: ["experiment", "smoke", "--out", str(d / "run"), "--plan"], {"run": "x"}, match="run"),
    # ---- interventions logs
    Case("log-empty", "an empty interventions log", _summ(), {"log.jsonl": ""}, match="log.jsonl"),
    Case("log-unknown-kind", "an interventions log line of kind `banana`", _summ(),
         {"log.jsonl": json.dumps(dict(LOG_EP, kind="banana")) + "\n"}, match="interventions log line"),
    Case("log-helped-more-than-asked", "an interventions log with n_helped 5 > n_help_requests 1", _summ(),
         {"log.jsonl": json.dumps(dict(LOG_EP, n_helped=5)) + "\n"}, match="n_helped"),
    Case("log-run-absent", "`interventions LOG --run R` where no line is of run R", _summ("--run", "nosuch"),
         {"log.jsonl": json.dumps(LOG_EP) + "\n"}, match="nosuch"),
    # ---- mismatched pairs and odd but legitimate names
    Case("evaluate-model-mismatch", "a calibration of tiny:1 applied to scores of tiny:0", _eval(),
         {"c.json": calib(model="tiny:1"), "s.jsonl": scores()}, match="tiny:1"),
    Case("evaluate-dataset-mismatch", "`evaluate --dataset` a (schema 1) dataset the scores are not of",
         _eval("--dataset", "d.jsonl"), {"c.json": calib(), "s.jsonl": scores(), "d.jsonl": dataset()},
         match="d.jsonl"),
    Case("plan-calibration-missing", "`plan --calibration` a file that does not exist",
         lambda d: ["plan", "--calibration", str(d / "c.json"), "--model", "tiny:0", "--oracle"],
         match="c.json"),
    Case("line-over-64-mib", "a dataset line of 65 MiB", lambda d: ["data", "stats", str(d / "d.jsonl")],
         {"d.jsonl": '{"id": "' + "x" * (65 << 20) + '"}\n'}, match="64 MiB"),
    Case("unicode-paths", "a dataset and --out whose names hold spaces and non-ASCII letters",
         lambda d: ["score", str(d / "données d'été.jsonl"), "--out", str(d / "scores ü.jsonl"), "--model",
                    "tiny:0", "--no-progress"], {"données d'été.jsonl": dataset()}, rc=0),
    Case("log-bad-middle-line", "an interventions log whose middle line is torn", _summ(),
         {"log.jsonl": json.dumps(LOG_EP) + "\n" + '{"kind": "cofine-ep\n' + json.dumps(dict(LOG_EP, scenario="t")) + "\n"},
         match="log.jsonl:2"),
]


CASES = ISSUE + NEW


def _write(d: Path, files: dict) -> None:
    for name, content in files.items():
        if callable(content):
            content(d)
        elif isinstance(content, bytes):
            (d / name).write_bytes(content)
        else:
            (d / name).write_text(content, errors="surrogatepass")


def _listing(d: Path) -> dict[str, str]:
    """Every name under ``d`` (links not followed) with its content, to see what a run left or changed."""
    out = {}
    for p in sorted(d.rglob("*")):
        rel = str(p.relative_to(d))
        if p.is_symlink():
            out[rel] = "-> " + os.readlink(p)
        elif p.is_dir():
            out[rel] = "dir"
        elif p.is_file():
            out[rel] = p.read_bytes().hex()[:4096]
        else:
            out[rel] = "special"
    return out


def verdict(case: Case, rc: int, err: str, before: dict, after: dict) -> str:
    """'' if the run behaved as the case expects, else what went wrong (in words)."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if "Traceback" in err:
        return "traceback"
    if rc != case.rc:
        return f"exit {rc}, expected {case.rc}"
    if case.rc == 2:
        if case.argparse:
            if not (len(lines) >= 2 and lines[0].startswith("usage:") and "error:" in lines[-1]):
                return "not argparse's usage + error"
        elif len(lines) != 1 or not lines[0].startswith("cofine: error:"):
            return f"{len(lines)} stderr lines, not one `cofine: error:` line"
        if case.match and not re.search(case.match, lines[-1]):
            return f"error does not match /{case.match}/"
        left = {k: v for k, v in after.items() if before.get(k) != v and not k.startswith(case.keep)}
        if left:
            return "left or changed: " + ", ".join(sorted(left))
    return ""


# ------------------------------------------------------------------------------------------ pytest

try:
    import pytest
except ImportError:  # run as a script outside the test environment
    pytest = None

if pytest is not None:

    @pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
    def test_hostile_input(case, tmp_path, capsys, monkeypatch):
        from cofine.cli.main import main

        monkeypatch.chdir(tmp_path)
        _write(tmp_path, case.files)
        argv = case.argv(tmp_path)
        before = _listing(tmp_path)
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse
            rc = e.code
        err = capsys.readouterr().err
        problem = verdict(case, rc, err, before, _listing(tmp_path))
        assert not problem, f"{case.name}: {problem}\n{err}"


# ------------------------------------------------------------------------------------------ script


def run_child(case: Case, d: Path, src: str | None) -> tuple[int, str, str]:
    """(exit status, stderr, verdict) of `cofine ARGV` run as a child process in folder ``d``."""
    _write(d, case.files)
    before = _listing(d)
    env = dict(os.environ)
    if src:
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    code = "import sys; from cofine.cli.main import main; sys.exit(main(sys.argv[1:]))"
    try:
        p = subprocess.run([sys.executable, "-c", code, *case.argv(d)], cwd=d, env=env, capture_output=True,
                           text=True, timeout=120, stdin=subprocess.DEVNULL)
        rc, err = p.returncode, p.stderr
    except subprocess.TimeoutExpired as e:
        rc, err = -1, (e.stderr.decode() if isinstance(e.stderr, bytes) else (e.stderr or "")) + "\n[timed out after 120 s]"
    problem = "timed out (120 s)" if rc == -1 else verdict(case, rc, err, before, _listing(d))
    return rc, err, problem


def _cell(text: str, limit: int = 160) -> str:
    text = " ".join(text.split())
    text = text if len(text) <= limit else text[: limit - 1] + "…"
    return text.replace("|", "\\|")


def main_script(argv: list[str]) -> int:
    import argparse
    import tempfile

    ap = argparse.ArgumentParser()
    ap.add_argument("--src", default=None)
    ap.add_argument("--only", default=None)
    args = ap.parse_args(argv)
    only = set(args.only.split(",")) if args.only else None
    print("| case | hostile input | exit | last stderr line | outcome |")
    print("|---|---|---|---|---|")
    bad = 0
    for case in CASES:
        if only and case.name not in only:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            rc, err, problem = run_child(case, Path(tmp), args.src)
        last = [ln for ln in err.splitlines() if ln.strip()]
        shown = "traceback: " + last[-1] if "Traceback" in err else (last[-1] if last else "")
        shown = shown.replace(tmp, "T")
        bad += bool(problem)
        print(f"| {case.name} | {_cell(case.what, 90)} | {rc} | {_cell(shown)} | {problem or 'as expected'} |",
              flush=True)
    print(f"\n{bad} of {len(CASES) if not only else len(only)} not as expected", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main_script(sys.argv[1:]))
