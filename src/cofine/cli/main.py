"""`cofine` command line: one sub-command module per stage, registered here."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys

# Spinning OpenMP workers made torch 4-70x slower on a shared 2-core CPU (docs/scoring.md); must be
# set before torch is imported. An explicit user setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from cofine import __version__
from cofine.errors import CofineError

# sub-command modules; each defines register(subparsers) and sets args.func
_COMMANDS = ["data", "score", "calibrate", "evaluate", "plan", "interventions", "train", "experiment"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cofine", description="Conformal LLM planners and CoFineLLM fine-tuning.")
    parser.add_argument("--version", action="version", version=f"cofine {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in _COMMANDS:
        try:
            mod = importlib.import_module(f"cofine.cli.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"cofine.cli.{name}":
                continue  # stage not built yet
            raise
        mod.register(sub)
    return parser


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Parse the command line; key=value items after an option join the command's positional list.

    argparse collects a positional list only up to the first option, so `cofine train x.yaml --out D a=1`
    would leave `a=1` over as an unrecognized argument.
    """
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        if isinstance(getattr(args, "items", None), list) and not any(e.startswith("-") for e in extra):
            args.items += extra
        else:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        return _run(args)
    finally:
        from cofine.locks import release_all

        release_all()  # the command is over: its run folders and outputs are free again


def _run(args: argparse.Namespace) -> int:
    """Run the sub-command; a CofineError or OSError is one ``cofine: error:`` line and exit 2."""
    try:
        rc = args.func(args)
    except CofineError as e:
        print(f"cofine: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cofine: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `cofine data stats X | head`: the reader left; stop quietly, as cat does
        with contextlib.suppress(OSError, ValueError):  # no flush error at exit either
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as e:  # a disk or permission fault no reader or writer turned into a CofineError
        where = f" ({e.filename})" if e.filename else ""
        print(
            f"cofine: error: {e.strerror or e}{where}; check that path, its permissions and the free disk "
            "space, then run the command again",
            file=sys.stderr,
        )
        return 2
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
