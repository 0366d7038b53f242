"""The one reader of an adapter folder's own files: ``cofine_adapter.json``, the LoRA weights, and the
adapter's identity computed from them.

peft is only handed a folder these checks passed: given a folder without its weights file peft
takes the path for a Hugging Face hub id and tries the network, and a truncated file gives a Rust
deserialisation traceback. Both are CofineErrors here, naming the file and the fix.
"""

from __future__ import annotations

import hashlib
import json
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
