"""Atomic outputs: a file is either the complete new one or the old one, never a torn mix.

Every command that writes a file (render, bake, fit reports, FITTED.xml, animation frames)
writes it through this module, the helper's one home::

    from mi_hypertex.atomic import atomic_output, atomic_outputs, check_output_path

    check_output_path("out.exr")               # before the work starts: a clear error now
    with atomic_output("out.exr") as tmp:     # tmp: same folder, same suffix
        bitmap.write(str(tmp))                 # os.replace(tmp, "out.exr") on success

    with atomic_outputs("out.exr", "out.png") as (tmp_exr, tmp_png):
        ...                                    # both renamed only if both were written

On an exception inside the block the temporary files are removed and the destination is
left untouched (the old file survives a full disk or a directory in the way).  The
temporary name keeps the destination's suffix (``.name.<random>.tmp.exr``) so writers
that pick the format from the extension (mi.Bitmap, imageio) still work, and it lives in
the destination's folder so ``os.replace`` is a rename on one file system (atomic on POSIX).

A group (``atomic_outputs``) is renamed in the order given once every member was written;
a crash between two renames can leave the first new and the second old, so put the file
that marks completion (e.g. the EXR a resume looks for) last.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path

__all__ = ["atomic_output", "atomic_outputs", "check_output_path", "write_text", "OutputPathError"]


class OutputPathError(OSError):
    """An output path that cannot be written (its folder is missing, it is a folder, ...)."""


def check_output_path(path, *, make_parents: bool = False) -> Path:
    """Raise :class:`OutputPathError` now if ``path`` cannot be written later.

    Checks that the destination is not a directory, that its folder exists (created when
    ``make_parents``) and is writable, and that an existing file there may be replaced.
    Call it before a long render or fit so a bad ``-o`` fails in a second, not after an hour.
    """
    p = Path(path)
    if str(path) == "" or p.name in ("", ".", ".."):
        raise OutputPathError(f"output path {str(path)!r} names no file")
    if p.is_dir():
        raise OutputPathError(f"output path {str(p)!r} is a directory")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        if make_parents:
            try:
                parent.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise OutputPathError(f"cannot create the folder of {str(p)!r}: {e}") from e
        else:
            raise OutputPathError(f"the folder of output path {str(p)!r} does not exist")
    if not parent.is_dir():
        raise OutputPathError(f"the folder of output path {str(p)!r} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputPathError(f"the folder of output path {str(p)!r} is not writable")
    # A probe file proves more than os.access (read-only mounts, odd ACLs).
    probe = parent / f".{p.name}.{secrets.token_hex(4)}.probe"
    try:
        with open(probe, "wb"):
            pass
    except OSError as e:
        raise OutputPathError(f"cannot write into the folder of {str(p)!r}: {e}") from e
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()
    return p


def _temp_name(dest: Path) -> Path:
    suffix = "".join(dest.suffixes[-1:])
    stem = dest.name[: len(dest.name) - len(suffix)] if suffix else dest.name
    return dest.with_name(f".{stem}.{secrets.token_hex(4)}.tmp{suffix}")


@contextlib.contextmanager
def atomic_outputs(*paths):
    """Yield temporary paths (a tuple), one per destination; rename all on success."""
    dests = [Path(p) for p in paths]
    for d in dests:
        if d.is_dir():
            raise OutputPathError(f"output path {str(d)!r} is a directory")
    temps = [_temp_name(d) for d in dests]
    try:
        yield tuple(temps)
        for t, d in zip(temps, dests):
            if not t.exists():
                raise OutputPathError(f"nothing was written for {str(d)!r}")
        for t, d in zip(temps, dests):
            os.replace(t, d)
    finally:
        for t in temps:
            with contextlib.suppress(OSError):
                t.unlink()


@contextlib.contextmanager
def atomic_output(path):
    """Yield one temporary path beside ``path``; ``os.replace`` it onto ``path`` on success."""
    with atomic_outputs(path) as (tmp,):
        yield tmp


def write_text(path, text: str, encoding: str = "utf-8") -> None:
    """Write a whole text file atomically (reports, XML, JSON)."""
    with atomic_output(path) as tmp:
        with open(tmp, "w", encoding=encoding) as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
