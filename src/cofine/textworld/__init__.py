"""TextWorld (Côté et al., 2018) as a second cofine domain: games no one here wrote, options that vary per step.

Needs the ``textworld`` extra (``scripts/setup.sh`` installs it). :mod:`cofine.textworld.games` makes and
caches the games of the challenge mix, :mod:`cofine.textworld.play` turns the expert's play into episodes
(admissible commands as options, Appendix A-style prompts), :mod:`cofine.textworld.generate` writes
whole splits, and :class:`TextWorldTask` runs a game under the help-asking planner.
"""

from __future__ import annotations

from cofine.textworld.games import CHALLENGES, GameSpec, check_challenges, game_file, game_spec
from cofine.textworld.generate import generate_textworld, write_textworld_episodes
from cofine.textworld.play import play_expert, step_options, textworld_prompt
from cofine.textworld.task import TextWorldTask

__all__ = [
    "CHALLENGES",
    "GameSpec",
    "TextWorldTask",
    "check_challenges",
    "game_file",
    "game_spec",
    "generate_textworld",
    "play_expert",
    "step_options",
    "textworld_prompt",
    "write_textworld_episodes",
]
