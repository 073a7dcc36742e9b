"""Checked JSON values: each function takes one value of a parsed document and its key (its path in the
document, for the message) and returns it, or raises ``TypeError``/``ValueError``/``KeyError`` naming
the key. The file formats' readers turn these into one :class:`~tiltcal.base.errors.InputError` line
(:func:`tiltcal.base.files.read_json_document`)."""

from __future__ import annotations

import math
import reprlib

import numpy as np

from tiltcal.base.errors import shorten
from tiltcal.model.points import MAX_LABEL_CHARS

__all__ = [
    "shown",
    "member",
    "json_object",
    "json_list",
    "text",
    "flag",
    "label",
    "count",
    "number",
    "finite_number",
    "numbers",
    "nonnegative",
    "within",
    "pair",
]

_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = 40


def shown(x) -> str:
    """A JSON value for a message: its ``repr``, cut short (a huge number, a deep or long list)."""
    return shorten(_REPR.repr(x), 60)


def member(doc: dict, name: str, where: str = ""):
    """``doc[name]``; a missing key is a ``KeyError`` naming its whole path."""
    try:
        return doc[name]
    except KeyError:
        raise KeyError(f"{where}.{name}" if where else name) from None


def json_object(x, key: str) -> dict:
    if not isinstance(x, dict):
        raise TypeError(f"{key} is not an object")
    return x


def json_list(x, key: str) -> list:
    if not isinstance(x, list):
        raise TypeError(f"{key} is not a list")
    return x


def text(x, key: str) -> str:
    if not isinstance(x, str):
        raise TypeError(f"{key}: {shown(x)} is not a string")
    return x


def flag(x, key: str) -> bool:
    if not isinstance(x, bool):
        raise TypeError(f"{key}: {shown(x)} is not true or false")
    return x


def label(x, key: str) -> str:
    """A view label: a string (or a whole number) of at most ``MAX_LABEL_CHARS`` characters."""
    if isinstance(x, bool) or not isinstance(x, str | int):
        raise TypeError(f"{key}: {shown(x)} is not a label")
    s = str(x)
    if len(s) > MAX_LABEL_CHARS:
        raise ValueError(f"{key}: a label of {len(s)} characters, at most {MAX_LABEL_CHARS}")
    return s


def count(x, key: str) -> int:
    """A non-negative whole JSON number."""
    if isinstance(x, bool) or not isinstance(x, int | float) or not (0 <= x < 2**31) or x != int(x):
        raise ValueError(f"{key}: {shown(x)} is not a count")
    return int(x)


def number(x, key: str) -> float:
    """A JSON number, not infinite; ``null`` (or ``NaN``) is NaN; anything else is a ``TypeError``."""
    if x is None:
        return math.nan
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise TypeError(f"{key}: {shown(x)} is not a number")
    v = float(x) if isinstance(x, float) or abs(x) < 1e300 else math.inf
    if math.isinf(v):
        raise ValueError(f"{key}: {shown(x)} is not a finite number")
    return v


def numbers(values, n: int, key: str) -> list[float]:
    if not isinstance(values, list | tuple) or len(values) != n:
        raise ValueError(f"{key}: expected {n} numbers, got {shown(values)}")
    return [number(x, key) for x in values]


def nonnegative(x, key: str) -> float:
    """A number >= 0, or ``null`` (NaN)."""
    v = number(x, key)
    if v < 0:
        raise ValueError(f"{key}: {v!r} is negative")
    return v


def within(values, bound: float, key: str) -> None:
    """Every value known (not ``null``) and of magnitude below ``bound``."""
    if not all(abs(v) < bound for v in values):
        raise ValueError(f"{key}: expected known values within +-{bound:g}, got {shown(list(values))}")


def pair(values, kind, key: str) -> tuple:
    a, b = numbers(values, 2, key)
    if kind is int:
        if not (np.isfinite([a, b]).all() and abs(a) < 2**31 and abs(b) < 2**31) or a != int(a) or b != int(b):
            raise ValueError(f"{key}: expected two whole numbers, got {shown(values)}")
        return int(a), int(b)
    return a, b


def finite_number(x, key: str) -> float:
    """A finite JSON number (not a boolean, not ``null``)."""
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        raise ValueError(f"{key}: expected a finite number, got {shorten(x)!r}")
    return float(x)
