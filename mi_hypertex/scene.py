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
    (e.g. ``parallel=True``, or more defaults).  Loads on one thread unless
    ``parallel=True``: the same scene then gets the same kernels in every process.  A
    name the scene does not declare is an error (Mitsuba's behaviour).  Runs :func:`check_scene` unless ``check=False``.

    ``path`` may also name a scene shipped with the package (``fur_ball`` or
    ``fur_ball.xml``, see :mod:`mi_hypertex.resources`); a file that exists wins.

    Raises :class:`SceneError` for a missing file or any loading error.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        raise SceneError(f"scene file '{path}' is a directory, not a scene file")
    if not os.path.isfile(path):
        from .resources import find_scene           # a bundled scene, by name
        try:
            path = os.fspath(find_scene(path))
        except FileNotFoundError as e:
            raise SceneError(f"scene file {e}") from None
    kwargs = _defaults(defaults, kw)
    # One loader thread: Mitsuba's parallel loader numbers the C++ objects (emitters,
    # BSDFs) in the order its threads finish, and a render kernel bakes some of those
    # registry ids as literals (the environment emitter's, where a ray escapes): the
    # cotton torus' render kernel came in two versions (its two emitters' ids swapped)
    # in 1 of 6 to 2 of 5 fresh processes, each a kernel-cache miss, a compile of its
    # own.  Serial loading gives the same ids, hence the same kernels, in every process
    # (load time unchanged within noise: the Python plugins build on the calling thread
    # either way).  ``parallel=True`` still asks for the threads.
    kwargs.setdefault("parallel", False)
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
               res: tuple[int, int] | None = None, sensor: int = 0):
    """Load ``scene_path`` with its ``$name`` defaults filled; returns (scene, sensor
    number ``sensor``, its film size (W, H)).  ``res`` = (W, H) (the CLI's ``--res``)
    sets the defaults ``resx``/``resy`` when the scene declares both, else the film's
    ``size`` through ``mi.traverse`` (any scene).  Raises :class:`SceneError` (also for a
    scene without that sensor)."""
    defaults = dict(defaults or {})
    by_defaults = res is not None and _declares(scene_path, ("resx", "resy"))
    if by_defaults:
        for name in ("resx", "resy"):
            if name in defaults:
                raise SceneError(f"give either --res or -D {name}=..., not both")
        defaults["resx"], defaults["resy"] = str(res[0]), str(res[1])
    scene = load_file(scene_path, defaults)
    sensors = scene.sensors()
    if not sensors:
        raise SceneError(f"scene '{scene_path}' has no sensor")
    if isinstance(sensor, bool) or not 0 <= int(sensor) < len(sensors):
        raise SceneError(f"sensor {sensor}: scene '{scene_path}' has {len(sensors)} "
                         f"sensor(s), numbered 0 to {len(sensors) - 1}")
    chosen = sensors[int(sensor)]
    if res is not None and tuple(int(v) for v in chosen.film().size()) != tuple(res):
        params = mi.traverse(chosen)
        params["film.size"] = mi.ScalarVector2u(int(res[0]), int(res[1]))
        params.update()
    size = tuple(int(v) for v in chosen.film().size())
    if res is not None and size != tuple(res):
        raise SceneError(f"--res {res[0]}x{res[1]}: the film of '{scene_path}' stayed "
                         f"{size[0]}x{size[1]}")
    return scene, chosen, size


def _declares(path, names) -> bool:
    """Whether the XML file declares every ``<default name=...>`` of ``names``."""
    from .resources import find_scene
    try:
        with open(find_scene(path), encoding="utf-8", errors="replace") as f:
            text = f.read()
    except OSError:
        return False
    return all(re.search(r"<default\s[^>]*name\s*=\s*[\"']" + n + r"[\"']", text)
               for n in names)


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

    Raises :class:`SceneError` where a spatially varying texture (e.g. ``noise``) was
    given to Mitsuba's ``heterogeneous`` as a volume, which Mitsuba would silently
    evaluate as a constant (see :mod:`mi_hypertex.plugins._spatial`).

    Returns the warning messages (empty when all is well).
    """
    from .plugins._spatial import constant_volume_traps
    traps = constant_volume_traps(scene)
    if traps:
        raise SceneError("; ".join(traps))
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
