"""Argument checks shared by the whole library.

Each check takes the name of what it checks and the value, returns the value
in its normal form (a float for a real number, a tuple for a sequence of
widths) and raises ``ValueError`` naming the parameter, the value it got and
what is allowed, so a typo in a configuration fails at once with a readable
message.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from numbers import Integral, Real
from typing import Any


def is_integer(value: Any) -> bool:
    """An integer that is not a boolean (numpy integers count)."""
    return isinstance(value, Integral) and not isinstance(value, bool)


def is_real(value: Any) -> bool:
    """A finite real number that is not a boolean."""
    return isinstance(value, Real) and not isinstance(value, bool) and math.isfinite(value)


def integer(name: str, value: Any, minimum: int = 1) -> int:
    """``value`` as an int if it is an integer >= ``minimum``."""
    if not is_integer(value) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def non_negative_integer(name: str, value: Any) -> int:
    return integer(name, value, minimum=0)


def positive(name: str, value: Any) -> float:
    """``value`` as a float if it is a finite number > 0."""
    if not is_real(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def non_negative(name: str, value: Any) -> float:
    """``value`` as a float if it is a finite number >= 0 (e.g. a surprise weight)."""
    if not is_real(value) or value < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


def unit_interval(name: str, value: Any) -> float:
    """``value`` as a float if it lies in (0, 1] (discounts, shrink factors)."""
    if not is_real(value) or not 0 < value <= 1:
        raise ValueError(f"{name} must be a number in (0, 1], got {value!r}")
    return float(value)


def positive_or_none(name: str, value: Any) -> float | None:
    """Like :func:`positive`, but ``None`` (no limit) is allowed too; +inf is not."""
    if value is None:
        return None
    if not is_real(value) or value <= 0:
        raise ValueError(f"{name} must be None (no limit) or a finite number > 0, got {value!r}")
    return float(value)


def widths(name: str, value: Any) -> tuple[int, ...]:
    """Hidden-layer widths: a non-empty sequence of integers >= 1, as a tuple."""
    if isinstance(value, str | bytes) or not isinstance(value, Iterable):
        raise ValueError(f"{name} must be a non-empty tuple of integers >= 1, got {value!r}")
    out = tuple(value)
    if not out or not all(is_integer(v) and v >= 1 for v in out):
        raise ValueError(f"{name} must be a non-empty tuple of integers >= 1, got {value!r}")
    return tuple(int(v) for v in out)


def bounds(name: str, value: Any) -> tuple[float, float]:
    """A pair ``(low, high)`` of finite numbers with ``low < high``."""
    pair = tuple(value) if isinstance(value, tuple | list) else ()
    if len(pair) != 2 or not (is_real(pair[0]) and is_real(pair[1]) and pair[0] < pair[1]):
        raise ValueError(
            f"{name} must be two finite numbers (low, high) with low < high, got {value!r}"
        )
    return float(pair[0]), float(pair[1])


def one_of(name: str, value: Any, choices: Iterable[str]) -> str:
    """``value`` if it is one of ``choices``."""
    choices = tuple(choices)
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}; got {value!r}")
    return value


def no_unknown(owner: str, unknown: dict, allowed: Iterable[str]) -> None:
    """Raise if keyword arguments outside ``allowed`` were passed to ``owner``."""
    if unknown:
        names = ", ".join(sorted(unknown))
        raise ValueError(
            f"{owner} got unknown keyword argument(s) {names}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )
