"""Argument checks shared by the environments.

Every error names the parameter, the value it got and what is allowed, so a
typo in an experiment configuration fails at once with a readable message.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from numbers import Real


def positive(name: str, value: object) -> float:
    """Return ``value`` as a float if it is a finite real number > 0."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    if value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def positive_or_none(name: str, value: object) -> float | None:
    """Like :func:`positive`, but ``None`` (no limit) is allowed too."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, Real) or math.isnan(value):
        raise ValueError(f"{name} must be None (no limit) or a number > 0, got {value!r}")
    if value <= 0:
        raise ValueError(f"{name} must be None (no limit) or a number > 0, got {value!r}")
    return float(value)


def positive_int(name: str, value: object) -> int:
    """Return ``value`` if it is an integer >= 1."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return value


def no_unknown(env_name: str, unknown: dict, allowed: Iterable[str]) -> None:
    """Raise if keyword arguments outside ``allowed`` were passed."""
    if unknown:
        names = ", ".join(sorted(unknown))
        raise ValueError(
            f"{env_name} got unknown keyword argument(s) {names}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )
