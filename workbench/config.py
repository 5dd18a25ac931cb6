"""Configs (frozen dataclasses) to and from plain dicts (JSON files, manifests), every key
checked, and overridden field by field (command-line flags over a --config file).

``from_dict(TrainConfig, {"epochs": 5, "detector": {"head_channels": 32}})`` fills what the
dict leaves out with the defaults; an unknown key or a value of the wrong kind is a
ValueError naming the key path.
"""

from __future__ import annotations

import dataclasses
import typing


def to_dict(config) -> dict:
    """A (nested) config dataclass as a JSON-ready dict (tuples become lists)."""
    return json_ready(dataclasses.asdict(config))


def json_ready(value):
    """Tuples to lists, through nested dicts and lists."""
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    return value


def from_dict(cls, data: dict, where: str = ""):
    """Build dataclass ``cls`` from ``data`` (nested dataclasses from nested dicts)."""
    if not isinstance(data, dict):
        raise ValueError(f"{where or cls.__name__}: expected an object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(fields)
    if unknown:
        raise ValueError(
            f"{where or cls.__name__}: unknown keys {sorted(unknown)} (known: {sorted(fields)})"
        )
    values = {}
    for name, value in data.items():
        key = f"{where}.{name}" if where else name
        values[name] = _convert(hints[name], value, key)
    return cls(**values)


def _convert(hint, value, key: str):
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, key)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ValueError(f"{key}: expected a list, got {value!r}")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, key) for v in value)
        if len(args) != len(value):
            raise ValueError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, key) for a, v in zip(args, value, strict=True))
    if origin is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{key}: expected an object, got {value!r}")
        value_hint = typing.get_args(hint)[1] if typing.get_args(hint) else None
        return {k: _convert(value_hint, v, f"{key}.{k}") for k, v in value.items()}
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{key}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{key}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{key}: expected a string, got {value!r}")
        return value
    return value


def with_overrides(config, overrides: dict, where: str = ""):
    """``config`` with the fields named by dotted keys replaced (``{"lift.method": "core"}``
    replaces ``config.lift.method``); values are checked as ``from_dict`` checks them. An
    unknown key is a ValueError naming it."""
    grouped: dict[str, dict] = {}
    values = {}
    fields = {f.name for f in dataclasses.fields(config)}
    hints = typing.get_type_hints(type(config))
    for key, value in overrides.items():
        head, _, rest = key.partition(".")
        path = f"{where}.{head}" if where else head
        if head not in fields:
            raise ValueError(f"{path}: unknown key (known: {sorted(fields)})")
        if rest:
            grouped.setdefault(head, {})[rest] = value
        else:
            values[head] = _convert(hints[head], value, path)
    for head, inner in grouped.items():
        path = f"{where}.{head}" if where else head
        values[head] = with_overrides(getattr(config, head), inner, path)
    return dataclasses.replace(config, **values)
