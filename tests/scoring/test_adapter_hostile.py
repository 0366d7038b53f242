"""Hand-edited or damaged adapter folders: each is one CofineError before (or instead of) peft's own
TypeError, UnpicklingError or "missing adapter keys" warning, and nothing is scored under a wrong name."""

from __future__ import annotations

import json
import warnings

import pytest
import torch

from cofine.errors import CofineError
from cofine.scoring import load_model
from cofine.scoring.adapter_file import ADAPTER_META
from cofine.scoring.tiny import build_tiny


def make_adapter(path, seed=0):
    from peft import LoraConfig, get_peft_model

    torch.manual_seed(seed)
    cfg = LoraConfig(r=4, lora_alpha=8, target_modules=["q_proj", "v_proj"], init_lora_weights=False)
    get_peft_model(build_tiny(0), cfg).save_pretrained(path)
    (path / ADAPTER_META).write_text(json.dumps({"base_model": "tiny:0", "delta": 0.5, "alpha": 0.05}))
    return path


def _edit_config(ad, **changes):
    cfg = json.loads((ad / "adapter_config.json").read_text())
    (ad / "adapter_config.json").write_text(json.dumps({**cfg, **changes}))


@pytest.mark.parametrize(
    "key,value",
    [("r", "4"), ("r", 0), ("r", 4.5), ("r", True), ("target_modules", [1, 2]), ("target_modules", 7),
     ("target_modules", []), ("lora_alpha", "8"), ("lora_alpha", -1), ("lora_alpha", None),
     ("lora_dropout", 2), ("peft_type", 3), ("layers_to_transform", ["a"])],
)  # fmt: skip
def test_adapter_config_types(key, value, tmp_path):
    ad = make_adapter(tmp_path / "ad")
    _edit_config(ad, **{key: value})
    with pytest.raises(CofineError, match=f"adapter_config.json: '{key}' must be"):
        load_model("tiny:0", adapter=str(ad))


def test_adapter_config_nan_alpha_is_refused_by_the_parser(tmp_path):
    ad = make_adapter(tmp_path / "ad")
    text = (ad / "adapter_config.json").read_text().replace('"lora_alpha": 8', '"lora_alpha": NaN')
    assert "NaN" in text
    (ad / "adapter_config.json").write_text(text)
    with pytest.raises(CofineError, match="NaN is not a number JSON allows"):
        load_model("tiny:0", adapter=str(ad))
    assert not list(tmp_path.glob("*.partial"))


def test_renamed_tensor_keys_are_an_error_not_a_fresh_lora(tmp_path):
    from safetensors.torch import load_file, save_file

    ad = make_adapter(tmp_path / "ad")
    state = load_file(str(ad / "adapter_model.safetensors"))
    save_file({k.replace("lora_A", "lora_X"): v for k, v in state.items()}, str(ad / "adapter_model.safetensors"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning escapes either: it is an error
        with pytest.raises(CofineError, match="(missing|unexpected) adapter keys"):
            load_model("tiny:0", adapter=str(ad))


def test_garbage_bin_weights(tmp_path):
    ad = make_adapter(tmp_path / "ad")
    (ad / "adapter_model.safetensors").unlink()
    for body in (b"garbage, not a pickle" * 10, b"\x80\x04K\x07.", b"PK\x03\x04" + b"\x00" * 50):
        (ad / "adapter_model.bin").write_bytes(body)
        with pytest.raises(CofineError, match="adapter_model.bin (are not a readable tensor file|hold no tensors)"):
            load_model("tiny:0", adapter=str(ad))


def test_bin_weights_that_are_a_real_state_dict_load(tmp_path):
    from safetensors.torch import load_file

    ad = make_adapter(tmp_path / "ad")
    state = load_file(str(ad / "adapter_model.safetensors"))
    (ad / "adapter_model.safetensors").unlink()
    torch.save(state, ad / "adapter_model.bin")
    assert load_model("tiny:0", adapter=str(ad)).adapter_identity
