"""TextWorld games as cofine episodes: per-step options, the Appendix A-style prompt, the expert's play.

Per step, the options are TextWorld's admissible commands. Where there are more than
:data:`cofine.labels.MAX_OPTIONS` (26), they are the expert's command plus a deterministic sample of the
others, seeded by (game seed, step). Either way the list is shuffled by the same seed, so the expert's
position is uniform over the K positions, never first by construction. The expert is TextWorld's own
plan (``policy_commands``, re-planned after every step); its first command is the step's answer.
"""

from __future__ import annotations

import random
import re
from collections.abc import Sequence
from pathlib import Path

from cofine.episodes import Episode, Step
from cofine.errors import CofineError
from cofine.labels import MAX_OPTIONS, labels_for
from cofine.textworld.games import GameSpec, game_file, require_textworld

PROMPT_END_NUMBER = "Your next command (choose number):\nCommand:"
PROMPT_END_LETTER = "Your next command (choose letter):\nCommand:"
HISTORY = 10  # previous commands shown (the last ones); longer histories say how many came before


def clean(text: str) -> str:
    """TextWorld's text on one line: no status bar, no prompt marker, no runs of whitespace."""
    text = re.split(r"\n\s*>", text, maxsplit=1)[0]  # the prompt line and the status bar after it
    text = re.sub(r"Your score has just gone up by \w+ points?\.", "", text)
    text = re.sub(r"-= (.+?) =-", r"\1:", text)
    return " ".join(text.split())


def step_options(admissible: Sequence[str], expert: str, seed: int, t: int) -> tuple[tuple[str, ...], int, bool]:
    """(options, the expert's index, whether the admissible list was cut to fit the labels).

    ``admissible`` must not be empty; the expert's command is always an option (also where TextWorld's
    admissible list lacks it)."""
    others = sorted({c for c in admissible if c != expert})
    rng = random.Random(f"cofine-textworld:{seed}:{t}")
    truncated = len(others) + 1 > MAX_OPTIONS
    if truncated:
        others = rng.sample(others, MAX_OPTIONS - 1)
    if not others:
        raise CofineError(f"TextWorld game seed {seed} step {t}: {expert!r} is the only admissible command; "
                          "a choice needs two options")
    options = [*others, expert]
    rng.shuffle(options)
    return tuple(options), options.index(expert), truncated


def textworld_prompt(objective: str, observation: str, previous: Sequence[str], t: int,
                     options: Sequence[str]) -> str:
    """ℓ(t) for a TextWorld step, in the layout of the paper's Appendix A (options first, then the goal,
    the observation, the previous commands, the step); ends with ``"Command:"``."""
    labels = labels_for(len(options))
    listed = "".join(f"{lab}: {cmd}\n" for lab, cmd in zip(labels, options, strict=True))
    shown = list(previous[-HISTORY:])
    history = ", ".join(shown)
    if len(previous) > len(shown):
        history = f"({len(previous) - len(shown)} earlier) {history}"
    end = PROMPT_END_NUMBER if labels[0].isdigit() else PROMPT_END_LETTER
    kind = "number" if labels[0].isdigit() else "letter"
    return (
        f"Select a command by its corresponding {kind}:\n{listed}\n"
        f"Goal of the agent: {objective}\n\n"
        f"Observation: {observation}\n\n"
        f"Previous commands:{' ' + history if history else ''}\n\n"
        f"Step: {t + 1}\n\n"
        f"{end}"
    )


INFOS = dict(admissible_commands=True, policy_commands=True, objective=True, description=True,
             inventory=True, won=True, lost=True, feedback=True)


def start(path: str | Path):
    """A TextWorld environment on a compiled game file with the infos cofine reads."""
    import warnings

    textworld = require_textworld()
    try:
        with warnings.catch_warnings():  # jericho: "not fully supported" (its own score tracking; unused here)
            warnings.filterwarnings("ignore", message=".*is not fully supported")
            return textworld.start(str(path), request_infos=textworld.EnvInfos(**INFOS))
    except Exception as e:  # TextWorld raises IOError, ValueError, jericho errors ... for a bad file
        raise CofineError(f"TextWorld cannot load game {path}: {type(e).__name__}: {e}; "
                          "pass a game compiled by tw-make") from None


def observation_of(state, t: int) -> str:
    """What the agent perceives: the last command's feedback (after step 0), the room, the inventory."""
    room = clean(state["description"] or "")
    parts = []
    if t > 0:
        feedback = clean(state["feedback"] or "")
        if feedback and feedback != room:
            parts.append(feedback)
    parts.append(room)
    parts.append(clean(state["inventory"] or ""))
    return " ".join(p for p in parts if p)


def play_expert(spec: GameSpec, path: str | Path, horizon_cap: int = 64) -> tuple[list[dict], dict]:
    """Play TextWorld's expert on a game to success: its steps ({prompt, options, answer, truncated,
    admissible}) and a summary. A game whose expert does not succeed within ``horizon_cap`` commands, or a
    step with no admissible command, is a one-line CofineError."""
    env = start(path)
    what = f"TextWorld game {spec.challenge} seed {spec.seed} ({path})"
    try:
        state = env.reset()
        objective = clean(state["objective"] or "")
        steps: list[dict] = []
        commands: list[str] = []
        done = False
        while not done:
            t = len(steps)
            if t >= horizon_cap:
                raise CofineError(f"{what}: the expert plan does not succeed within {horizon_cap} commands; "
                                  "raise the horizon cap or drop this seed")
            admissible = list(state["admissible_commands"] or [])
            if not admissible:
                raise CofineError(f"{what} step {t}: the admissible command list is empty; "
                                  "the game cannot be offered as a choice")
            plan = state["policy_commands"] or []
            if not plan:
                raise CofineError(f"{what} step {t}: the expert plan is empty before the game is won; "
                                  "the game has no solution from here")
            expert = plan[0]
            options, answer, truncated = step_options(admissible, expert, spec.seed, t)
            prompt = textworld_prompt(objective, observation_of(state, t), commands, t, options)
            steps.append({"prompt": prompt, "options": options, "answer": answer, "truncated": truncated,
                          "admissible": len(admissible)})
            commands.append(expert)
            state, _, done = env.step(expert)
        if not state["won"]:
            raise CofineError(f"{what}: the expert plan does not succeed (the game ended "
                              f"{'lost' if state['lost'] else 'without a win'} after {len(commands)} commands)")
    finally:
        env.close()
    return steps, {"commands": commands, "objective": objective}


def make_episode(spec: GameSpec, index: int, split: str, horizon_cap: int = 64,
                 cache: Path | None = None) -> tuple[dict, dict]:
    """One game as an episodes-file line (with its ``game`` key) and its per-step stats."""
    path, cached = game_file(spec, cache)
    steps, summary = play_expert(spec, path, horizon_cap)
    episode = Episode(f"textworld-{split}-{index:05d}", spec.challenge,
                      tuple(Step(s["prompt"], s["options"], s["answer"]) for s in steps))
    line = {**episode.check(f"textworld game {spec.key()}").to_dict(), "game": spec.to_dict()}
    stats = {"cached": cached, "k": [len(s["options"]) for s in steps],
             "admissible": [s["admissible"] for s in steps], "truncated": [s["truncated"] for s in steps],
             "answers": [s["answer"] for s in steps]}
    return line, stats
