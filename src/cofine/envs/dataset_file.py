"""The one reader of scenario dataset files (docs/contracts.md, "Scenario datasets").

:func:`read_dataset` is what every command that takes a dataset uses (``data stats``, ``score``,
``train --train/--cal``, ``plan --dataset``). It checks, with file:line and the fix in the message:
UTF-8 JSON Lines of objects (via :func:`cofine.io.iter_jsonl`), every field of schema 2 (or 1) with its
type, actions in 0..5, ``horizon == len(actions) == len(steps)``, well-formed percepts, unique
scenario ids, and that ``FILE.meta.json`` (when present) vouches for exactly these bytes. Schema 2 adds the
optimal set O(t) and d(s_t) to every step and the record's ``expert``; schema 1 files (no O(t)) are read as
they are, and what needs O(t) refuses them through :func:`require_optimal_sets`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from cofine.actions import DEFAULT_EXPERT, EXPERTS, NUM_ACTIONS
from cofine.envs.levels import FAMILIES
from cofine.envs.objects import DISTRIBUTIONS
from cofine.envs.registry import env_id
from cofine.errors import CofineError
from cofine.io import check_unique_scenario, iter_jsonl, read_json_object, sha256_file

SCHEMA = 2
READ_SCHEMAS = (1, 2)  # schema 1: no optimal sets
META_KIND = "cofine-dataset-meta"
FIX = "regenerate it with `cofine data generate`"
REQUIRED = ("id", "distribution", "family", "mission", "env_id", "seed", "horizon", "actions", "steps")


def meta_path(path: str | Path) -> Path:
    """``FILE.meta.json``, the provenance marker written (last) beside a generated dataset."""
    p = Path(path)
    return p.with_name(p.name + ".meta.json")


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _check_step(step: Any, where: str, t: int) -> None:
    if not isinstance(step, dict):
        raise CofineError(f"{where}: step {t} is not an object with 'percepts' and 'carrying'; {FIX}")
    percepts = step.get("percepts")
    if not isinstance(percepts, list):
        raise CofineError(f"{where}: step {t} lacks a 'percepts' list; {FIX}")
    for p in percepts:
        if not (isinstance(p, list) and len(p) == 3 and isinstance(p[0], str) and _is_int(p[1]) and _is_int(p[2])):
            raise CofineError(
                f"{where}: step {t} has percept {p!r}, expected [name, forward, right] "
                f"(a string and two integers); {FIX}"
            )
    carrying = step.get("carrying")
    if carrying is not None and not isinstance(carrying, str):
        raise CofineError(f"{where}: step {t} has 'carrying' {carrying!r}, expected a name or null; {FIX}")


def _check_optimal(rec: dict, where: str) -> None:
    """Schema 2: the record's expert and every step's O(t) (``optimal``) and d(s_t) (``to_go``)."""
    expert, bot_h, h = rec.get("expert"), rec.get("bot_horizon"), rec["horizon"]
    if expert not in EXPERTS:
        raise CofineError(f"{where}: 'expert' must be one of {', '.join(EXPERTS)}, got {expert!r}; {FIX}")
    if not _is_int(bot_h) or bot_h < h or (expert == DEFAULT_EXPERT and bot_h != h):
        raise CofineError(f"{where}: 'bot_horizon' {bot_h!r} must be an integer, the bot plan's length "
                          f"(= horizon {h} for expert bot, >= it for expert optimal); {FIX}")
    for t, (step, a) in enumerate(zip(rec["steps"], rec["actions"], strict=True)):
        opt, to_go = step.get("optimal"), step.get("to_go")
        if (not isinstance(opt, list) or not opt or any(not _is_int(x) or not 0 <= x < NUM_ACTIONS for x in opt)
                or opt != sorted(set(opt))):
            raise CofineError(f"{where}: step {t} has 'optimal' {opt!r}, expected the optimal set O(t): "
                              f"distinct actions in 0..{NUM_ACTIONS - 1}, ascending; {FIX}")
        if not _is_int(to_go) or not 1 <= to_go <= h - t:
            raise CofineError(f"{where}: step {t} has 'to_go' {to_go!r}, expected the fewest actions left, "
                              f"1..{h - t} (the plan itself takes {h - t}); {FIX}")
        if expert == "optimal" and (a not in opt or to_go != h - t):
            raise CofineError(f"{where}: step {t} of an optimal-expert plan takes action {a}, not a shortest "
                              f"plan's (O(t) = {opt}, {to_go} left of {h - t}); {FIX}")
    if rec["steps"][-1]["to_go"] != 1 or rec["actions"][-1] not in rec["steps"][-1]["optimal"]:
        raise CofineError(f"{where}: the last action does not complete the mission by its O(t); {FIX}")


def has_optimal_sets(records: list[dict]) -> bool:
    """Whether every record carries O(t) (schema 2)."""
    return all(r.get("schema") == 2 for r in records)


def require_optimal_sets(records: list[dict], source: str, what: str) -> None:
    """A one-line CofineError unless every record of ``source`` carries O(t); ``what`` names the need."""
    old = next((r for r in records if r.get("schema") != 2), None)
    if old is not None:
        raise CofineError(f"{source}: scenario {old.get('id')!r} is schema {old.get('schema')!r}, without the optimal "
                          f"sets O(t) that {what} needs; regenerate it with `cofine data generate` (schema {SCHEMA})")


def check_record(rec: Any, where: str) -> dict:
    """Validate one dataset record (schema 2 or 1); a one-line CofineError names ``where`` and the fix."""
    if not isinstance(rec, dict):
        raise CofineError(f"{where} is not a JSON object; the file is not a cofine dataset, {FIX}")
    if not _is_int(rec.get("schema")) or rec["schema"] not in READ_SCHEMAS:
        raise CofineError(f"{where} has schema {rec.get('schema')!r}, expected {SCHEMA} (or 1, read without "
                          f"optimal sets); {FIX}")
    missing = [k for k in REQUIRED if k not in rec]
    if missing:
        raise CofineError(f"{where} lacks field(s) {', '.join(missing)}; the file is not a cofine dataset, {FIX}")
    for key in ("id", "mission", "env_id"):
        if not isinstance(rec[key], str) or not rec[key].strip():
            raise CofineError(f"{where}: '{key}' must be a non-empty string, got {rec[key]!r}; {FIX}")
    if rec["family"] not in FAMILIES or rec["distribution"] not in DISTRIBUTIONS:
        raise CofineError(
            f"{where} has unknown family/distribution {rec['family']!r}/{rec['distribution']!r}; {FIX}"
        )
    own = env_id(rec["distribution"], rec["family"])
    if rec["env_id"] != own:  # another id would be made by gymnasium as some other env (CartPole-v1, ...)
        raise CofineError(
            f"{where}: 'env_id' {rec['env_id']!r} is not cofine's env of its distribution and family ({own!r}); "
            f"{FIX}"
        )
    if not _is_int(rec["seed"]) or rec["seed"] < 0:
        raise CofineError(f"{where}: 'seed' must be a non-negative integer, got {rec['seed']!r}; {FIX}")
    actions, steps, horizon = rec["actions"], rec["steps"], rec["horizon"]
    if not isinstance(actions, list) or not isinstance(steps, list) or not actions:
        raise CofineError(f"{where} has no actions/steps lists; {FIX}")
    if any(not _is_int(a) or not 0 <= a < NUM_ACTIONS for a in actions):
        bad = next(a for a in actions if not _is_int(a) or not 0 <= a < NUM_ACTIONS)
        raise CofineError(f"{where} has action {bad!r} outside 0..{NUM_ACTIONS - 1} (the six options); {FIX}")
    if not _is_int(horizon) or horizon != len(actions) or len(steps) != len(actions):
        raise CofineError(f"{where}: horizon {horizon!r} != {len(actions)} actions / {len(steps)} steps; {FIX}")
    for t, step in enumerate(steps):
        _check_step(step, where, t)
    if rec["schema"] == 2:
        _check_optimal(rec, where)
    return rec


def check_meta(path: Path, sha256: str | None = None) -> None:
    """If ``FILE.meta.json`` exists, it must be a dataset meta whose sha256 is that of ``FILE`` (``sha256``:
    of the bytes already read, else the file is hashed now)."""
    meta = meta_path(path)
    if not meta.exists():
        return
    fix = f"regenerate both with `cofine data generate ... --out {path} --overwrite`"
    rec = read_json_object(meta, "dataset metadata", fix)
    if rec.get("kind") != META_KIND or not isinstance(rec.get("sha256"), str):
        raise CofineError(f"{meta} is not the metadata of a cofine dataset (kind {META_KIND!r}, sha256); {fix}")
    if rec["sha256"] != (sha256 or sha256_file(path)):
        raise CofineError(
            f"{path} does not match its metadata {meta} (sha256 differs: the pair was not written by one "
            f"`cofine data generate`, or the file was edited); {fix}, or delete {meta.name} if the edit is yours"
        )


def iter_dataset(path: str | Path, digest: Any = None) -> Iterator[dict]:
    """The validated records of a dataset JSONL file one at a time (memory flat in its size); the checks
    of :func:`read_dataset`, the empty-file and meta checks once the last line was read. ``digest``
    (``hashlib.sha256()``) receives the bytes as read, so the caller can vouch for exactly them."""
    path = Path(path)
    seen: dict[str, int] = {}
    digest = hashlib.sha256() if digest is None else digest
    for lineno, rec in iter_jsonl(path, FIX, what="dataset", digest=digest):
        where = f"{path}:{lineno}"
        check_record(rec, where)
        check_unique_scenario(seen, rec["id"], lineno, where, FIX)
        yield rec
    if not seen:
        raise CofineError(f"dataset {path} has no scenarios; generate one with `cofine data generate`")
    check_meta(path, digest.hexdigest())


def read_dataset(path: str | Path, digest: Any = None) -> list[dict]:
    """Read and validate a dataset JSONL file: the records, or a CofineError naming file:line and the fix.
    ``digest`` (``hashlib.sha256()``) receives the bytes as read, so the caller can vouch for exactly them."""
    return list(iter_dataset(path, digest))
