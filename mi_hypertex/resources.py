"""The scenes and meshes shipped with the package, found by name.

In the wheel they are package data (``mi_hypertex/scenes/``, copied there by the build:
see ``setup.py``); in a source checkout (an editable install, or PYTHONPATH) they are the
repository's ``scenes/``.  :func:`find_scene` resolves what a user types: a path that
exists wins, else a bundled scene by name, with or without ``.xml``
(``mi-hypertex render fur_ball`` works from any directory).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["scenes_dir", "bundled_scenes", "find_scene"]

_PACKAGE = Path(__file__).resolve().parent


def scenes_dir() -> Path:
    """The folder of the shipped scenes (``meshes/`` inside it)."""
    bundled = _PACKAGE / "scenes"
    if bundled.is_dir():
        return bundled
    return _PACKAGE.parent / "scenes"


def bundled_scenes(suffix: str = ".xml") -> list[str]:
    """Names (without the suffix) of the shipped scenes."""
    folder = scenes_dir()
    if not folder.is_dir():
        return []
    return sorted(p.name[: -len(suffix)] for p in folder.iterdir()
                  if p.name.endswith(suffix) and p.is_file())


def find_scene(name: str | os.PathLike, suffix: str = ".xml") -> Path:
    """The file ``name`` names: a path that exists, else the bundled scene ``name``
    (``name + suffix`` tried too).  Raises FileNotFoundError listing the bundled ones."""
    p = Path(name)
    if p.exists():
        return p
    if p.parent == Path(".") or str(p.parent) in ("", "scenes"):
        folder = scenes_dir()
        for candidate in (folder / p.name, folder / (p.name + suffix)):
            if candidate.is_file():
                return candidate
    shipped = ", ".join(bundled_scenes(suffix)) or "none"
    raise FileNotFoundError(f"scene '{name}' not found (no such file, and not one of the "
                            f"bundled scenes: {shipped})")
