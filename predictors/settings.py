"""Typed settings from plain mappings (YAML sections): an unknown key is an
error that names it, so a misspelt key is never silently ignored."""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

SettingsT = TypeVar("SettingsT")


def reject_unknown_keys(cls: type, data: object, where: str) -> Mapping[str, Any]:
    """``data`` as a mapping whose keys are all fields of the dataclass ``cls``;
    ``where`` names the section in the error ("labelling", "planner.mpc", ...)."""
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}: expected a mapping, got {type(data).__name__}")
    known = sorted(f.name for f in dataclasses.fields(cls))
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; allowed keys are {known}")
    return data


def settings_from_dict(cls: type[SettingsT], data: object, where: str) -> SettingsT:
    """Build the settings dataclass ``cls`` from the mapping ``data``. YAML has no
    tuples: a list given for a tuple-typed field becomes a tuple (the field stays
    immutable and compares equal to its default)."""
    values = dict(reject_unknown_keys(cls, data, where))
    hints = typing.get_type_hints(cls)
    for name, value in values.items():
        if isinstance(value, list) and typing.get_origin(hints[name]) is tuple:
            values[name] = tuple(value)
    return cls(**values)
