"""Output files: checked writable before any work, written atomically, strict JSON.

Every file the project writes goes to a temporary sibling first (same directory, so
``os.replace`` is atomic) and is moved into place only once it is complete: a failure
or Ctrl-C leaves the old file (or none), never a half-written one that looks complete.
The temporary file is created like any other (mode 0666 minus the umask: 0644 for
the usual umask 022), unlike ``tempfile.mkstemp``'s private 0600.

JSON is strict (``allow_nan=False``). The rule for numbers JSON cannot hold: a NaN or
an infinity becomes ``null`` (:func:`to_strict_json`), e.g. a lead time that was never
measured, or an infinite cost.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np


def _nearest_existing(path: Path) -> Path:
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    return probe


def check_output_file(path: str | os.PathLike[str], what: str) -> Path:
    """``path`` as a file the process can create or replace, else ValueError naming
    ``what`` (the flag, e.g. "--json"), the path and the reason. Creates nothing."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{what} {path}: is a directory; expected a file path")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{what} {path}: the file exists and is not writable")
    _check_parent(path.parent, path, what)
    return path


def check_output_dir(path: str | os.PathLike[str], what: str) -> Path:
    """``path`` as a folder that exists or can be created and is writable, else
    ValueError naming ``what``, the path and the reason. Creates nothing."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what} {path}: is a file; expected a folder")
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise ValueError(f"{what} {path}: the folder is not writable")
        return path
    _check_parent(path.parent, path, what)
    return path


def _check_parent(parent: Path, path: Path, what: str) -> None:
    existing = _nearest_existing(parent)
    if not existing.is_dir():
        raise ValueError(f"{what} {path}: {existing} is a file, so no folder can be made "
                         "under it")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"{what} {path}: the folder {existing} is not writable")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix, so writers that infer the format
    from it still do) for the caller to write; moved onto ``path`` when the block ends
    without an exception, deleted otherwise (Ctrl-C included). Creates the parents."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.parent / f".{path.name}.{secrets.token_hex(4)}.part{path.suffix}"
    try:
        yield temporary
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str, newline: str | None = None
                      ) -> Path:
    """Write ``text`` to ``path`` atomically (see the module docstring)."""
    path = Path(path)
    with atomic_path(path) as temporary, temporary.open("x", newline=newline) as handle:
        handle.write(text)
    return path


def to_strict_json(value: Any) -> Any:
    """``value`` with every NaN / infinity replaced by None and numpy scalars and
    arrays turned into Python numbers and lists: what ``json.dumps(allow_nan=False)``
    accepts. Mapping keys are kept (ints become strings in JSON, as usual)."""
    if isinstance(value, float | np.floating):
        number = float(value)
        return number if math.isfinite(number) else None
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return to_strict_json(value.tolist())
    if isinstance(value, Mapping):
        return {key: to_strict_json(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [to_strict_json(item) for item in value]
    return value


def strict_json_dumps(value: Any, indent: int | None = 2) -> str:
    """Strict JSON text of ``value`` (non-finite numbers -> null)."""
    return json.dumps(to_strict_json(value), indent=indent, allow_nan=False)


def write_json_atomic(value: Any, path: str | os.PathLike[str]) -> Path:
    """Strict JSON of ``value``, written atomically, with a final newline."""
    return atomic_write_text(path, strict_json_dumps(value) + "\n")
