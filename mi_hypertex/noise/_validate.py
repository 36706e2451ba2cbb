"""Checks and conversions of the noise's parameters: every error names the parameter and
the allowed values, e.g. ``noise: 'octaves' must be an integer in [1, 16], got 0``."""

from __future__ import annotations

import math
import numbers

import numpy as np

#: Prefix of every message (the plugin's name).
PREFIX = "noise"


def check_choice(name: str, value, allowed) -> str:
    """``value`` if it is one of ``allowed`` (strings), else a ValueError listing them."""
    if not isinstance(value, str) or value not in allowed:
        names = ", ".join(f"'{a}'" for a in allowed)
        raise ValueError(f"{PREFIX}: '{name}' must be one of {names}, got {value!r}")
    return value


def check_int(name: str, value, lo: int, hi: int) -> int:
    """An integer in [lo, hi] (an integral float such as 4.0 is accepted)."""
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if not ok and isinstance(value, numbers.Real) and not isinstance(value, bool):
        ok = math.isfinite(value) and float(value).is_integer()
    if not ok or not lo <= int(value) <= hi:
        raise ValueError(f"{PREFIX}: '{name}' must be an integer in [{lo}, {hi}], "
                         f"got {value!r}")
    return int(value)


def check_bool(name: str, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{PREFIX}: '{name}' must be a boolean, got {value!r}")
    return bool(value)


def as_floats(name: str, value, size: int) -> list[float]:
    """``value`` as ``size`` Python floats.

    Accepts a number (broadcast), a string of 1 or ``size`` numbers separated by commas
    or blanks ('2' or '1, 2, 3'), a sequence, or any Dr.Jit/NumPy array of 1 or ``size``
    entries (e.g. mi.ScalarVector3f, or an mi.Vector3f of width 1).
    """
    what = "a number" if size == 1 else f"a number or {size} numbers"
    try:
        if isinstance(value, bool):
            raise TypeError
        if isinstance(value, str):
            items = [float(v) for v in value.replace(",", " ").split()]
        else:
            items = [float(v) for v in np.asarray(value, dtype=np.float64).ravel()]
    except (TypeError, ValueError):
        raise ValueError(f"{PREFIX}: '{name}' must be {what}, got {value!r}") from None
    if len(items) == 1:
        items = items * size
    if len(items) != size:
        raise ValueError(f"{PREFIX}: '{name}' must be {what}, got {value!r}")
    return items


def check_range(name: str, values: list[float], lo: float, hi: float,
                lo_open: bool = False) -> list[float]:
    """Every entry finite and in [lo, hi] (or (lo, hi] with ``lo_open``)."""
    def inside(v):
        return math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
    if not all(inside(v) for v in values):
        interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        where = " on every axis" if len(values) > 1 else ""
        shown = values[0] if len(values) == 1 else tuple(values)
        raise ValueError(f"{PREFIX}: '{name}' must be in {interval}{where}, got {shown}")
    return values
