"""Running the CLI in-process for the bad-input corpus: exit code and the one line."""

from __future__ import annotations

import re
from collections.abc import Sequence

import pytest

from sims.cli import main


def run_cli(argv: Sequence[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """``lanechange ARGV`` -> (exit code, the one line it printed on stderr); fails the
    test when stderr holds anything but exactly one line (a traceback, a usage block)."""
    code = main(list(argv))
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err}"
    return code, lines[0]


def assert_fails(argv: Sequence[str], capsys: pytest.CaptureFixture[str], code: int,
                 *patterns: str) -> str:
    """The command exits with ``code`` and its one line matches every regex pattern."""
    got, line = run_cli(argv, capsys)
    assert got == code, f"exit {got}, expected {code}: {line}"
    for pattern in patterns:
        assert re.search(pattern, line), f"{pattern!r} not in: {line}"
    return line
