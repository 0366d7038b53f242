"""TextWorld games: the challenge mix, seeded generation and a game-file cache (the ``textworld`` extra).

A game is named by (challenge, its settings, seed). :data:`CHALLENGES` holds the mix
``cofine data generate --distribution textworld`` draws from, each with its in-distribution settings
(splits train/cal/val) and its shifted settings (split ``ood``):

- ``cooking`` (``tw-cooking``): in distribution a one-ingredient recipe in one room
  (``--recipe 1 --take 1 --go 1``); OOD two ingredients to find across six rooms (``--recipe 2 --take 2
  --go 6``): longer plans, more rooms, more commands per step.
- ``treasure`` (``tw-treasure_hunter``): levels 3-7 (5 rooms, quests of a few steps); OOD levels 13-17
  (10 rooms, doors and containers on the way).
- ``simple`` (``tw-simple``): the fixed 6-room house with a detailed, step-by-step objective
  (``--rewards dense --goal detailed``); OOD the same games with a one-line objective (``--goal brief``).

Generating a game costs ~2-20 s of CPU (compiling it with Inform 7 ~5 s of that), so compiled games are
kept in ``$COFINE_CACHE/textworld/`` (default ``~/.cache/cofine/textworld/``) under a key of the
challenge, the settings, the seed and the textworld version; a second run reads them back.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from cofine.errors import CofineError


@dataclass(frozen=True)
class Challenge:
    """One TextWorld challenge of the mix: its ``tw-make`` name and argument lists per regime."""

    name: str  # the challenge name TextWorld registers (tw-make's first argument)
    iid: tuple[tuple[str, ...], ...]  # argument lists drawn by seed for train/cal/val
    ood: tuple[tuple[str, ...], ...]  # the same for the ood split


CHALLENGES: dict[str, Challenge] = {
    "cooking": Challenge("tw-cooking", (("--recipe", "1", "--take", "1", "--go", "1"),),
                         (("--recipe", "2", "--take", "2", "--go", "6"),)),
    "treasure": Challenge("tw-treasure_hunter", tuple(("--level", str(v)) for v in range(3, 8)),
                          tuple(("--level", str(v)) for v in range(13, 18))),
    "simple": Challenge("tw-simple", (("--rewards", "dense", "--goal", "detailed"),),
                        (("--rewards", "dense", "--goal", "brief"),)),
}
INSTALL_HINT = "install the textworld extra: scripts/setup.sh, or pip install -e '.[textworld]'"


def require_textworld():
    """The ``textworld`` module, or a one-line CofineError saying how to install it."""
    try:
        import textworld
        import textworld.challenges  # noqa: F401  (registers the challenges)
    except ImportError:
        raise CofineError(f"the TextWorld domain needs the textworld package; {INSTALL_HINT}") from None
    return textworld


def check_challenges(names: list[str] | tuple[str, ...] | None) -> tuple[str, ...]:
    """Validate a challenge list (None = the whole mix); one-line CofineError naming the choices."""
    if names is None:
        return tuple(CHALLENGES)
    names = tuple(names)
    if not names:
        raise CofineError(f"the challenge list is empty; name at least one of {', '.join(CHALLENGES)}")
    for n in names:
        if n not in CHALLENGES:
            raise CofineError(f"unknown TextWorld challenge {n!r}; choose from {', '.join(CHALLENGES)}")
    return names


@dataclass(frozen=True)
class GameSpec:
    """What names a game: the challenge of the mix, its tw-make arguments, the seed."""

    challenge: str
    args: tuple[str, ...]
    seed: int

    def to_dict(self) -> dict:
        return {"challenge": self.challenge, "args": list(self.args), "seed": self.seed}

    @classmethod
    def from_dict(cls, d: dict) -> GameSpec:
        return cls(str(d["challenge"]), tuple(str(a) for a in d["args"]), int(d["seed"]))

    def key(self) -> str:
        """The cache key of (challenge, options, seed), with the textworld version (games may differ)."""
        import textworld

        blob = json.dumps([self.challenge, list(self.args), self.seed, textworld.__version__])
        return f"{self.challenge}-s{self.seed}-{hashlib.sha256(blob.encode()).hexdigest()[:12]}"


def game_spec(challenge: str, split: str, seed: int) -> GameSpec:
    """The game of ``challenge`` for ``split`` and game seed ``seed`` (settings drawn by the seed)."""
    c = CHALLENGES[check_challenges([challenge])[0]]
    choices = c.ood if split == "ood" else c.iid
    return GameSpec(challenge, choices[seed % len(choices)], seed)


def cache_dir() -> Path:
    from cofine.io import cache_root

    return cache_root() / "textworld"


def game_file(spec: GameSpec, cache: Path | None = None) -> tuple[Path, bool]:
    """The compiled ``.z8`` of ``spec`` (made once, then read from the cache) and whether it was cached.

    A challenge whose settings TextWorld rejects, or a game that does not compile, is a one-line CofineError.
    """
    textworld = require_textworld()
    from textworld.challenges import CHALLENGES as TW_CHALLENGES

    root = cache_dir() if cache is None else Path(cache)
    final = root / spec.key()
    path = final / "game.z8"
    if path.is_file() and path.with_suffix(".json").is_file():
        return path, True
    c = CHALLENGES[check_challenges([spec.challenge])[0]]
    _, make, parser = TW_CHALLENGES[c.name]
    what = f"TextWorld game {c.name} {' '.join(spec.args)} --seed {spec.seed}"
    try:
        settings = vars(parser().parse_args(list(spec.args)))
    except SystemExit:
        raise CofineError(f"{what}: {c.name} rejects these settings; fix the challenge's arguments") from None
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{spec.key()}.", dir=root))
    try:
        options = textworld.GameOptions()
        options.seeds = spec.seed
        options.path = str(tmp / "game.z8")
        options.file_ext = ".z8"
        options.force_recompile = True
        try:
            game = make(settings, options)
            compile_game(textworld, game, options)
        except CofineError:
            raise
        except Exception as e:  # TextWorld's own errors (Inform 7 failures, impossible quests) vary by type
            raise CofineError(f"{what} does not compile: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}; "
                              "try another seed or other settings") from None
        try:
            os.replace(tmp, final)  # atomic: concurrent workers making the same game keep one copy
        except OSError:
            if not path.is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path, False


def compile_game(textworld, game, options) -> Path:
    """Compile ``game`` to ``options.path``; a failure is a CofineError (also used for games of one's own)."""
    out = Path(textworld.generator.compile_game(game, options))
    if not out.is_file():
        raise CofineError(f"TextWorld game {options.path} does not compile: no game file was written")
    return out
