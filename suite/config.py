"""Frozen-dataclass configurations built from ``key=value`` strings, refusing unknown keys."""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from suite.errors import ConfigError

Config = TypeVar("Config")


def _coerce(key: str, text: Any, annotation: Any) -> Any:
    if not isinstance(text, str):
        return text
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if text.lower() in ("none", "null", "") and type(None) in args:
            return None
        errors = []
        for option in (a for a in args if a is not type(None)):
            try:
                return _coerce(key, text, option)
            except ConfigError as error:
                errors.append(str(error))
        raise ConfigError("; ".join(errors))
    if origin is tuple:
        element = args[0] if args else str
        parts = [p for p in text.replace(";", ",").split(",") if p.strip()]
        try:
            return tuple(_coerce(key, p.strip(), element) for p in parts)
        except ConfigError:
            name = getattr(element, "__name__", str(element))
            raise ConfigError(
                f"{key}={text!r}: every comma-separated entry must be a valid {name} (e.g. {key}=5,5)"
            ) from None
    try:
        if annotation is bool:
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        if annotation is int:
            return int(text)
        if annotation is float:
            return float(text)
        if annotation is str:
            return text
    except ValueError:
        raise ConfigError(f"{key}={text!r} is not a valid {annotation.__name__}") from None
    raise ConfigError(f"{key}: cannot parse values of type {annotation}")


def field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.init]


def build(cls: type[Config], overrides: Mapping[str, Any]) -> Config:
    """cls(**overrides) with strings parsed by the field's annotation; unknown keys are an error."""
    hints = typing.get_type_hints(cls)
    names = field_names(cls)
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise ConfigError(
            f"unknown option(s) {', '.join(unknown)} for {getattr(cls, 'name', cls.__name__)}; "
            f"valid options: {', '.join(names)}"
        )
    values = {key: _coerce(key, value, hints[key]) for key, value in overrides.items()}
    return cls(**values)


def parse_assignments(pairs: list[str] | None) -> dict[str, str]:
    """["a=1", "b=x"] -> {"a": "1", "b": "x"}; refuses items without '='."""
    out: dict[str, str] = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set expects key=value, got {pair!r}")
        out[key.strip()] = value.strip()
    return out


def differing_fields(config: Any) -> dict[str, Any]:
    """The fields whose values differ from the class defaults (for stable labels)."""
    defaults = type(config)()
    return {
        f.name: getattr(config, f.name)
        for f in dataclasses.fields(config)
        if f.init and getattr(config, f.name) != getattr(defaults, f.name)
    }


def as_text(value: Any) -> str:
    """A setting as it would be written in ``--set key=value`` (tuples comma-joined)."""
    if isinstance(value, tuple | list):
        return ",".join(as_text(v) for v in value)
    return str(value)
