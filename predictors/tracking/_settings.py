"""Typed settings from plain dicts (a YAML section): unknown keys are errors."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")


def settings_from_dict(cls: type[T], data: Mapping[str, Any], section: str) -> T:
    """Build the frozen settings dataclass ``cls`` from ``data``.

    Raises ValueError naming every unknown key (a misspelt key must not be
    silently ignored) and naming the valid keys.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{section} settings must be a mapping, got {type(data).__name__}")
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ValueError(
            f"unknown {section} setting(s) {unknown}; valid keys are {sorted(names)}"
        )
    return cls(**dict(data))
