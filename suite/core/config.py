"""Frozen-dataclass configurations built from ``key=value`` strings, refusing unknown keys."""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from suite.core.errors import ConfigError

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
        parts = text.replace(";", ",").split(",")
        if any(not part.strip() for part in parts) and text.strip():
            raise ConfigError(f"{key}={text!r}: an entry between commas is empty; write every entry (e.g. {key}=5,5)")
        parts = [p for p in parts if p.strip()]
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


def option_groups(cls: type) -> dict[str, type]:
    """The fields of ``cls`` that are themselves option dataclasses (e.g. ``PinnSolver.lm: LMOptions``).

    Their fields are the settings' keys, flattened: ``--set max_iterations=400`` sets ``solver.lm.max_iterations``.
    """
    hints = typing.get_type_hints(cls)
    return {
        f.name: hints[f.name]
        for f in dataclasses.fields(cls)
        if f.init and isinstance(hints[f.name], type) and dataclasses.is_dataclass(hints[f.name])
    }


def field_names(cls: type) -> list[str]:
    """Every setting key of ``cls``, option groups flattened; a key declared twice is a programming error."""
    groups = option_groups(cls)
    names: list[str] = []
    for f in dataclasses.fields(cls):
        if f.init:
            names.extend(field_names(groups[f.name]) if f.name in groups else [f.name])
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise TypeError(f"{cls.__name__}: setting(s) {', '.join(repeated)} declared in more than one option group")
    return names


def describe(cls: type) -> dict[str, str]:
    """Each setting key of ``cls`` with its one-line meaning ("" where none is given): the ``option_help``
    mappings of its option groups, then of its bases, the class's own last (the nearest one wins)."""
    described: dict[str, str] = {}
    for group in option_groups(cls).values():
        described.update(getattr(group, "option_help", {}))
    for klass in reversed(cls.__mro__):
        described.update(vars(klass).get("option_help", {}))
    return {key: described.get(key, "") for key in field_names(cls)}


def settings(config: Any) -> dict[str, Any]:
    """Every setting of a built config by its flat key (option groups flattened), in declaration order."""
    groups = option_groups(type(config))
    values: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        if f.init:
            value = getattr(config, f.name)
            values.update(settings(value) if f.name in groups else {f.name: value})
    return values


def _hints(cls: type) -> dict[str, Any]:
    groups = option_groups(cls)
    hints = {key: value for key, value in typing.get_type_hints(cls).items() if key not in groups}
    for group in groups.values():
        hints.update(_hints(group))
    return hints


def _assemble(cls: type, values: Mapping[str, Any]) -> Any:
    groups = option_groups(cls)
    own = {f.name for f in dataclasses.fields(cls) if f.init and f.name not in groups}
    arguments = {key: value for key, value in values.items() if key in own}
    defaults = None
    for name, group in groups.items():
        keys = set(field_names(group))
        chosen = {key: value for key, value in values.items() if key in keys}
        if chosen:
            defaults = defaults or cls()
            arguments[name] = _assemble(group, {**settings(getattr(defaults, name)), **chosen})
    return cls(**arguments)


def build(cls: type[Config], overrides: Mapping[str, Any]) -> Config:
    """cls(**overrides) with strings parsed by the field's annotation; unknown keys are an error.

    Keys of an option group (see :func:`option_groups`) replace that field of the group's default.
    """
    hints = _hints(cls)
    names = field_names(cls)
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise ConfigError(
            f"unknown option(s) {', '.join(unknown)} for {getattr(cls, 'name', cls.__name__)}; "
            f"valid options: {', '.join(names)}"
        )
    values = {key: _coerce(key, value, hints[key]) for key, value in overrides.items()}
    return _assemble(cls, values)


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
    """The settings whose values differ from the class defaults (for stable labels), by flat key."""
    defaults = settings(type(config)())
    return {key: value for key, value in settings(config).items() if value != defaults[key]}


def as_text(value: Any) -> str:
    """A setting as it would be written in ``--set key=value`` (tuples comma-joined)."""
    if isinstance(value, tuple | list):
        return ",".join(as_text(v) for v in value)
    return str(value)
