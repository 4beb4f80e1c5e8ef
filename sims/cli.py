"""``lanechange`` command line.

Each command group lives in its own module under :mod:`sims.commands` and
exposes ``register(subparsers)``; heavy imports (torch, highway-env) happen
inside the handlers so that ``lanechange --help`` stays fast.

Exit status and messages (always one line on stderr, ``lanechange CMD: error: ...``):

- 2: bad input (a file, key or flag, its value and what was expected). Handlers check
  every input, output paths included, before any work, then call :func:`begin_work`.
- 1: a failure during the work. No traceback unless ``LANECHANGE_DEBUG=1``.
- 130: interrupted (Ctrl-C); outputs are written atomically, so nothing half-written
  is left that looks complete.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback
from collections.abc import Sequence
from typing import NoReturn

import yaml

COMMAND_MODULES: tuple[str, ...] = (
    "sims.commands.data",
    "sims.commands.bench",
    "sims.commands.predictors",
    "sims.commands.evaluate",
)
DEBUG_ENV = "LANECHANGE_DEBUG"
"""Set to 1 to get the traceback of a failure as well as its one line."""
EXIT_INPUT, EXIT_WORK, EXIT_INTERRUPTED = 2, 1, 130


class CommandError(Exception):
    """A user-facing error: printed as one line, exit status 2 (1 once work has begun)."""


INPUT_ERRORS: tuple[type[BaseException], ...] = (
    CommandError, ValueError, OSError, KeyError, yaml.YAMLError)
"""What a bad input raises; before :func:`begin_work` they exit 2."""

_work_begun = False


def begin_work() -> None:
    """Every input is checked: failures from here on are failures of the work (exit 1)."""
    global _work_begun
    _work_begun = True


def seed(text: str) -> int:
    """argparse type of ``--seed``: numpy seeds are whole numbers >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}"
                                         ) from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {value}")
    return value


class _OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is the one line ``lanechange: error: ...`` (exit 2)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _OneLineParser(
        prog="lanechange",
        description="Lane-change decision planner: intent prediction, game-theoretic "
        "interaction and chance-constrained MPC.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                       parser_class=_OneLineParser)
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(subparsers)
    return parser


def one_line(error: BaseException) -> str:
    """The error's message on one line (KeyError's repr quotes stripped)."""
    message = error.args[0] if isinstance(error, KeyError) and error.args else error
    text = " ".join(str(message).split())
    return text or type(error).__name__


def main(argv: Sequence[str] | None = None) -> int:
    global _work_begun
    _work_begun = False
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # --help (0) or a usage error (2), already printed
        return int(stop.code or 0) if not isinstance(stop.code, str) else EXIT_INPUT
    name = f"lanechange {args.command}"
    debug = os.environ.get(DEBUG_ENV, "") not in ("", "0")
    try:
        result = args.handler(args)
    except KeyboardInterrupt:
        print(f"{name}: interrupted (Ctrl-C); no output was left half-written",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    except INPUT_ERRORS as error:
        if debug:
            traceback.print_exc()
        if _work_begun:
            print(f"{name}: error during the run: {one_line(error)}", file=sys.stderr)
            return EXIT_WORK
        print(f"{name}: error: {one_line(error)}", file=sys.stderr)
        return EXIT_INPUT
    except Exception as error:  # a failure during the work
        if debug:
            traceback.print_exc()
        hint = "" if debug else f" (set {DEBUG_ENV}=1 for the traceback)"
        print(f"{name}: error during the run: {type(error).__name__}: {one_line(error)}"
              f"{hint}", file=sys.stderr)
        return EXIT_WORK
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
