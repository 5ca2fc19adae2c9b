"""The ``sonoptic`` command line: a thin dispatcher over ``sonoptic.commands``.

Each subcommand lives in its own module of :mod:`sonoptic.commands` exposing
``register(subparsers)``; the module's parser sets ``func`` to a callable taking the
parsed arguments and returning an exit code. Expected failures (bad files, bad
parameters) print one line ``sonoptic: error: ...`` and exit with status 1.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings
from collections.abc import Sequence
from typing import TextIO

from sonoptic import __version__
from sonoptic.errors import SonopticError

__all__ = ["COMMANDS", "build_parser", "main"]

#: Subcommand modules, in the order ``sonoptic --help`` lists them.
COMMANDS: tuple[str, ...] = ("info", "render", "enhance", "metrics", "simulate", "calibrate",
                             "fuse", "reproduce", "demo", "record", "replay", "devices",
                             "serve")


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="sonoptic",
        description="Underwater optical-sonar image fusion: read, enhance, score, simulate.",
    )
    parser.add_argument("--version", action="version", version=f"sonoptic {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"sonoptic.commands.{name}").register(sub)
    return parser


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: TextIO | None = None, line: str | None = None) -> None:
    """Warnings as one line each: ``sonoptic: warning: ...`` (no source line)."""
    print(f"sonoptic: warning: {message}", file=sys.stderr if file is None else file)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sonoptic`` console script.

    Expected failures print ``sonoptic: error: ...`` and return 1; an unexpected one
    prints one line too (set ``SONOPTIC_DEBUG=1`` for the traceback).
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    previous = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # e.g. `sonoptic info X | head`
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - silence the final flush
        except OSError:
            pass
        return 0
    except (SonopticError, ValueError, OSError) as exc:
        print(f"sonoptic: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("sonoptic: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if os.environ.get("SONOPTIC_DEBUG"):
            raise
        print(f"sonoptic: error: unexpected {type(exc).__name__}: {exc} "
              "(set SONOPTIC_DEBUG=1 for a traceback)", file=sys.stderr)
        return 1
    finally:
        warnings.showwarning = previous


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
