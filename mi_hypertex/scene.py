"""Loading scenes: Mitsuba's loaders with readable errors and a clipping check.

:func:`load_file` and :func:`load_dict` wrap ``mi.load_file``/``mi.load_dict``; a failure
becomes a :class:`SceneError` whose message is one readable paragraph (no C++ source
locations, and a Python plugin's traceback reduced to its last line, e.g.
``ValueError: hypertexture: 'alpha' must be in [0, 1]``), so the CLI can print it as is.
The original exception stays reachable as ``__cause__``.  :func:`load_scene` adds what
rendering needs: the film size through ``resx``/``resy`` and the first sensor.

:func:`check_scene` warns (:class:`ClippedMediumWarning`) when a shape is smaller than
the tight bounds of its interior medium: Mitsuba only tracks a medium inside the shape
that holds it, so such a medium would be clipped.  It relies on media that expose a
Python method ``bbox() -> mi.ScalarBoundingBox3f`` (our ``hypertexture`` does; Mitsuba's
own media do not and are skipped).  ``shape.interior_medium()`` returns the very Python
object that the plugin constructor built, so its Python methods and attributes are
available there (checked with Mitsuba 3.9.1, for XML and dict scenes, inline or
``<ref>``-ed media).
"""

from __future__ import annotations

import os
import re
import warnings
from typing import Any, Mapping

import mitsuba as mi

__all__ = ["SceneError", "ClippedMediumWarning", "load_file", "load_dict", "load_scene",
           "check_scene", "clean_message"]

#: Keyword names of ``mi.load_file`` itself: they cannot be scene defaults.
_RESERVED = frozenset({"path", "update_scene", "parallel", "optimize"})

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_CPP_LOCATION = re.compile(r"\[[\w.-]+\.(?:cpp|h|inl):\d+\]\s*")
_TRACEBACK = "Traceback (most recent call last):"


class SceneError(Exception):
    """A scene could not be loaded (or checked); the message is meant for users."""


class ClippedMediumWarning(UserWarning):
    """A shape is smaller than the bounds of its interior medium."""


def clean_message(message: str) -> str:
    """Make a Mitsuba error message readable: drop ``[parser.cpp:123]`` markers and
    reduce an embedded Python traceback to its final ``ExceptionType: message``."""
    message = _CPP_LOCATION.sub("", str(message))
    while _TRACEBACK in message:
        head, _, tail = message.partition(_TRACEBACK)
        lines = tail.splitlines()
        # Frames are indented ("  File ...", "    code"); the exception line is not.
        for i, line in enumerate(lines):
            if line.strip() and not line[:1].isspace():
                tail = "\n".join(lines[i:])
                break
        else:
            tail = ""
        message = head + tail
    return message.strip()


def _defaults(defaults: Mapping[str, Any] | None, kw: dict[str, Any]) -> dict[str, Any]:
    out = dict(kw)
    for name, value in (defaults or {}).items():
        if not isinstance(name, str) or not _NAME.match(name):
            raise SceneError(f"invalid scene parameter name {name!r}: expected a name "
                             "such as 'spp' or 'alpha' (letters, digits, '_')")
        if name in _RESERVED:
            raise SceneError(f"scene parameter name '{name}' is reserved by Mitsuba's "
                             "loader; rename the <default> in the scene")
        if name in out:
            raise SceneError(f"scene parameter '{name}' given twice")
        out[name] = value if isinstance(value, (bool, int, float)) else str(value)
    return out


def load_file(path: str | os.PathLike, defaults: Mapping[str, str] | None = None,
              check: bool = True, **kw: Any) -> "mi.Scene":
    """Load a Mitsuba XML scene, filling its ``<default name="x" .../>`` values (``$x``)
    from ``defaults`` (the CLI's ``-D x=value``); further keywords go to ``mi.load_file``
    (e.g. ``parallel=False``, or more defaults).  A name the scene does not declare is
    an error (Mitsuba's behaviour).  Runs :func:`check_scene` unless ``check=False``.

    Raises :class:`SceneError` for a missing file or any loading error.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        what = "is a directory, not a scene file" if os.path.isdir(path) else "not found"
        raise SceneError(f"scene file '{path}' {what}")
    kwargs = _defaults(defaults, kw)
    if "optimize" not in kwargs and _has_python_meshes(path):
        # Mitsuba's parser merges meshes that share a BSDF into one plain Mesh, which
        # would drop our surfaces' fields and traversed parameters.
        kwargs["optimize"] = False
    try:
        scene = mi.load_file(path, **kwargs)
    except (RuntimeError, ValueError, TypeError) as e:
        message = clean_message(e)
        if "unused parameters" in message:
            message += ("\n(a default can only be set when the scene declares it with "
                        "<default name=\"...\" value=\"...\"/>)")
        raise SceneError(f"cannot load '{path}': {message}") from e
    if check:
        check_scene(scene)
    return scene


def load_scene(scene_path: str | os.PathLike, defaults: Mapping[str, str] | None = None,
               res: tuple[int, int] | None = None):
    """Load ``scene_path`` with its ``$name`` defaults filled, ``res`` = (W, H) setting
    ``resx``/``resy`` (the CLI's ``--res``); returns (scene, first sensor, film size
    (W, H)).  Raises :class:`SceneError` (also for a scene without a sensor, or whose
    film does not follow ``resx``/``resy``)."""
    defaults = dict(defaults or {})
    if res is not None:
        for name in ("resx", "resy"):
            if name in defaults:
                raise SceneError(f"give either --res or -D {name}=..., not both")
        defaults["resx"], defaults["resy"] = str(res[0]), str(res[1])
    try:
        scene = load_file(scene_path, defaults)
    except SceneError as e:
        if res is not None and "unused parameters" in str(e) and \
                re.search(r"\$res[xy]=", str(e)):
            raise SceneError(
                f"--res needs the scene to declare <default name=\"resx\" value=\"...\"/> "
                f"and <default name=\"resy\" value=\"...\"/> and to use $resx/$resy as its "
                f"film's width/height; '{scene_path}' does not") from e
        raise
    if not scene.sensors():
        raise SceneError(f"scene '{scene_path}' has no sensor")
    sensor = scene.sensors()[0]
    size = tuple(int(v) for v in sensor.film().size())
    if res is not None and size != tuple(res):
        raise SceneError(f"--res {res[0]}x{res[1]}: the scene declares resx/resy but its "
                         f"film is {size[0]}x{size[1]}; use $resx/$resy as the film's "
                         "width/height")
    return scene, sensor, size


def _has_python_meshes(path: str) -> bool:
    """Whether the XML file declares one of our Mesh plugins (``hypertexture_surface``)."""
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return "hypertexture_surface" in f.read()
    except OSError:
        return False


def load_dict(d: Mapping[str, Any], check: bool = True, **kw: Any) -> Any:
    """``mi.load_dict`` with readable errors (:class:`SceneError`); a scene is checked
    with :func:`check_scene` unless ``check=False``."""
    try:
        obj = mi.load_dict(dict(d), **kw)
    except (RuntimeError, ValueError, TypeError) as e:
        raise SceneError(f"cannot load the scene dictionary: {clean_message(e)}") from e
    if check and isinstance(obj, mi.Scene):
        check_scene(obj)
    return obj


def _box(b) -> tuple[tuple[float, ...], tuple[float, ...]]:
    return (tuple(float(b.min[i]) for i in range(3)),
            tuple(float(b.max[i]) for i in range(3)))


def _fmt(box) -> str:
    lo, hi = box
    f = lambda v: "(" + ", ".join(f"{x:.4g}" for x in v) + ")"  # noqa: E731
    return f"[{f(lo)} .. {f(hi)}]"


def _contains(outer, inner, rtol: float = 1e-4) -> bool:
    (olo, ohi), (ilo, ihi) = outer, inner
    scale = max(1.0, *(abs(x) for x in olo + ohi + ilo + ihi))
    tol = rtol * scale
    return all(o <= i + tol for o, i in zip(olo, ilo)) and \
        all(o >= i - tol for o, i in zip(ohi, ihi))


def _label(obj, index: int, kind: str) -> str:
    ident = obj.id() if hasattr(obj, "id") else ""
    return f"'{ident}'" if ident else f"#{index} ({kind} without id)"


def check_scene(scene: "mi.Scene") -> list[str]:
    """Warn about every shape whose bounding box does not contain the tight bounds
    (``medium.bbox()``) of its interior medium: that medium would be clipped.

    Returns the warning messages (empty when all is well).
    """
    messages = []
    for index, shape in enumerate(scene.shapes()):
        medium = shape.interior_medium()
        bbox = getattr(medium, "bbox", None) if medium is not None else None
        if not callable(bbox):
            continue
        try:
            mbox = bbox()
        except Exception as e:  # a broken bbox() is the plugin's bug: say so
            raise SceneError(f"medium {_label(medium, index, 'medium')}: bbox() "
                             f"failed: {clean_message(e)}") from e
        if hasattr(mbox, "valid") and not mbox.valid():
            continue
        sbox, mbox = _box(shape.bbox()), _box(mbox)
        if not _contains(sbox, mbox):
            msg = (f"mi_hypertex: shape {_label(shape, index, type(shape).__name__)} is "
                   f"smaller than the bounds of its interior medium "
                   f"{_label(medium, index, 'medium')}: the medium would be clipped "
                   f"(shape bbox {_fmt(sbox)}, medium bbox {_fmt(mbox)}). Enlarge the "
                   "container shape, or shrink the medium (boundary, alpha).")
            messages.append(msg)
            warnings.warn(msg, ClippedMediumWarning, stacklevel=2)
    return messages
