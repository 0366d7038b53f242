"""BabyAI and minicity scenarios as episodes, and a default multiple-choice layout for your own steps.

A dataset record (docs/contracts.md, "Scenario dataset") becomes an :class:`~cofine.episodes.Episode`
whose steps are Appendix A's prompts ℓ(t) over the six actions "0".."5" and the expert's action; every
stage after the prompts reads episodes, so BabyAI is one task among others.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from cofine.actions import ACTIONS
from cofine.episodes import Episode, Step
from cofine.labels import labels_for
from cofine.prompts.prompt import scenario_prompts


def episode_from_record(record: Mapping, style: str = "paper", index: int = 0) -> Episode:
    """One BabyAI/minicity dataset record as an episode: its prompts in ``style``, the six actions, the expert's."""
    prompts = scenario_prompts(record, style)
    steps = tuple(Step(p, ACTIONS, int(a)) for p, a in zip(prompts, record["actions"], strict=True))
    return Episode(str(record.get("id", index)), str(record.get("family", "unknown")), steps)


def episodes_from_records(records: Sequence[Mapping], style: str = "paper") -> list[Episode]:
    """Every record of a BabyAI/minicity dataset as an episode (:func:`episode_from_record`)."""
    return [episode_from_record(r, style, i) for i, r in enumerate(records)]


def mcq_prompt(question: str, options: Sequence[str], answer_cue: str = "Answer:") -> str:
    """A default layout for a step of your own: the question, the options under their labels, the cue.

    Example:
        >>> print(mcq_prompt("Which tool cuts bread?", ["knife", "spoon"]))
        Which tool cuts bread?
        0: knife
        1: spoon
        Answer:
    """
    labels = labels_for(len(options))
    listed = "".join(f"{label}: {text}\n" for label, text in zip(labels, options, strict=True))
    return f"{question}\n{listed}{answer_cue}"
