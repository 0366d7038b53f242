"""The MCQA prompt ℓ(t) (paper §4.1 "Prompt Description" (1)-(6), Appendix A).

Layout (Appendix A, plus the step index the paper lists as component (6))::

    Select an action by its corresponding number:
    0: turn left
    ...
    5: toggle

    Goal of the agent: <mission>

    Observation: <observation in the chosen style>

    Previous Steps: <names of the actions taken so far, comma separated; empty at the first step>

    Step: <t + 1>

    Your next action (choose number):
    Action:

``t`` is the 0-based index of the decision (the number of actions already taken); the prompt shows
the paper's 1-based step number ``t + 1``. The prompt ends with ``"Action:"``; the scorer appends
``" "`` so that the next token is an option digit.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from cofine.actions import ACTIONS
from cofine.prompts.observation import STYLES

PROMPT_END = "Your next action (choose number):\nAction:"
_HEADER = "Select an action by its corresponding number:\n" + "".join(
    f"{i}: {name}\n" for i, name in enumerate(ACTIONS)
)


def prompt_styles() -> tuple[str, ...]:
    """Names of the observation styles (the first is the default)."""
    return tuple(STYLES)


def check_style(style: str) -> str:
    """Return ``style`` if registered, else raise a one-line CofineError naming the choices."""
    if style not in STYLES:
        from cofine.errors import CofineError

        raise CofineError(f"unknown prompt style {style!r}; choose one of {', '.join(STYLES)}")
    return style


def _action_name(a: int | str) -> str:
    if isinstance(a, str):
        if a not in ACTIONS:
            raise ValueError(f"unknown action name {a!r}")
        return a
    return ACTIONS[int(a)]


def build_prompt(
    mission: str,
    step: Mapping,
    previous_actions: Sequence[int | str],
    t: int,
    style: str = "paper",
) -> str:
    """ℓ(t): the prompt for decision ``t`` (0-based) of a scenario.

    ``step`` is ``{"percepts": [[name, forward, right], ...], "carrying": name | None}`` (a dataset
    record's ``steps[t]`` or :func:`cofine.envs.percepts` of a live env); ``previous_actions`` are
    the actions taken so far, as indices 0..5 or names.
    """
    observe = STYLES[check_style(style)]
    observation = observe(step["percepts"], step.get("carrying"), mission)
    history = ", ".join(_action_name(a) for a in previous_actions)
    return (
        f"{_HEADER}\n"
        f"Goal of the agent: {mission}\n\n"
        f"Observation: {observation}\n\n"
        f"Previous Steps:{' ' + history if history else ''}\n\n"
        f"Step: {t + 1}\n\n"
        f"{PROMPT_END}"
    )


def scenario_prompts(record: Mapping, style: str = "paper") -> list[str]:
    """The H prompts ℓ(1..H) of one dataset record (docs/contracts.md), in step order."""
    actions = record["actions"]
    return [
        build_prompt(record["mission"], step, actions[:t], t, style) for t, step in enumerate(record["steps"])
    ]
