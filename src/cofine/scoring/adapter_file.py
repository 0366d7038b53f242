"""The one reader of an adapter folder's own files: ``cofine_adapter.json``, the LoRA weights, and the
adapter's identity computed from them.

peft is only handed a folder these checks passed: given a folder without its weights file peft
takes the path for a Hugging Face hub id and tries the network, and a truncated file gives a Rust
deserialisation traceback. Both are CofineErrors here, naming the file and the fix.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path

from cofine.errors import CofineError
from cofine.io import read_json_object

ADAPTER_META = "cofine_adapter.json"  # cofine's own file in an adapter folder (δ, base model, run)
WEIGHTS = ("adapter_model.safetensors", "adapter_model.bin")
_FIX = "re-save the adapter (train again, or copy the whole folder `cofine train` wrote)"


def read_adapter_meta(folder: Path, meta_name: str) -> dict:
    """``FOLDER/meta_name`` as a dict ({} if absent): a UTF-8 JSON object whose ``base_model`` is a
    string and whose ``delta``/``alpha`` are numbers (or null)."""
    path = folder / meta_name
    if not path.exists():
        return {}
    meta = read_json_object(path, "adapter metadata", _FIX)
    if meta.get("base_model") is not None and not isinstance(meta["base_model"], str):
        raise CofineError(f"{path}: 'base_model' must be a string, got {meta['base_model']!r}; {_FIX}")
    for key in ("delta", "alpha"):
        v = meta.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
            raise CofineError(f"{path}: '{key}' must be a number, got {v!r}; {_FIX}")
    return meta


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _is_str_list(v: object) -> bool:
    return isinstance(v, list) and all(isinstance(x, str) for x in v)


def _is_int_list(v: object) -> bool:
    return isinstance(v, list) and all(isinstance(x, int) and not isinstance(x, bool) for x in v)


# adapter_config.json keys peft reads that a hand edit can break, each with its check and the words for it;
# peft itself gives TypeError deep inside, or (a NaN lora_alpha) NaN scores, for a wrong type
_CONFIG_CHECKS = {
    "peft_type": (lambda v: isinstance(v, str), "a string such as \"LORA\""),
    "r": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1, "an integer >= 1"),
    "lora_alpha": (lambda v: _is_number(v) and v > 0, "a number > 0"),
    "lora_dropout": (lambda v: _is_number(v) and 0 <= v < 1, "a number in [0, 1)"),
    "target_modules": (lambda v: v is None or isinstance(v, str) or (_is_str_list(v) and v), "module names (strings)"),
    "layers_to_transform": (lambda v: v is None or (isinstance(v, int) and not isinstance(v, bool))
                            or _is_int_list(v), "a layer index or a list of them"),
    "modules_to_save": (lambda v: v is None or _is_str_list(v), "a list of module names or null"),
    "base_model_name_or_path": (lambda v: v is None or isinstance(v, str), "a string or null"),
    "bias": (lambda v: isinstance(v, str), "a string"),
}


def check_adapter_config(folder: Path) -> dict:
    """``FOLDER/adapter_config.json``: a JSON object whose LoRA keys have peft's types (``r`` an integer,
    ``lora_alpha`` a positive number, ``target_modules`` strings, ...)."""
    path = folder / "adapter_config.json"
    cfg = read_json_object(path, "adapter config", _FIX)
    for key, (ok, says) in _CONFIG_CHECKS.items():
        if key in cfg and not ok(cfg[key]):
            raise CofineError(f"{path}: '{key}' must be {says}, got {cfg[key]!r}; {_FIX}")
    return cfg


def check_adapter_weights(folder: Path) -> Path:
    """The adapter's weights file, checked to exist and (safetensors) to be complete and readable."""
    found = [folder / name for name in WEIGHTS if (folder / name).is_file()]
    if not found:
        raise CofineError(f"adapter {folder} has no weights file ({' or '.join(WEIGHTS)}); {_FIX}")
    weights = found[0]
    if weights.suffix == ".safetensors":
        from safetensors import SafetensorError, safe_open

        try:
            with safe_open(str(weights), framework="pt") as f:
                n = len(list(f.keys()))
        except (SafetensorError, OSError) as e:
            raise CofineError(f"adapter weights {weights} are unreadable or truncated ({e}); {_FIX}") from None
        if n == 0:
            raise CofineError(f"adapter weights {weights} hold no tensors; {_FIX}")
    elif weights.stat().st_size == 0:
        raise CofineError(f"adapter weights {weights} are empty; {_FIX}")
    else:  # a pickle: load it the safe way (tensors only) now, so garbage is an error here, not peft's traceback
        import torch

        try:
            with warnings.catch_warnings():  # torch warns about the pickle protocol of garbage
                warnings.simplefilter("ignore")
                state = torch.load(weights, map_location="cpu", weights_only=True)
        except Exception as e:  # UnpicklingError, EOFError, RuntimeError, ...: whatever a bad pickle raises
            first = (str(e).splitlines() or [type(e).__name__])[0][:200]
            raise CofineError(f"adapter weights {weights} are not a readable tensor file ({first}); {_FIX}") from None
        if not isinstance(state, dict) or not state or not all(isinstance(v, torch.Tensor) for v in state.values()):
            raise CofineError(f"adapter weights {weights} hold no tensors (not a state dict); {_FIX}")
    return weights


# the JSON files an adapter's identity hashes, each with the provenance keys it leaves out: where the base
# was on disk (the base has its own identity, checked by _apply_adapter) and how the adapter was trained
# (run_config: data paths, threads, progress)
_IDENTITY_JSON = {"adapter_config.json": ("base_model_name_or_path",), ADAPTER_META: ("run_config",)}


def adapter_identity(adapter: Path) -> str:
    """``adapter:<folder>@<sha>`` of what the adapter computes and carries: its weight files, its LoRA
    config and its calibration (δ). The same weights give the same identity in any folder and process:
    peft's set-valued lists (``target_modules``, in hash-seed order) are sorted, provenance is left out."""
    h = hashlib.sha256()
    for f in sorted(adapter.iterdir()):
        if not f.is_file():
            continue
        if f.suffix in {".safetensors", ".bin"}:
            body = f.read_bytes()
        elif f.name in _IDENTITY_JSON:
            d = read_json_object(f, "adapter file", fix=_FIX)
            d = {k: sorted(v) if isinstance(v, list) and all(isinstance(x, str) for x in v) else v
                 for k, v in d.items() if k not in _IDENTITY_JSON[f.name]}
            body = json.dumps(d, sort_keys=True).encode()
        else:
            continue
        h.update(f.name.encode())
        h.update(body)
    return f"adapter:{adapter.resolve().name}@{h.hexdigest()[:12]}"
