"""The one reader of an adapter folder's own files: ``cofine_adapter.json`` and the LoRA weights.

peft is only handed a folder these checks passed: given a folder without its weights file peft
takes the path for a Hugging Face hub id and tries the network, and a truncated file gives a Rust
deserialisation traceback. Both are CofineErrors here, naming the file and the fix.
"""

from __future__ import annotations

from pathlib import Path

from cofine.errors import CofineError
from cofine.io import read_json_object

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
