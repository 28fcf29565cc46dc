"""Configuration as data: frozen dataclasses whose fields check themselves.

Every component keeps its settings in a small frozen dataclass next to the
code that reads it (``TRPOSettings`` in :mod:`surprise_lib.learning.trpo`,
``DynamicsSettings`` in :mod:`surprise_lib.learning.dynamics`, ...). Each field is
written once, with its default, its check and its doc line::

    max_kl: float = setting(0.01, checks.positive)
    \"\"\"trust-region radius on the mean KL; the authors' 0.01 (typical 0.001-0.05)\"\"\"

The doc line is the attribute docstring under the field: the command line
(generated with tyro) shows it as the flag's help. On construction every field's value is checked
against its type annotation (a boolean refuses ``-1``, an integer refuses
``2.5``, a tuple of widths refuses a string; lists become tuples) and then by
its check. Settings round-trip through JSON: ``type(s).from_dict(s.to_dict())
== s``, and an unknown or ill-typed key is an error that names it.
Dotted names (``"teacher.trpo.max_kl"``) address one setting in the nested
data: :func:`flatten` and :func:`nest` turn one form into the other, and
:func:`changed` lists what one configuration changes against another.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, Literal, TypeVar, Union

from surprise_lib.core import checks

__all__ = ["Settings", "changed", "flatten", "nest", "setting"]

S = TypeVar("S", bound="Settings")


def setting(default: Any = dataclasses.MISSING, check: Callable | None = None, **kwargs) -> Any:
    """A dataclass field with a default and a check ``check(name, value) -> value``.

    A default that is itself a :class:`Settings` class is used as a
    ``default_factory`` (nested settings).
    """
    metadata = {"check": check} if check is not None else {}
    if isinstance(default, type) and issubclass(default, Settings):
        return dataclasses.field(default_factory=default, metadata=metadata, **kwargs)
    return dataclasses.field(default=default, metadata=metadata, **kwargs)


@dataclasses.dataclass(frozen=True)
class Settings:
    """Base class of all settings dataclasses (subclasses are frozen dataclasses)."""

    def __post_init__(self) -> None:
        hints = _hints(type(self))
        # Types first (so derivations read well-typed values), then derived
        # fields, then each field's check on the final values.
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _conform(f.name, hints[f.name], getattr(self, f.name)))
        self._derive()
        for f in dataclasses.fields(self):
            value = _conform(f.name, hints[f.name], getattr(self, f.name))
            check = f.metadata.get("check")
            if check is not None and value is not None:
                value = check(f.name, value)
            object.__setattr__(self, f.name, value)
        self._check()

    def _derive(self) -> None:
        """Hook: fill derived fields (those left at ``None``) before the checks."""

    def _check(self) -> None:
        """Hook: checks that involve more than one field, after the field checks."""

    def _set(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data: nested settings become dicts, tuples lists."""
        return json.loads(self.to_json())

    def to_json(self, **kwargs) -> str:
        return json.dumps(_plain(self), **kwargs)

    @classmethod
    def from_dict(cls: type[S], data: Mapping[str, Any]) -> S:
        """Rebuild from :meth:`to_dict`'s output; unknown keys are an error."""
        if not isinstance(data, Mapping):
            raise ValueError(f"{cls.__name__} expects a mapping of its fields, got {data!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(
                f"unknown {cls.__name__} field(s) {', '.join(map(repr, unknown))}; "
                f"allowed: {', '.join(sorted(names))}"
            )
        return cls(**data)

    @classmethod
    def from_json(cls: type[S], text: str) -> S:
        return cls.from_dict(json.loads(text))


def _plain(value: Any) -> Any:
    if isinstance(value, Settings):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _describe(tp: Any) -> str:
    if tp is type(None):
        return "None"
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def _conform(name: str, tp: Any, value: Any) -> Any:
    """``value`` checked against the annotation ``tp`` (and normalised)."""
    origin = typing.get_origin(tp)
    bad = ValueError(f"{name} must be {_describe(tp)}, got {value!r}")
    if origin in (Union, types.UnionType):
        return _conform_union(name, tp, value, bad)
    if origin is Literal:
        if value in typing.get_args(tp) and not isinstance(value, bool):
            return value
        choices = ", ".join(map(str, typing.get_args(tp)))
        raise ValueError(f"{name} must be one of {choices}; got {value!r}")
    if origin is tuple:
        return _conform_tuple(name, tp, value, bad)
    if origin in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise bad
        key_tp, value_tp = typing.get_args(tp)
        return {
            _conform(f"{name} key", key_tp, k): _conform(f"{name}[{k!r}]", value_tp, v)
            for k, v in value.items()
        }
    if isinstance(tp, type) and issubclass(tp, Settings):
        return _conform_settings(name, tp, value, bad)
    return _conform_scalar(name, tp, value, bad)


def _conform_union(name: str, tp: Any, value: Any, bad: ValueError) -> Any:
    args = typing.get_args(tp)
    if value is None:
        if type(None) in args:
            return None
        raise bad
    options = [arg for arg in args if arg is not type(None)]
    if len(options) == 1:  # ``T | None``: T's own message says more
        return _conform(name, options[0], value)
    for arg in options:
        try:
            return _conform(name, arg, value)
        except ValueError:
            pass
    raise bad


def _conform_tuple(name: str, tp: Any, value: Any, bad: ValueError) -> tuple:
    args = typing.get_args(tp)
    if isinstance(value, str | bytes) or not isinstance(value, tuple | list):
        raise bad
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_conform(f"{name}[{i}]", args[0], v) for i, v in enumerate(value))
    if len(value) != len(args):
        raise bad
    pairs = enumerate(zip(args, value, strict=True))
    return tuple(_conform(f"{name}[{i}]", a, v) for i, (a, v) in pairs)


def _conform_settings(name: str, tp: type, value: Any, bad: ValueError) -> Any:
    if isinstance(value, tp):
        return value
    if isinstance(value, Mapping):
        try:
            return tp.from_dict(value)
        except ValueError as err:
            raise ValueError(f"{name}: {err}") from None
    raise bad


def _conform_scalar(name: str, tp: Any, value: Any, bad: ValueError) -> Any:
    if tp is Any:
        return value
    if tp is bool and isinstance(value, bool):
        return value
    if tp is int and checks.is_integer(value):
        return int(value)
    if tp is float:
        finite = isinstance(value, float) and math.isfinite(value)
        if checks.is_integer(value) or finite:
            return float(value)
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if tp is str and isinstance(value, str):
        return value
    if tp in (bool, int, str):
        raise bad
    raise TypeError(f"{name}: unsupported settings type {tp!r}")


def _is_value_table(key: str) -> bool:
    """Environment keyword tables are values (one setting), not nested settings."""
    return key.endswith("kwargs")


def flatten(nested: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested settings data as dotted keys, the inverse of :func:`nest`:
    ``{"teacher": {"trpo": {"max_kl": 0.02}}}`` becomes
    ``{"teacher.trpo.max_kl": 0.02}`` (environment keyword tables stay whole)."""
    out: dict[str, Any] = {}
    for key, value in nested.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and not _is_value_table(key):
            out.update(flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


def nest(changes: Mapping[str, Any]) -> dict[str, Any]:
    """Dotted keys as nested dicts: ``{"teacher.trpo.max_kl": 0.02}`` becomes
    ``{"teacher": {"trpo": {"max_kl": 0.02}}}``, ready for ``from_dict``, which
    fills every field not named with its default (derived fields included)."""
    out: dict[str, Any] = {}
    for key, value in changes.items():
        *heads, last = key.split(".")
        level = out
        for head in heads:
            level = level.setdefault(head, {})
            if not isinstance(level, dict):
                raise ValueError(f"setting {key!r} reaches inside {head!r}, which is a value")
        if isinstance(level.get(last), dict) and not isinstance(value, Mapping):
            raise ValueError(f"setting {key!r} replaces a group of settings by a value")
        level[last] = value
    return out


def changed(base: Settings, other: Settings) -> dict[str, Any]:
    """The settings of ``other`` that differ from ``base``'s, by dotted name."""
    before = flatten(base.to_dict())
    return {k: v for k, v in flatten(other.to_dict()).items() if before.get(k, ...) != v}
