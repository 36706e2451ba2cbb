"""What every sub-command shares: the program name, :class:`CLIError` and the argument
types (``-D name=value``, ``WxH``, positive integers).  Sub-commands import this module,
never :mod:`mi_hypertex.cli`."""

from __future__ import annotations

import argparse
import re

__all__ = ["PROG", "CLIError", "define", "resolution", "positive", "add_define"]

PROG = "mi-hypertex"


class CLIError(Exception):
    """A user error found by the CLI itself."""


def define(text: str) -> tuple[str, str]:
    """``name=value`` of a ``-D`` option."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise argparse.ArgumentTypeError(
            f"bad -D '{text}': expected name=value, e.g. -D alpha=0.5")
    return name, value


def resolution(text: str) -> tuple[int, int]:
    """(W, H) of ``WxH``."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m[1]) < 1 or int(m[2]) < 1:
        raise argparse.ArgumentTypeError(f"bad resolution '{text}': expected WxH, e.g. 64x48")
    return int(m[1]), int(m[2])


#: Largest count an option takes (sample counts, passes, frames: a 32-bit lane index).
MAX_COUNT = 2 ** 31 - 1


def positive(text: str) -> int:
    """A positive integer (at most :data:`MAX_COUNT`)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1 or value > MAX_COUNT:
        raise argparse.ArgumentTypeError(f"expected a positive integer <= {MAX_COUNT}, "
                                         f"got '{text}'")
    return value


def add_define(parser) -> None:
    """The ``-D name=value`` option every sub-command that loads a scene takes."""
    parser.add_argument("-D", dest="define", action="append", default=[], type=define,
                        metavar="name=value", help="set the scene's <default name=...> value")
