"""Typed YAML loading with errors that name the file and the key.

Every configuration in this package (the paper's parameters, the scenarios, the marker
layout) is a dataclass read with pydrake's ``yaml_load_typed``. pydrake's own messages do
not always say where the problem is (a wrong type inside a nested mapping names no key), so
the raw document is first checked against the dataclass schema here, and the error names
the file and the dotted key (a field with ``metadata={'choices': ...}`` is checked
against them too), e.g. ``diagrams/x.yaml: key 'camera.rate_hz': expected a
number, got 'fast'``.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

from pydrake.common.yaml import yaml_dump, yaml_load, yaml_load_typed

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file is missing or does not match its schema."""


def load_typed(schema: type[T], filename: str | Path, defaults: T | None = None,
               overrides: Sequence[str] = ()) -> T:
    """Loads ``filename`` into the dataclass ``schema`` or raises ConfigError.

    With ``defaults``, keys the file leaves out keep the defaults' values (nested too).
    ``overrides``: ``"dotted.key=value"`` strings (the value in YAML, e.g.
    ``detector.method=markers``, ``robot.arm_q=[0, -1.5, 1.4, 0, 1.3, 0]``), applied to the
    file's document before it is checked, so that a bad override is named like a bad key.
    A schema with a ``validate(source)`` method has it called on the result (the checks the
    types cannot express: lengths, ranges), ``source`` being the file's name (and the
    overrides)."""
    path = Path(filename)
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    try:
        raw = yaml_load(filename=str(path))
    except Exception as exc:  # the YAML parser's own error types vary
        message = " ".join(str(exc).split())  # one line: the parser's spans several
        raise ConfigError(f"{path}: not valid YAML ({message})") from exc
    if raw is None:
        raw = {}
    source = str(path)
    if overrides:
        source = f"{path} with --set {' '.join(overrides)}"
        for override in overrides:
            _apply_override(raw, override, source)
    problem = _check(schema, raw, "")
    if problem:
        raise ConfigError(f"{source}: {problem}")
    try:
        if defaults is None:
            result = yaml_load_typed(schema=schema, data=yaml_dump(raw))
        else:
            result = yaml_load_typed(schema=schema, data=yaml_dump(raw), defaults=defaults)
    except (RuntimeError, TypeError, ValueError) as exc:  # pragma: no cover - caught above
        raise ConfigError(f"{source}: {exc}") from exc
    validate = getattr(result, "validate", None)
    if callable(validate):
        validate(source)
    return result


def _apply_override(raw: dict, override: str, source: str) -> None:
    """Sets ``raw[a][b]... = value`` for ``override`` = ``"a.b...=value"`` (value in YAML)."""
    key, sep, text = override.partition("=")
    names = key.strip().split(".")
    if not sep or not all(names):
        raise ConfigError(f"{source}: override {override!r}: expected key=value, e.g. "
                          "detector.method=markers")
    try:
        value = yaml_load(data=f"value: {text.strip()}")["value"]
    except Exception as exc:  # the YAML parser's own error types vary
        raise ConfigError(f"{source}: override {override!r}: value is not YAML ({exc})"
                          ) from exc
    node = raw
    for i, name in enumerate(names[:-1]):
        child = node.setdefault(name, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{source}: override {override!r}: key "
                              f"'{'.'.join(names[:i + 1])}' is not a mapping")
        node = child
    node[names[-1]] = value


def _check(tp: Any, value: Any, key: str) -> str | None:
    """Returns a message naming ``key`` if ``value`` does not fit type ``tp``."""
    where = f"key '{key}'" if key else "document"
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            return f"{where}: expected a mapping, got {value!r}"
        hints = typing.get_type_hints(tp)
        fields = {f.name: f for f in dataclasses.fields(tp)}
        names = set(fields)
        for name in value:
            if name not in names:
                return f"unknown key '{_join(key, name)}' (known: {', '.join(sorted(names))})"
        for name, sub in value.items():
            problem = _check(hints[name], sub, _join(key, name))
            if problem:
                return problem
            choices = fields[name].metadata.get("choices")
            if choices is not None and sub not in choices:
                return f"key '{_join(key, name)}': expected one of {list(choices)}, got {sub!r}"
        return None
    if origin is dict:  # {name: value}; the names are strings, each value checked as its key
        _, item = typing.get_args(tp)
        if not isinstance(value, dict):
            return f"{where}: expected a mapping, got {value!r}"
        for name, sub in value.items():
            if not isinstance(name, str):
                return f"{where}: expected string keys, got {name!r}"
            problem = _check(item, sub, _join(key, name))
            if problem:
                return problem
        return None
    if origin is list:
        (item,) = typing.get_args(tp)
        if not isinstance(value, list):
            return f"{where}: expected a list, got {value!r}"
        for i, sub in enumerate(value):
            problem = _check(item, sub, f"{key}[{i}]")
            if problem:
                return problem
        return None
    if tp is float:
        if isinstance(value, bool) or not _is_number(value):
            return f"{where}: expected a number, got {value!r}"
        return None
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            return f"{where}: expected an integer, got {value!r}"
        return None
    if tp is bool:
        if not isinstance(value, bool):
            return f"{where}: expected true or false, got {value!r}"
        return None
    if tp is str:
        if not isinstance(value, str):
            return f"{where}: expected a string, got {value!r}"
        return None
    return None


def _is_number(value: Any) -> bool:
    if isinstance(value, int | float):
        return True
    try:  # YAML 1.1 reads "1.0e3" (no sign) as a string; Drake's typed reader accepts it.
        float(value)
    except (TypeError, ValueError):
        return False
    return isinstance(value, str)


def _join(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name
