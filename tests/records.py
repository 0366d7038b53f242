"""A minimal valid BabyAI scenario record (docs/contracts.md, schema 1) for tests that write datasets by
hand: two steps of GoTo, the same two percepts at each."""

from __future__ import annotations

import copy
import json

PERCEPTS = [["wall", -1, 0], ["red ball", 2, 1]]
REC = {
    "schema": 1, "distribution": "babyai", "split": "val", "family": "GoTo",
    "mission": "go to the red ball", "env_id": "cofine/BabyAI-GoTo-v0", "seed": 7, "horizon": 2,
    "actions": [2, 2], "action_names": ["go forward", "go forward"],
    "steps": [{"percepts": PERCEPTS, "carrying": None}, {"percepts": PERCEPTS, "carrying": None}],
}  # fmt: skip


def records(n: int = 2, **edit) -> list[dict]:
    """``n`` copies of :data:`REC` with ids ``babyai-val-00000``…, each with ``edit`` applied."""
    return [{**copy.deepcopy(REC), "id": f"babyai-val-{i:05d}", **edit} for i in range(n)]


def dataset_text(n: int = 2, **edit) -> str:
    """:func:`records` as a JSON Lines file's text."""
    return "".join(json.dumps(r) + "\n" for r in records(n, **edit))
