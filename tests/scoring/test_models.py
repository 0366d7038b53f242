"""load_model: device/dtype policy, option-token check, identities, bad paths, adapters (tiny model)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from cofine.errors import CofineError
from cofine.scoring import (
    ADAPTER_META,
    Scorer,
    build_tiny,
    check_option_tokens,
    embedded_identity,
    is_tiny_model,
    load_model,
    resolve_device,
    resolve_dtype,
)
from cofine.scoring import device as device_mod

GEMMA_OPTION_IDS = [236771, 236770, 236778, 236800, 236812, 236810]  # "0".."5"


def test_real_tokenizer_option_ids(tokenizer):
    answers = check_option_tokens(tokenizer, " ")
    assert answers["digits"].ids[:6].tolist() == GEMMA_OPTION_IDS and answers["digits"].prefix == " "
    # Gemma merges a capital with the space before it (" A" is one token): letters are read after the prompt
    letters = answers["letters"]
    assert letters.prefix == "" and len(letters.ids) == 26 and len(set(letters.ids.tolist())) == 26
    assert tokenizer.convert_ids_to_tokens(letters.ids[:2].tolist()) == ["\u2581A", "\u2581B"]
    assert set(check_option_tokens(tokenizer, " ", max_options=10)) == {"digits"}


class SplitDigitTokenizer:
    """Wraps the real tokenizer but encodes the digit "3" as two tokens, like a BPE without digit tokens."""

    name_or_path = "split-digit-test-tokenizer"

    def __init__(self, inner):
        self.inner = inner

    def __call__(self, text):
        ids = list(self.inner(text.replace("3", ""))["input_ids"])
        if text.endswith("3"):
            ids += [1000, 1001]
        return {"input_ids": ids}


def test_option_token_check_fails_when_a_digit_is_not_one_token(tokenizer):
    with pytest.raises(
        CofineError, match="split-digit-test-tokenizer does not encode option label '3' as one token"
    ):
        check_option_tokens(SplitDigitTokenizer(tokenizer), " ")


class SplitLetterTokenizer(SplitDigitTokenizer):
    """Encodes the label "Q" as two tokens wherever it stands."""

    name_or_path = "split-letter-test-tokenizer"

    def __call__(self, text):
        ids = list(self.inner(text.replace("Q", ""))["input_ids"])
        return {"input_ids": ids + [1000, 1001] if text.endswith("Q") else ids}


def test_a_letter_that_is_not_one_token_is_named_and_digits_alone_still_load(tokenizer, tiny):
    import dataclasses as dc

    from cofine.scoring.models import probe_option_tokens

    with pytest.raises(CofineError, match="label 'Q' as one token.*max_options=10"):
        check_option_tokens(SplitLetterTokenizer(tokenizer), " ")
    assert set(check_option_tokens(SplitLetterTokenizer(tokenizer), " ", max_options=10)) == {"digits"}
    answers, errors = probe_option_tokens(SplitLetterTokenizer(tokenizer), " ")  # load_model's default
    assert set(answers) == {"digits"} and "label 'Q'" in errors["letters"]
    digits_only = dc.replace(tiny, answers=answers, label_errors=errors)  # BabyAI's six still score
    assert digits_only.ids_for(6).tolist() == tiny.ids_for(6).tolist()
    with pytest.raises(CofineError, match="a step has 17 options: tokenizer split-letter-test-tokenizer .*label 'Q'"):
        digits_only.ids_for(17)


def test_option_token_check_fails_through_load_model(monkeypatch, tokenizer):
    from cofine.scoring import models

    monkeypatch.setattr(models, "embedded_tokenizer", lambda: SplitDigitTokenizer(tokenizer))
    with pytest.raises(CofineError, match="one token after the answer prefix"):
        load_model("tiny")


def test_dtype_policy(monkeypatch):
    cpu = torch.device("cpu")
    monkeypatch.setattr(device_mod, "cpu_supports_bf16", lambda: True)
    assert resolve_dtype("auto", cpu, "gemma3_text") == torch.bfloat16
    assert resolve_dtype(None, cpu) == torch.bfloat16
    monkeypatch.setattr(device_mod, "cpu_supports_bf16", lambda: False)
    assert resolve_dtype("auto", cpu, "gemma3_text") == torch.float32
    assert resolve_dtype("fp32", cpu) == torch.float32 and resolve_dtype("bf16", cpu) == torch.bfloat16
    assert resolve_dtype("fp16", cpu, "llama") == torch.float16
    with pytest.raises(CofineError, match="not one of auto"):
        resolve_dtype("int8", cpu)


def test_fp16_refused_for_gemma(tokenizer):
    with pytest.raises(CofineError, match="fp16 is not allowed"):
        resolve_dtype("fp16", torch.device("cpu"), "gemma3_text")
    with pytest.raises(CofineError, match="fp16 is not allowed"):
        load_model("tiny", dtype="fp16")


def test_device_policy():
    assert resolve_device(None).type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(CofineError, match="not a torch device"):
        resolve_device("gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(CofineError, match="CUDA is not available"):
            resolve_device("cuda")


def test_tiny_loads_in_resolved_dtype_and_is_seeded(tiny):
    assert tiny.identity == "tiny:0" and tiny.adapter_identity is None and tiny.dtype == torch.float32
    assert tiny.option_ids.tolist() == GEMMA_OPTION_IDS and tiny.answer_prefix == " "
    bf = load_model("tiny:0", dtype="bf16")
    assert next(bf.model.parameters()).dtype == torch.bfloat16 and bf.dtype_name == "bf16"
    a, b, c = build_tiny(5), build_tiny(5), build_tiny(6)
    wa, wb, wc = (m.model.layers[0].mlp.up_proj.weight for m in (a, b, c))
    assert torch.equal(wa, wb) and not torch.equal(wa, wc)
    with torch.no_grad():  # each call is a copy of the process's one draw: a caller's change stays its own
        wa.add_(1.0)
    assert torch.equal(build_tiny(5).model.layers[0].mlp.up_proj.weight, wb) and not torch.equal(wa, wb)
    assert a.lm_head.weight is a.model.embed_tokens.weight  # tied embeddings survive the copy
    with pytest.raises(CofineError, match="integer seed"):
        load_model("tiny:x")


def test_tiny_draws_kept_are_bounded_and_a_redraw_is_the_same_model():
    from cofine.scoring import tiny

    first = build_tiny(100).model.layers[0].mlp.up_proj.weight.clone()
    for seed in range(101, 101 + tiny.BUILT_MAX + 2):  # more draws than are kept: the oldest are dropped
        build_tiny(seed)
    assert len(tiny._BUILT) <= tiny.BUILT_MAX and (100, ()) not in tiny._BUILT
    assert torch.equal(build_tiny(100).model.layers[0].mlp.up_proj.weight, first)  # drawn again from its seed


def test_is_tiny_model_names():
    assert is_tiny_model("tiny") and is_tiny_model("tiny:3") and is_tiny_model("tiny:x")  # seed checked on load
    assert not any(is_tiny_model(n) for n in (None, "", "embedded", "tinyllama", "org/tiny", "./tiny"))


def test_missing_model_path():
    with pytest.raises(CofineError, match="model path /no/such/model does not exist"):
        load_model("/no/such/model")
    with pytest.raises(CofineError, match="does not exist"):
        load_model("./missing-model-folder")


def test_local_folder_without_config(tmp_path):
    with pytest.raises(CofineError, match="has no config.json"):
        load_model(str(tmp_path))


def test_local_folder_model_and_identity(tmp_path, tokenizer, tiny, monkeypatch):
    from cofine.scoring import models

    folder = tmp_path / "my-tiny"
    build_tiny(0).save_pretrained(folder)
    monkeypatch.setattr(models, "load_tokenizer", lambda src: tokenizer)  # skip saving/reloading 33 MB
    lm = load_model(str(folder), dtype="fp32")
    assert lm.identity.startswith("local:my-tiny@") and len(lm.identity.split("@")[1]) == 12
    probs = Scorer(lm, progress=False).score_prompts(["Goal: go.\nAction:"])
    ref = Scorer(tiny, progress=False).score_prompts(["Goal: go.\nAction:"])
    np.testing.assert_allclose(probs, ref, atol=1e-6)
    (folder / "config.json").write_text((folder / "config.json").read_text().replace("}", ', "x": 1}', 1))
    assert load_model(str(folder), dtype="fp32").identity != lm.identity  # content-based identity


def test_unfetchable_hub_id(monkeypatch):
    import huggingface_hub.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    with pytest.raises(CofineError, match="cannot load model no-such-org/no-such-model .*local cache"):
        load_model("no-such-org/no-such-model")


def test_embedded_identity_names_gguf_sha():
    assert embedded_identity() == "embedded:gemma-3-270m-q4_k_m@a5fd3b62230a"


def make_adapter(path, base_identity, seed=0):
    """A random (non-zero) LoRA adapter on the tiny model, saved the way `cofine train` does."""
    from peft import LoraConfig, get_peft_model

    torch.manual_seed(seed)
    cfg = LoraConfig(r=4, lora_alpha=8, target_modules=["q_proj", "v_proj"], init_lora_weights=False)
    get_peft_model(build_tiny(0), cfg).save_pretrained(path)
    (path / ADAPTER_META).write_text(
        json.dumps({"base_model": base_identity, "delta": 0.5, "alpha": 0.05, "method": "cofine"})
    )
    return path


def test_adapter_loads_merges_and_changes_scores(tmp_path, tiny):
    adapter = make_adapter(tmp_path / "adapter", "tiny:0")
    lm = load_model("tiny:0", adapter=str(adapter), dtype="fp32")
    assert lm.adapter_identity.startswith("adapter:adapter@") and lm.meta["method"] == "cofine"
    assert not hasattr(lm.model, "peft_config")  # merged for inference
    prompts = ["Goal: go to the red ball.\nAction:"]
    with_adapter = Scorer(lm, progress=False).score_prompts(prompts)
    base = Scorer(tiny, progress=False).score_prompts(prompts)
    assert np.abs(with_adapter - base).max() > 1e-4
    unmerged = load_model("tiny:0", adapter=str(adapter), dtype="fp32", merge_adapter=False)
    assert hasattr(unmerged.model, "peft_config")
    np.testing.assert_allclose(
        Scorer(unmerged, progress=False).score_prompts(prompts), with_adapter, atol=1e-5
    )


def test_adapter_identity_is_the_same_for_the_same_adapter_in_any_folder(tmp_path):
    from cofine.scoring.adapter_file import adapter_identity

    a = make_adapter(tmp_path / "a" / "adapter", "tiny:0")
    b = tmp_path / "b" / "adapter"
    b.mkdir(parents=True)
    (b / "adapter_model.safetensors").write_bytes((a / "adapter_model.safetensors").read_bytes())
    config = json.loads((a / "adapter_config.json").read_text())
    config["target_modules"] = sorted(config["target_modules"], reverse=True)  # peft writes a set's order
    config["base_model_name_or_path"] = "/elsewhere/tiny"
    (b / "adapter_config.json").write_text(json.dumps(config))
    meta = {**json.loads((a / ADAPTER_META).read_text()), "run_config": {"data": {"train": "/other/train.jsonl"}}}
    (b / ADAPTER_META).write_text(json.dumps(meta))
    assert adapter_identity(b) == adapter_identity(a)
    (b / ADAPTER_META).write_text(json.dumps({**meta, "delta": 0.25}))  # another δ is another adapter
    assert adapter_identity(b) != adapter_identity(a)
    (b / ADAPTER_META).write_text(json.dumps(meta))
    other = make_adapter(tmp_path / "c" / "adapter", "tiny:0", seed=1)
    (b / "adapter_model.safetensors").write_bytes((other / "adapter_model.safetensors").read_bytes())
    assert adapter_identity(b) != adapter_identity(a)


def test_adapter_for_another_base_model(tmp_path):
    adapter = make_adapter(tmp_path / "ad", embedded_identity())
    with pytest.raises(
        CofineError, match=r"trained for base model embedded:gemma.*not tiny:0; pass --model embedded"
    ):
        load_model("tiny:0", adapter=str(adapter))


def test_missing_adapter_dir(tmp_path):
    with pytest.raises(CofineError, match="adapter .* does not exist"):
        load_model("tiny", adapter=str(tmp_path / "nope"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(CofineError, match="no adapter_config.json"):
        load_model("tiny", adapter=str(tmp_path / "empty"))


@pytest.mark.model
def test_embedded_model_gives_valid_probabilities(embedded):
    from cofine.prompts import build_prompt

    step = {"percepts": [["red ball", 2, 0], ["wall", 3, 0], ["wall", -2, 1]], "carrying": None}
    prompts = [
        build_prompt("go to the red ball", step, [], 0),
        build_prompt("pick up the red ball", step, [2], 1),
    ]
    probs = Scorer(embedded, progress=False).score_prompts(prompts)
    assert embedded.identity == embedded_identity() and embedded.max_length == 32768
    assert probs.shape == (2, 6) and np.all(probs >= 0)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-5)
    assert probs.max() < 1.0 and np.abs(probs[0] - probs[1]).max() > 1e-4


def test_embedded_dir_converts_only_without_the_cache_marker(tmp_path, monkeypatch):
    from cofine.scoring import gguf

    monkeypatch.setenv("COFINE_CACHE", str(tmp_path))
    name, sha = gguf.embedded_name_sha()
    target = tmp_path / "models" / f"{name}-{sha[:12]}"
    calls = []
    monkeypatch.setattr(gguf, "_convert_gguf", lambda t, s: calls.append((t, s)))
    assert gguf.cache_root() == tmp_path and gguf.embedded_dir() == target and calls == [(target, sha)]
    target.mkdir(parents=True)
    (target / gguf.CACHE_MARKER).write_text("{}")
    assert gguf.embedded_dir() == target and len(calls) == 1  # a marked folder is used as it is


def test_a_conversion_announces_itself_in_one_line_and_shows_no_bar(tmp_path, monkeypatch, capfd):
    import functools

    from transformers import modeling_gguf_pytorch_utils as gguf_utils

    from cofine.scoring import gguf

    monkeypatch.setenv("COFINE_CACHE", str(tmp_path))

    def fake_convert(target, sha):  # runs the GGUF reader's own progress bar, as the real conversion does
        for _ in gguf_utils.tqdm(range(3), desc="Converting and de-quantizing GGUF tensors..."):
            pass

    monkeypatch.setattr(gguf, "_convert_gguf", fake_convert)
    target = gguf.embedded_dir()
    err = capfd.readouterr().err
    assert err.splitlines() == [gguf.PREPARING.format(target=target)]
    assert not isinstance(gguf_utils.tqdm, functools.partial)  # the reader's own bar is back afterwards
