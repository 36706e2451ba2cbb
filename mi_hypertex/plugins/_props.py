"""Reading and validating plugin properties: one message format for every plugin,
"<plugin>: '<parameter>' must be …, got …"."""

from __future__ import annotations

import numpy as np


def _get(props, key, default):
    return props.get(key, default) if key in props else default


def number(props, owner: str, key: str, default: float) -> float:
    """A real number (bool rejected); range checks are the caller's."""
    value = _get(props, key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{owner}: '{key}' must be a number, got {value!r}")
    return float(value)


def positive(props, owner: str, key: str, default: float, what: str = "number") -> float:
    """A positive finite number."""
    value = _get(props, key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not (value > 0 and np.isfinite(value)):
        raise ValueError(f"{owner}: '{key}' must be a positive finite {what}, got {value!r}")
    return float(value)


def integer(props, owner: str, key: str, default: int, lo: int, hi: int) -> int:
    """An integer in [lo, hi]."""
    value = _get(props, key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value \
            or not lo <= value <= hi:
        raise ValueError(f"{owner}: '{key}' must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


def boolean(props, owner: str, key: str, default: bool) -> bool:
    value = _get(props, key, default)
    if not isinstance(value, bool):
        raise ValueError(f"{owner}: '{key}' must be a boolean, got {value!r}")
    return value


def choice(props, owner: str, key: str, default: str, allowed) -> str:
    """One of ``allowed``."""
    value = _get(props, key, default)
    if value not in allowed:
        raise ValueError(f"{owner}: '{key}' must be one of {', '.join(allowed)}, "
                         f"got {value!r}")
    return value
