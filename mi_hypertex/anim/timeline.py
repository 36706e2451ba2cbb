"""Keyframed scene parameters and morphs (paper §4.1, "Direct animation").

A :class:`Timeline` holds *tracks*: one parameter each, named by any ``mi.traverse`` key
or an unambiguous dot-aligned suffix of one (``alpha``, ``perturbation.offset``,
``interior_medium.albedo_skeleton.value``), with keyframes ``(frame, value)``.  A value
is a scalar, a vector or colour (a list), or a 4×4 transform (a nested list or a
``{"translate", "rotate", "scale"}`` dict).  A *morph* blends two whole parameter sets,
every coefficient by the same weight (the paper's "linearly interpolate the coefficients
and the parameters of the projection-based model").

Interpolation between keys (per track):

``linear``       piecewise linear, C⁰.
``smooth``       smoothstep weight 3u² − 2u³ between consecutive keys: C¹, zero velocity
                 at every key (ease in/out), never leaves the range of the two keys.
``catmull_rom``  the Catmull–Rom (cardinal, tension 0) Hermite spline through the keys:
                 C¹ with non-zero velocity through the keys; may overshoot them.
``step``         the previous key's value (discrete parameters such as a seed).

Before the first key and after the last the value is held.  Transforms are split into
translation, rotation and stretch (polar decomposition): translation and stretch follow
the interpolation above, the rotation is slerped by the same (eased) weight, so a
keyframed camera or object turns rigidly instead of shearing.

:meth:`Timeline.bind` resolves the names against a scene's parameters once; the
:class:`BoundTimeline` it returns writes each frame's values with ``dr.opaque`` and
``params.update()``, so continuous parameters stay JIT variables and frames after the
first reuse its kernels.  A traversed key whose last component is ``time`` (a
deforming medium's clock) advances by itself as ``frame / fps`` unless a track drives it.

File format (JSON, or the same structure in TOML), documented in the README::

    {"fps": 24, "frames": "0:48", "interpolation": "smooth",
     "tracks": {"alpha": [[0, 0.0], [47, 1.0]],
                "perturbation.offset": {"interpolation": "linear",
                                        "keys": [[0, [0, 0, 0]], [47, [2, 0, 0]]]}},
     "morphs": [{"frames": [0, 47], "to": {"density": 80}, "from": {"density": 5}}]}
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .keys import (INTERPOLATIONS, TimelineError, check_interpolation,  # noqa: F401
                   interpolate, transform_matrix)

#: The last key component that :class:`BoundTimeline` advances as frame / fps.
TIME_KEY = "time"


# ----------------------------------------------------------------------- public API
@dataclass
class Track:
    """One parameter's keyframes, sorted by frame."""

    name: str                           # traverse key or dot-aligned suffix
    frames: np.ndarray                  # (K,) float, strictly increasing
    values: list                        # K numpy arrays (shape (), (n,) or (4, 4))
    interpolation: str = "smooth"

    def __post_init__(self):
        check_interpolation(self.interpolation, self.name)

    def at(self, frame: float) -> np.ndarray:
        """The value at ``frame`` (any real number)."""
        return interpolate(self.frames, self.values, float(frame), self.interpolation)


@dataclass
class Timeline:
    """Tracks and morphs over frames; ``fps`` converts frames to seconds."""

    fps: float = 24.0
    interpolation: str = "smooth"       # default of tracks that do not name one
    frames: range | None = None         # default frames for the CLI
    advance_time: bool = True           # drive '...time' keys as frame / fps
    tracks: dict[str, Track] = field(default_factory=dict)

    def __post_init__(self):
        if not (isinstance(self.fps, (int, float)) and np.isfinite(self.fps) and self.fps > 0):
            raise TimelineError(f"timeline: 'fps' must be a positive number, got {self.fps!r}")
        check_interpolation(self.interpolation, "timeline")

    def add(self, name: str, keys, interpolation: str | None = None) -> "Timeline":
        """Keyframe ``name``: ``keys`` is a list of ``(frame, value)`` or a dict
        ``{frame: value}``.  Returns self, so calls chain."""
        if name in self.tracks:
            raise TimelineError(f"timeline: parameter '{name}' has two tracks")
        if isinstance(keys, dict):
            keys = list(keys.items())
        frames, values = _parse_keys(name, keys)
        self.tracks[name] = Track(name, frames, values, interpolation or self.interpolation)
        return self

    def morph(self, to: dict, frames, start: dict | None = None,
              interpolation: str | None = None) -> "Timeline":
        """Blend every parameter of ``start`` into the same parameter of ``to`` between
        ``frames = (f0, f1)``: value = (1 − w)·start + w·to, one weight w(frame) for all
        coefficients (0 at f0, 1 at f1, eased by ``interpolation``).  A name missing
        from ``start`` starts from the scene's own value (filled in by :meth:`bind`)."""
        f0, f1 = _frame_pair(frames)
        start = dict(start or {})
        unknown = sorted(set(start) - set(to))
        if unknown:
            raise TimelineError(f"timeline: morph 'from' names {unknown} that 'to' lacks")
        for name, value in to.items():
            keys = [(f0, start.get(name)), (f1, value)]
            if name in self.tracks:
                raise TimelineError(f"timeline: parameter '{name}' has two tracks")
            if name in start:
                frames_, values = _parse_keys(name, keys)
            else:       # the start value is read from the scene by bind()
                frames_, values = np.array([f0, f1]), [_SCENE_VALUE, _as_value(name, value)]
            self.tracks[name] = Track(name, frames_, values, interpolation or self.interpolation)
        return self

    def values(self, frame: float) -> dict[str, np.ndarray]:
        """Every track's value at ``frame`` (names as given, not yet resolved).  A morph
        that starts from the scene's value needs :meth:`bind` first."""
        for name, t in self.tracks.items():
            if any(isinstance(v, _SceneValue) for v in t.values):
                raise TimelineError(f"timeline: '{name}' starts from the scene's value; "
                                    "bind the timeline to a scene first")
        return {name: t.at(frame) for name, t in self.tracks.items()}

    def bind(self, params) -> "BoundTimeline":
        """Resolve every track against ``params`` (``mi.traverse(scene)``)."""
        return BoundTimeline(self, params)

    # -- files --------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict, source: str = "timeline") -> "Timeline":
        if not isinstance(d, dict):
            raise TimelineError(f"{source}: expected a table/object at the top level")
        allowed = {"fps", "frames", "interpolation", "advance_time", "tracks", "morphs"}
        extra = sorted(set(d) - allowed)
        if extra:
            raise TimelineError(f"{source}: unknown entries {extra}; allowed: "
                                f"{sorted(allowed)}")
        frames = d.get("frames")
        tl = cls(fps=d.get("fps", 24.0), interpolation=d.get("interpolation", "smooth"),
                 frames=parse_frames(frames) if frames is not None else None,
                 advance_time=bool(d.get("advance_time", True)))
        for name, spec in (d.get("tracks") or {}).items():
            if isinstance(spec, dict):
                bad = sorted(set(spec) - {"keys", "interpolation"})
                if bad or "keys" not in spec:
                    raise TimelineError(f"{source}: track '{name}' needs 'keys' (and "
                                        f"optionally 'interpolation'), got {sorted(spec)}")
                tl.add(name, spec["keys"], spec.get("interpolation"))
            else:
                tl.add(name, spec)
        for i, m in enumerate(d.get("morphs") or []):
            if not isinstance(m, dict) or "to" not in m or "frames" not in m:
                raise TimelineError(f"{source}: morph #{i} needs 'frames' [f0, f1] and "
                                    "'to' {name: value} (and optionally 'from')")
            bad = sorted(set(m) - {"to", "from", "frames", "interpolation"})
            if bad:
                raise TimelineError(f"{source}: morph #{i}: unknown entries {bad}")
            tl.morph(m["to"], m["frames"], m.get("from"), m.get("interpolation"))
        return tl

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> "Timeline":
        """Read a ``.json`` or ``.toml`` timeline."""
        path = str(path)
        try:
            if path.lower().endswith(".toml"):
                from ..extras import toml_loader
                with open(path, "rb") as f:
                    d = toml_loader().load(f)
            else:
                with open(path, encoding="utf-8") as f:
                    d = json.load(f)
        except OSError as e:
            raise TimelineError(f"cannot read timeline '{path}': {e.strerror}") from e
        except ValueError as e:  # JSONDecodeError, TOMLDecodeError
            raise TimelineError(f"timeline '{path}' is not valid: {e}") from e
        return cls.from_dict(d, source=f"timeline '{path}'")


def side_file(scene_path: str | os.PathLike) -> str | None:
    """The timeline next to a scene: ``NAME.anim.json`` or ``NAME.anim.toml``."""
    stem = os.path.splitext(str(scene_path))[0]
    for ext in (".anim.json", ".anim.toml"):
        if os.path.isfile(stem + ext):
            return stem + ext
    return None


def parse_frames(text) -> range:
    """``'A:B'`` (frames A … B−1, like a Python slice), ``'A:B:S'`` (every S-th) or
    ``'N'`` (frame N alone), or a list ``[A, B]``."""
    if isinstance(text, (list, tuple)) and len(text) in (2, 3):
        parts = list(text)
    else:
        parts = str(text).strip().split(":")
    try:
        if len(parts) == 1:
            parts = [int(parts[0]), int(parts[0]) + 1]
        if len(parts) not in (2, 3):
            raise ValueError
        a, b, step = (int(p) for p in parts + [1] * (3 - len(parts)))
    except (TypeError, ValueError):
        raise TimelineError(f"bad frame range '{text}': expected A:B (frames A to B-1) "
                            "or A:B:STEP, e.g. 0:48") from None
    if a < 0 or b <= a or step < 1:
        raise TimelineError(f"bad frame range '{text}': need 0 <= A < B and STEP >= 1")
    return range(a, b, step)


# ----------------------------------------------------------------------- binding
class BoundTimeline:
    """A timeline resolved against one scene's parameters; :meth:`apply` sets a frame."""

    def __init__(self, timeline: Timeline, params):
        self.timeline = timeline
        self.params = params
        keys = list(params.keys())
        self.keys = {name: resolve(keys, name) for name in timeline.tracks}
        seen = {}
        for name, key in self.keys.items():
            if key in seen:
                raise TimelineError(f"timeline: '{name}' and '{seen[key]}' both name the "
                                    f"parameter '{key}'")
            seen[key] = name
        self.tracks = {}
        for name, track in timeline.tracks.items():
            key = self.keys[name]
            current = _read(params[key])
            values = [current if isinstance(v, _SceneValue) else v for v in track.values]
            for v in values:
                _check_shape(name, key, v, current)
            self.tracks[key] = Track(name, track.frames, values, track.interpolation)
        self.time_keys = [k for k in keys if k.split(".")[-1] == TIME_KEY
                          and k not in self.tracks] if timeline.advance_time else []

    def values(self, frame: float) -> dict[str, np.ndarray]:
        """Resolved key → value at ``frame``, the automatic clocks included."""
        out = {key: t.at(frame) for key, t in self.tracks.items()}
        for key in self.time_keys:
            out[key] = np.array(float(frame) / self.timeline.fps)
        return out

    def check(self, frames) -> None:
        """Validate every value this timeline sets at each of ``frames`` by the rule of
        the parameter it sets (:func:`mi_hypertex.validation.check_traversed`), before
        any is written: a bad value is an error naming the track and the frame."""
        from ..validation import check_traversed
        names = {key: name for name, key in self.keys.items()}
        for frame in frames:
            for key, value in self.values(frame).items():
                track = names.get(key)
                what = f"track '{track}'" if track else f"the clock '{key}'"
                check_traversed(self.params, key, value,
                                f"(timeline {what}, frame {frame:g})")

    def apply(self, frame: float) -> dict[str, np.ndarray]:
        """Write the values at ``frame`` into the scene (one ``params.update()``)."""
        values = self.values(frame)
        for key, value in values.items():
            self.params[key] = _to_param(self.params[key], value)
        if values:
            self.params.update()
        return values


def resolve(keys, name: str) -> str:
    """The traverse key that ``name`` names
    (:func:`mi_hypertex.scene_params.resolve_key`).  Ambiguity and unknown names raise
    :class:`TimelineError`."""
    from ..scene_params import ParameterNameError, resolve_key
    try:
        return resolve_key(keys, name)
    except ParameterNameError as e:
        raise TimelineError(f"timeline: {e} (`mi-hypertex animate --list-params "
                            "SCENE.xml` lists them)") from None


# ----------------------------------------------------------------------- values
class _SceneValue:
    """Placeholder: a morph key that starts from the scene's own value."""

    def __repr__(self):
        return "<scene value>"


_SCENE_VALUE = _SceneValue()


def _frame_pair(frames):
    try:
        f0, f1 = (float(f) for f in frames)
    except (TypeError, ValueError):
        raise TimelineError(f"timeline: morph 'frames' must be [f0, f1], got {frames!r}") from None
    if not f1 > f0:
        raise TimelineError(f"timeline: morph 'frames' needs f0 < f1, got {frames!r}")
    return f0, f1


def _as_value(name, value) -> np.ndarray:
    try:
        v = transform_matrix(value) if isinstance(value, dict) else np.asarray(value, float)
    except (TypeError, ValueError) as e:
        raise TimelineError(f"timeline: '{name}': value {value!r} is not a number, a "
                            f"list of numbers or a 4x4 transform ({e})") from None
    if v.ndim > 2 or (v.ndim == 2 and v.shape != (4, 4)):
        raise TimelineError(f"timeline: '{name}': value of shape {v.shape}; expected a "
                            "scalar, a vector or a 4x4 transform")
    if not np.all(np.isfinite(v)):
        raise TimelineError(f"timeline: '{name}': value {value!r} is not finite")
    return v


def _parse_keys(name, keys):
    try:
        pairs = [(float(f), v) for f, v in keys]
    except (TypeError, ValueError):
        raise TimelineError(f"timeline: '{name}': keys must be [frame, value] pairs, got "
                            f"{keys!r}") from None
    if not pairs:
        raise TimelineError(f"timeline: '{name}' has no keys")
    pairs.sort(key=lambda p: p[0])
    frames = np.array([p[0] for p in pairs])
    if np.any(np.diff(frames) <= 0) or not np.all(np.isfinite(frames)):
        raise TimelineError(f"timeline: '{name}': two keys at the same frame, or a "
                            f"non-finite frame: {frames.tolist()}")
    values = [_as_value(name, v) for _, v in pairs]
    if len({v.shape for v in values}) > 1:
        raise TimelineError(f"timeline: '{name}': keys of different shapes "
                            f"{[v.shape for v in values]}")
    return frames, values


def _read(param) -> np.ndarray:
    """A scene parameter as a numpy value of the timeline's shapes: a scalar, a vector
    (a colour, a point, or a flat array) or a 4×4 matrix."""
    if _is_transform(param):
        m = np.array(param.matrix, dtype=float)
        return m[..., 0] if m.ndim == 3 else m
    a = np.array(param, dtype=float)
    if a.ndim == 2 and a.shape[1] == 1:                # Vector3f/Color3f of width 1: (3, 1)
        a = a[:, 0]
    return a[0] if a.shape == (1,) else a


def _is_transform(x) -> bool:
    """(Affine)Transform4f, scalar or JIT (``hasattr(x, 'matrix')`` is true of vectors
    too, so go by the type's name)."""
    return type(x).__name__.endswith("Transform4f")


def _check_shape(name, key, value, current):
    cur = np.asarray(current)
    v = np.asarray(value)
    if cur.shape == v.shape or (cur.ndim == 1 and v.ndim == 0 and cur.size <= 4):
        return
    raise TimelineError(f"timeline: '{name}' ({key}) holds a value of shape "
                        f"{cur.shape or 'scalar'}, the timeline gives shape "
                        f"{v.shape or 'scalar'}")


def _to_param(current, value):
    """``value`` in the type of ``current``, as an opaque JIT variable where it is one
    (a literal would be baked into the kernel and recompile it every frame)."""
    import drjit as dr
    import mitsuba as mi

    t = type(current)
    if _is_transform(current):
        m = np.asarray(value, float)
        if t.__name__.startswith("Scalar"):            # (dr.is_jit_v is False for both)
            return t(m.tolist())
        # both matrices uploaded: inverting inside a kernel would trace a new one
        return t(dr.opaque(mi.Matrix4f, m.tolist()),
                 dr.opaque(mi.Matrix4f, np.linalg.inv(m).T.tolist()))
    if isinstance(current, bool):
        return bool(np.asarray(value) >= 0.5)
    if isinstance(current, int):
        return int(np.round(np.asarray(value)))
    if isinstance(current, float):
        return float(np.asarray(value))
    v = np.asarray(value)
    if dr.is_jit_v(t):
        if dr.depth_v(t) == 1:                        # Float, UInt, …: flat values
            flat = np.atleast_1d(v).ravel()
            if dr.is_integral_v(t):
                flat = np.round(flat).astype(np.int64)
            if flat.size == 1:
                return dr.opaque(t, flat.tolist()[0])
            return t(flat)                            # uploaded: evaluated, not a literal
        items = np.broadcast_to(v, (dr.size_v(t),)) if v.ndim == 0 else v
        return dr.opaque(t, [float(x) for x in items])
    return t(v.tolist())
