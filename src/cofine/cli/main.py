"""`cofine` command line: one sub-command module per stage, registered here."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import threading

# Spinning OpenMP workers made torch 4-70x slower on a shared 2-core CPU (docs/scoring.md); must be
# set before torch is imported. An explicit user setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from cofine import __version__
from cofine.errors import CofineError
from cofine.locks import release_all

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


_SIGINT_SEEN = False


def _on_sigint(signum: int, frame: object) -> None:
    """Python's own Ctrl-C handler, remembering that it fired: a Ctrl-C inside a C extension's import
    (numpy, torch) surfaces as an ImportError, which is then an interruption too, not a traceback."""
    global _SIGINT_SEEN
    _SIGINT_SEEN = True
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    own = threading.current_thread() is threading.main_thread()
    own = own and signal.getsignal(signal.SIGINT) is signal.default_int_handler  # not where it is ignored
    if own:
        signal.signal(signal.SIGINT, _on_sigint)
    try:
        return _run(parse_args(argv))
    except KeyboardInterrupt:  # Ctrl-C while the sub-commands are imported (seconds on a busy machine)
        print("cofine: interrupted", file=sys.stderr)
        return 130
    except Exception:
        if not _SIGINT_SEEN:
            raise
        print("cofine: interrupted", file=sys.stderr)
        return 130
    finally:
        release_all()  # the command is over: its run folders and outputs are free again
        if own:
            signal.signal(signal.SIGINT, signal.default_int_handler)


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
