"""Typed settings from plain mappings (YAML): an unknown key is an error that names it."""

from __future__ import annotations

from dataclasses import fields
from typing import Any, TypeVar

SettingsT = TypeVar("SettingsT")


def settings_from_dict(
    cls: type[SettingsT], values: dict[str, Any] | None, where: str
) -> SettingsT:
    """Build the settings dataclass ``cls`` from ``values``; ``where`` names the
    section in error messages ("labelling", "traffic", ...)."""
    values = dict(values or {})
    known = {f.name for f in fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown {where} setting(s) {unknown}; known: {sorted(known)}")
    return cls(**values)
