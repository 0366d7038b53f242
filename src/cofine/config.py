"""Typed configs from YAML with dotted ``key=value`` overrides (torchtune style).

Configs are nested dataclasses. Unknown keys and wrong types are errors that name the key and
list the valid ones; the resolved config is a plain dict saved next to every run. A file may
``include:`` others as its base (:func:`read_config_file`), as lm-evaluation-harness task files do.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any, TypeVar

import yaml

from cofine.errors import CofineError
from cofine.io import read_text

T = TypeVar("T")
_ABSENT = object()  # a key missing from one side of diff_keys


def _check_type(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _check_type(value, a, key)
            except CofineError as e:
                errors.append(str(e))
        raise CofineError(errors[0] if errors else f"config key '{key}': bad value {value!r}")
    if origin in (list, tuple):
        if not isinstance(value, list | tuple):
            raise CofineError(f"config key '{key}' must be a list, got {value!r}")
        (inner, *_) = typing.get_args(tp) or (Any,)
        return [_check_type(v, inner, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise CofineError(f"config key '{key}' must be a mapping, got {value!r}")
        return dict(value)
    if tp is float:
        if isinstance(value, str):  # PyYAML (YAML 1.1) reads 1e-4 (no dot) as a string: every config gets this
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise CofineError(f"config key '{key}' must be a number, got {value!r}")
        try:
            value = float(value)
        except OverflowError:  # an integer too large for a float
            value = math.inf
        if not math.isfinite(value):  # .nan, .inf, "nan": no setting means NaN or infinity
            raise CofineError(f"config key '{key}' must be a finite number, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise CofineError(f"config key '{key}' must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise CofineError(f"config key '{key}' must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise CofineError(f"config key '{key}' must be a string, got {value!r}")
        return value
    return value


def from_dict(cls: type[T], data: dict, prefix: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; unknown keys and wrong types raise CofineError."""
    if not isinstance(data, dict):
        raise CofineError(f"config section '{prefix or '<root>'}' must be a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields), key=repr)  # keys may mix types (1 and "a" in YAML)
    if unknown:
        where = f" in section '{prefix.rstrip('.')}'" if prefix else ""
        raise CofineError(
            f"unknown config key '{prefix}{unknown[0]}'{where}; valid keys: {', '.join(sorted(fields))}"
        )
    kwargs = {}
    for name, value in data.items():
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            kwargs[name] = from_dict(tp, value, f"{prefix}{name}.")
        else:
            kwargs[name] = _check_type(value, tp, f"{prefix}{name}")
    return cls(**kwargs)


MAX_SEED = 2**63 - 1  # torch, numpy and random all take seeds in 0..MAX_SEED (torch overflows past 2**64)


def check_seed(seed: Any, what: str) -> int:
    """``seed`` if it is an integer in 0..MAX_SEED, else a CofineError naming ``what`` (e.g. "--seed")."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        shown = repr(seed) if len(repr(seed)) <= 40 else repr(seed)[:37] + "..."
        raise CofineError(f"{what} {shown} is not a seed: give an integer in 0..2**63-1, e.g. 0")
    return seed


def to_dict(cfg: Any) -> dict:
    """The config dataclass ``cfg`` as a nested plain dict (what is saved next to every run)."""
    return dataclasses.asdict(cfg)


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``a.b.c=value`` overrides (values parsed as YAML) to a nested dict, in place."""
    for ov in overrides:
        if "=" not in ov:
            raise CofineError(f"override '{ov}' is not of the form key=value (e.g. train.lr=1e-4)")
        key, raw = ov.split("=", 1)
        try:
            value = load_yaml(raw) if raw != "" else ""
        except yaml.YAMLError:
            value = raw
        except CofineError as e:
            raise CofineError(f"override '{key}=...': {e}") from None
        node = data
        parts = key.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise CofineError(f"override '{ov}': '{p}' is not a section")
        node[parts[-1]] = value
    return data


def flatten_dict(d: dict, prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}; keys given dotted stay as they are (an empty mapping is a value)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(flatten_dict(v, f"{prefix}{k}.") if isinstance(v, dict) and v else {f"{prefix}{k}": v})
    return out


def as_overrides(flat: dict[str, Any]) -> list[str]:
    """Dotted ``key=value`` strings that :func:`apply_overrides` parses back to ``flat``'s values."""
    def dump(v: Any) -> str:
        return yaml.safe_dump(v, default_flow_style=True, width=10**9).removesuffix("\n...\n").strip()

    return [f"{k}={dump(v)}" for k, v in flat.items()]


def get_dotted(d: dict, key: str, default: Any = None) -> Any:
    """The value at dotted ``key`` in a nested dict (a level may hold the rest of the key dotted), else
    ``default``."""
    if key in d:
        return d[key]
    head, _, rest = key.partition(".")
    return get_dotted(d[head], rest, default) if rest and isinstance(d.get(head), dict) else default


def _defaults(cls: type) -> dict:
    return to_dict(cls())


def merge_dicts(base: dict, top: dict) -> dict:
    """``base`` updated by ``top``, recursively where both hold a mapping under a key (neither is changed)."""
    out = dict(base)
    for k, v in top.items():
        out[k] = merge_dicts(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def diff_keys(
    a: Any, b: Any, prefix: str = "", *, ignore: Collection[str] = (), missing_is_none: bool = False
) -> list[str]:
    """Sorted dotted keys whose values differ between two nested dicts (e.g. two resolved configs).

    Recurses where both sides hold a mapping; a key on one side only differs, unless
    ``missing_is_none`` and the other side holds None there. Dotted keys in ``ignore`` (at any depth,
    e.g. "model.device") are skipped. ``prefix`` is prepended to every key ("train." gives "train.lr").
    """
    if not (isinstance(a, dict) and isinstance(b, dict)):
        return [] if a == b else [prefix.rstrip(".")]
    absent = None if missing_is_none else _ABSENT
    out: list[str] = []
    for k in sorted(set(a) | set(b)):
        key = f"{prefix}{k}"
        if key not in ignore:
            out += diff_keys(
                a.get(k, absent), b.get(k, absent), key + ".", ignore=ignore, missing_is_none=missing_is_none
            )
    return out


MAX_YAML_DEPTH = 50  # nesting levels of a config; deeper is refused (PyYAML itself would hit RecursionError)


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, except that a key repeated in one mapping is an error (PyYAML keeps the last),
    aliases (``*name``) are refused (no alias bomb can expand, and no config needs them) and nesting
    deeper than MAX_YAML_DEPTH is refused."""

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise CofineError(
                f"line {event.start_mark.line + 1}: the alias *{event.anchor} is refused (cofine reads no YAML "
                "anchors or aliases, so none can expand without bound); write the value out"
            )
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                mark = self.peek_event().start_mark
                raise CofineError(f"line {mark.line + 1}: nested deeper than {MAX_YAML_DEPTH} levels; flatten it")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            try:
                first = seen.setdefault(key, key_node.start_mark.line + 1)
            except TypeError:  # an unhashable key: the base class reports it
                continue
            if first != key_node.start_mark.line + 1:
                raise CofineError(
                    f"key {key!r} appears twice (lines {first} and {key_node.start_mark.line + 1}); "
                    "keep one of them"
                )
        return super().construct_mapping(node, deep=deep)


def load_yaml(text: str) -> Any:
    """The one YAML parser: safe, unique keys, no aliases, depth ≤ MAX_YAML_DEPTH; an integer too long
    for Python (4,300+ digits) is a CofineError too. Raises yaml.YAMLError for malformed YAML."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)
    except RecursionError:
        raise CofineError(f"nested too deeply (more than {MAX_YAML_DEPTH} levels); flatten it") from None
    except ValueError as e:  # int() of a 4,300+ digit number
        raise CofineError(f"a value is refused ({e}); give a shorter number") from None


def read_yaml_mapping(path: str | Path, where: str = "configs/") -> dict:
    """The one YAML reader: the top-level mapping of ``path``. A missing, binary, non-UTF-8 or malformed
    file, a repeated key, a ``!!python`` tag or a non-mapping top level is a CofineError naming the file."""
    p = Path(path)
    if not p.is_file():
        raise CofineError(f"config file {p} does not exist; give a YAML file (see {where})")
    text = read_text(p, "config file", f"give a YAML file (see {where})")
    try:
        data = load_yaml(text) or {}
    except yaml.YAMLError as e:
        raise CofineError(f"config file {p} is not valid YAML: {' '.join(str(e).split())}") from None
    except CofineError as e:
        raise CofineError(f"config file {p}: {e}") from None
    if not isinstance(data, dict):
        raise CofineError(f"config file {p} must hold a mapping at the top level")
    return data


INCLUDE_KEY = "include"


def read_config_file(path: str | Path, where: str = "configs/", _chain: tuple[Path, ...] = ()) -> dict:
    """The top-level mapping of YAML file ``path`` with its ``include:`` resolved.

    ``include: FILE`` (or a list of files) names files whose mappings form this file's base: they are
    merged in order, then this file's own keys override theirs, section by section (:func:`merge_dicts`).
    A relative name is resolved from the folder of the file that includes it; included files may include
    others. A missing included file or an include cycle is a CofineError naming the files.
    """
    p = Path(path)
    data = read_yaml_mapping(p, where)
    if INCLUDE_KEY not in data:
        return data
    names = data.pop(INCLUDE_KEY)
    names = [names] if isinstance(names, str) else names
    if not (isinstance(names, list) and names and all(isinstance(n, str) and n.strip() for n in names)):
        raise CofineError(f"config file {p}: '{INCLUDE_KEY}' must be a file path or a list of file paths")
    chain = (*_chain, p.resolve())
    base: dict = {}
    for name in names:
        inc = p.parent / name
        if inc.resolve() in chain:
            cycle = " -> ".join(str(c) for c in (*chain, inc.resolve()))
            raise CofineError(f"config file {p}: include cycle {cycle}; remove one of these includes")
        if not inc.is_file():
            raise CofineError(
                f"config file {p}: included file {name} ({inc}) does not exist; fix '{INCLUDE_KEY}' "
                "(a relative path is resolved from the including file's folder)"
            )
        base = merge_dicts(base, read_config_file(inc, where, chain))
    return merge_dicts(base, data)


def load_config(
    cls: type[T],
    path: str | Path | None = None,
    overrides: list[str] | None = None,
    *,
    where: str = "configs/",
    normalise: Callable[[dict], dict] | None = None,
) -> T:
    """Defaults of ``cls`` <- YAML file ``path`` (with its ``include:``, :func:`read_config_file`) <- dotted
    ``overrides``, validated by type.

    ``where`` is the folder named in the error for a missing or bad file. ``normalise`` (if given)
    rewrites the raw dict in place, once after the YAML and once after the overrides (aliases,
    shorthands). Strings such as "1e-4" become floats for float keys (:func:`from_dict`).
    """
    data = read_config_file(path, where) if path is not None else {}
    if normalise is not None:
        normalise(data)
    apply_overrides(data, overrides or [])
    if normalise is not None:
        normalise(data)
    return from_dict(cls, merge_dicts(_defaults(cls), data))
