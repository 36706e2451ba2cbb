"""The one home of parameter validation: every rule declared once, used by every way in.

A value reaches a hypertexture plugin through the scene (XML or ``mi.load_dict``), through
``mi.traverse`` + ``parameters_changed`` (Python, ``mi-hypertex animate``'s timelines, the
fits), or through the library's own constructors.  Each way asks this module, so a value
is accepted or refused the same way, with the same message, wherever it comes from::

    <plugin>: '<parameter>' must be <what is allowed>, got <value>

Rules
-----
:data:`RULES` maps a plugin kind (``hypertexture``, ``hypertexture_blend``, ``noise``,
``particle_deformation``) to its parameters, each a :class:`Rule` (name, kind, allowed
range, the phrase of the message).  Parameters that several media share (density,
albedo, emission, ...) are declared once in :data:`APPEARANCE` and shared by both media.

Public API
----------
``validate(plugin_kind, name, value, owner=None)``
    The checked, converted value (float, int, str, bool, or a tuple of floats for a
    vector) or :class:`ParameterError` (a ValueError) naming the parameter.
``check_params(plugin_kind, values, owner=None, context="")``
    Validate a mapping name → value (plain numbers, strings, or Dr.Jit / NumPy arrays of
    width 1, e.g. what ``mi.traverse`` holds); names without a rule are ignored.  Plugins
    call it from ``parameters_changed``; ``context`` is appended to the message (e.g.
    ``"(timeline track 'exponent', frame 2)"``).
``read(props, plugin_kind, name, default, owner=None)``
    Read a property from ``mi.Properties`` (or a dict) and validate it: the load path.
``check_texture_values(plugin_kind, name, texture, owner=None)``
    Check the constant values (``value``) and bitmap data (``data``) a texture holds
    against the parameter's range: albedo in [0, 1], emission >= 0, both finite.
``parse_vector(value, size, name, owner)``
    The one parser of "x, y, z" strings, numbers (broadcast), sequences and arrays.
``check_traversed(params, key, value, context="")``
    For callers holding ``mi.SceneParameters`` (timelines, fits): validate a new value of
    ``params[key]`` *before* it is written, by the rule of the plugin that owns the key.
``rule_for(plugin_kind, name)``, ``kind_of(obj)``
    The declared :class:`Rule` (or None) and the plugin kind of a plugin object.

Decisions (issue 15): nothing is clamped silently.  An albedo outside [0, 1] or NaN, an
emission below 0, a radius below 0, a skeleton that is not a string are named errors at
the moment they are set.  Large-but-finite values keep their own limits (``LIMIT``), and
the per-plugin caps on work (``particle_deformation``'s simulated frames, the
integrator's collision budget) live beside the code they bound.

This module imports nothing from the package (any layer may use it).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

__all__ = ["Rule", "ParameterError", "RULES", "APPEARANCE", "LIMIT", "validate",
           "check_params", "read", "check_texture_values", "parse_vector",
           "check_traversed", "rule_for", "kind_of"]

#: Largest magnitude of any continuous parameter (float32 range with room).
LIMIT = 1e15


class ParameterError(ValueError):
    """A parameter value outside what its rule allows (the message names both)."""

    def __init__(self, message: str, owner: str = "", name: str = "", value=None):
        super().__init__(message)
        self.owner, self.name, self.value = owner, name, value


@dataclass(frozen=True)
class Rule:
    """What one parameter may be.

    ``kind``: ``real`` (``size`` 1 or 3, bounds ``lo``/``hi``, open or closed),
    ``int`` (closed bounds), ``bool``, ``choice`` (one of ``choices``), ``string``,
    ``texture`` (a nested texture whose constant values must lie in the bounds).
    ``what`` is the phrase after "must be" in the message; derived from the bounds when
    empty.  ``strings``: a real may be given as a string of numbers ("1, 2, 3").
    """
    name: str
    kind: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    size: int = 1
    choices: tuple = ()
    what: str = ""
    strings: bool = False

    # -- the message -------------------------------------------------------------------
    def describe(self) -> str:
        if self.what:
            return self.what
        if self.kind == "choice":
            return "one of " + ", ".join(f"'{c}'" for c in self.choices)
        if self.kind == "bool":
            return "a boolean"
        if self.kind == "string":
            return "a string"
        if self.kind == "int":
            return f"an integer in [{int(self.lo)}, {int(self.hi)}]"
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        interval = f"{'(' if self.lo_open or self.lo is None else '['}{lo}, " \
                   f"{hi}{')' if self.hi_open or self.hi is None else ']'}"
        return f"in {interval}" + (" on every axis" if self.size > 1 else "")

    def error(self, owner: str, value, context: str = "") -> ParameterError:
        shown = _show(value)
        ctx = f" {context}" if context else ""
        return ParameterError(f"{owner}: '{self.name}' must be {self.describe()}, "
                              f"got {shown}{ctx}", owner, self.name, value)

    # -- the check -----------------------------------------------------------------------
    def inside(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        if self.lo is not None and (v < self.lo or (self.lo_open and v == self.lo)):
            return False
        if self.hi is not None and (v > self.hi or (self.hi_open and v == self.hi)):
            return False
        return True

    def check(self, value, owner: str, context: str = ""):
        """The validated value converted to a Python value; ParameterError otherwise."""
        k = self.kind
        if k == "choice":
            if not isinstance(value, str) or value not in self.choices:
                raise self.error(owner, value, context)
            return value
        if k == "string":
            if not isinstance(value, str):
                raise ParameterError(
                    f"{owner}: '{self.name}' must be {self.describe()}, got "
                    f"{type(value).__name__} {_show(value)}{' ' + context if context else ''}",
                    owner, self.name, value)
            return value
        if k == "bool":
            if not isinstance(value, (bool, np.bool_)):
                raise self.error(owner, value, context)
            return bool(value)
        if k == "int":
            v = _scalar(value)
            ok = v is not None and math.isfinite(v) and float(v).is_integer() \
                and self.lo <= v <= self.hi
            if not ok:
                raise self.error(owner, value, context)
            return int(v)
        if k in ("real", "texture"):
            if isinstance(value, str) and not self.strings:
                raise self.error(owner, value, context)
            items = parse_vector(value, self.size, self.name, owner, context)
            if not all(self.inside(v) for v in items):
                raise self.error(owner, items[0] if self.size == 1 else tuple(items),
                                 context)
            return items[0] if self.size == 1 else tuple(items)
        raise AssertionError(f"unknown rule kind {k!r}")

    def invalid_examples(self) -> list:
        """Values this rule refuses (for property tests of every path in)."""
        if self.kind in ("real", "texture"):
            out = [math.nan, math.inf, -math.inf]
            if self.lo is not None:
                out.append(self.lo if self.lo_open else self.lo - max(1.0, abs(self.lo)))
            if self.hi is not None:
                out.append(self.hi * 2 + 1 if self.hi > 0 else self.hi + 1)
            return out
        if self.kind == "int":
            return [self.lo - 1, self.hi + 1, 0.5 + self.lo]
        return []


# ------------------------------------------------------------------------ the rules
def _r(name, lo=None, hi=LIMIT, lo_open=False, what="", size=1, strings=False, hi_open=False):
    return Rule(name, "real", lo, hi, lo_open, hi_open, size, (), what, strings)


def _i(name, lo, hi, what=""):
    return Rule(name, "int", lo, hi, what=what)


def _c(name, choices):
    return Rule(name, "choice", choices=tuple(choices))


PROFILES = ("hard", "linear", "power")
PROJECTIONS = ("closest", "smooth", "skin")
PHI_AT = ("point", "boundary")

#: What every field medium shares (hypertexture and hypertexture_blend).
APPEARANCE = {r.name: r for r in (
    _c("profile", PROFILES),
    _r("exponent", 0.0, 1e6, True, "a positive finite number (the exponent of profile "
                                   "'power', at most 1e6)"),
    _r("density", 0.0, LIMIT, False, "a finite number >= 0 and <= 1e+15 (σt per unit length)"),
    _i("majorant_resolution", 0, 256),
    Rule("albedo", "texture", 0.0, 1.0, what="in [0, 1] (a single-scattering albedo)"),
    Rule("albedo_skeleton", "texture", 0.0, 1.0, what="in [0, 1] (a single-scattering albedo)"),
    Rule("albedo_boundary", "texture", 0.0, 1.0, what="in [0, 1] (a single-scattering albedo)"),
    Rule("emission", "texture", 0.0, LIMIT, what="finite and >= 0 (an emitted radiance)"),
    Rule("emission_skeleton", "texture", 0.0, LIMIT,
         what="finite and >= 0 (an emitted radiance)"),
    Rule("emission_boundary", "texture", 0.0, LIMIT,
         what="finite and >= 0 (an emitted radiance)"),
    _r("emission_scale", 0.0, LIMIT, False, "a finite number >= 0"),
    _r("temperature_skeleton", 0.0, 1e6, True, "a finite temperature > 0 (Kelvin, at most 1e6)"),
    _r("temperature_boundary", 0.0, 1e6, True, "a finite temperature > 0 (Kelvin, at most 1e6)"),
)}

_DEFORM_REAL = "> 0 and finite (|value| <= 1e+15)"
_DEFORM_NONNEG = ">= 0 and finite (|value| <= 1e+15)"
_DEFORM_VEC = "finite (|value| <= 1e+15) on every axis"

RULES: dict[str, dict[str, Rule]] = {
    "hypertexture": {**APPEARANCE, **{r.name: r for r in (
        _c("projection", PROJECTIONS),
        _c("phi_at", PHI_AT),
        Rule("skeleton", "string",
             what="a string: an OBJ path or inline primitives such as 'point 0 0 0'"),
        _r("alpha", 0.0, 1.0, False, "a number in [0, 1]"),
        _r("smoothing", 0.0, LIMIT, True, "a positive finite length (the kernel radius of "
                                          "projection 'smooth')"),
        _r("span", 0.0, LIMIT, True, "a positive finite length (the depth of the texel "
                                     "skin of projection 'skin')"),
    )}},
    "hypertexture_blend": {**APPEARANCE, **{r.name: r for r in (
        _r("pw", 0.0, LIMIT, True, "a positive finite number (the blending exponent: small "
                                   "= sharp union, large = smooth)"),
    )}},
    "noise": {r.name: r for r in (
        _c("basis", ("perlin", "worley")),
        _c("fractal", ("none", "fbm", "turbulence", "squared_turbulence")),
        _c("worley_feature", ("f1", "f2_minus_f1")),
        _i("octaves", 1, 16),
        _i("seed", 0, 2 ** 32 - 1),
        Rule("remap", "bool"),
        _r("frequency", 0.0, 1e4, True, size=3, strings=True),
        _r("offset", -1e6, 1e6, size=3, strings=True),
        _r("amplitude", -1e3, 1e3, strings=True),
        _r("lacunarity", 1.0, 16.0, strings=True),
        _r("gain", 0.0, 1.0, True, strings=True),
    )},
    "particle_deformation": {r.name: r for r in (
        _c("mode", ("spring", "burning")),
        _c("scheme", ("exact", "semi_implicit_euler", "explicit_euler")),
        _c("modulation", ("none", "linear", "exponential")),
        _c("lookup", ("baked", "particles")),
        _r("bake_pitch", 0.0, LIMIT, True, "a positive length"),
        _r("spacing", 0.0, LIMIT, True, "a positive length"),
        _r("fps", 0.0, 1e6, True, "a frame rate in (0, 1e6]"),
        _i("substeps", 1, 1_000_000),
        _i("max_substeps", 1, 10_000_000),
        _i("wind_seed", 0, 2 ** 32 - 1),
        _r("mass", 0.0, LIMIT, True, "> 0 and finite (a particle needs a mass)", strings=True),
        _r("stiffness", 0.0, LIMIT, True, _DEFORM_REAL, strings=True),
        _r("stiffness_axis", 0.0, LIMIT, True, _DEFORM_REAL, strings=True),
        _r("friction", 0.0, LIMIT, False, _DEFORM_NONNEG, strings=True),
        _r("gravity", -LIMIT, LIMIT, False, _DEFORM_VEC, 3, True),
        _r("force", -LIMIT, LIMIT, False, _DEFORM_VEC, 3, True),
        _r("wind_strength", 0.0, LIMIT, False, _DEFORM_NONNEG, strings=True),
        _r("wind_frequency", 0.0, LIMIT, True, _DEFORM_REAL, strings=True),
        _r("wind_rate", 0.0, LIMIT, False, _DEFORM_NONNEG, strings=True),
        _r("wind_direction", -LIMIT, LIMIT, False, _DEFORM_VEC, 3, True),
        _r("burn_strength", 0.0, LIMIT, False, _DEFORM_NONNEG, strings=True),
        _r("cutoff", 0.0, LIMIT, True, _DEFORM_REAL, strings=True),
        _r("time", 0.0, LIMIT, False, _DEFORM_NONNEG, strings=True),
    )},
    "hypertexture_volpath": {r.name: r for r in (
        _i("max_depth", -1, 2 ** 31 - 1),
        _i("rr_depth", 1, 2 ** 31 - 1),
        Rule("majorant_grid", "bool"),
        Rule("emission_sampling", "bool"),
        Rule("emission_points", "bool"),
        Rule("one_walk", "bool"),
        Rule("hide_emitters", "bool"),
        Rule("derivative_nee", "bool"),
        _r("null_margin", 0.0, 0.9, what="in [0, 0.9] (the least null-collision "
           "probability)"),
    )},
    "hypertexture_raymarch": {r.name: r for r in (
        _r("step", 0.0, LIMIT, True, "a positive finite length"),
        _r("tolerance", 0.0, LIMIT, True, "a positive finite length"),
        _i("bisection", 0, 64),
        _i("max_depth", 1, 16),
        Rule("hide_emitters", "bool"),
        Rule("safe", "bool"),
    )},
    "hypertexture_surface": {r.name: r for r in (
        _i("resolution", 8, 1024),
        _i("refine_steps", 0, 32),
    )},
}


# ------------------------------------------------------------------------ public API
def rule_for(plugin_kind: str, name: str) -> Rule | None:
    """The rule of ``name`` in ``plugin_kind`` (None when the parameter has none)."""
    return RULES.get(plugin_kind, {}).get(name)


def validate(plugin_kind: str, name: str, value, owner: str | None = None,
             context: str = ""):
    """``value`` checked against its rule and converted (see :meth:`Rule.check`)."""
    rule = rule_for(plugin_kind, name)
    if rule is None:
        raise KeyError(f"{plugin_kind}: no validation rule for parameter {name!r}")
    if rule.kind == "texture" and _is_texture(value):
        check_texture_values(plugin_kind, name, value, owner, context)
        return value
    return rule.check(value, owner or plugin_kind, context)


def check_params(plugin_kind: str, values, owner: str | None = None, context: str = ""):
    """Validate every entry of the mapping ``values`` that has a rule; return the
    converted values (a dict).  Texture entries may be texture objects."""
    out = {}
    for name, value in values.items():
        if rule_for(plugin_kind, name) is not None:
            out[name] = validate(plugin_kind, name, value, owner, context)
    return out


def read(props, plugin_kind: str, name: str, default, owner: str | None = None):
    """A property read from ``mi.Properties`` (or a dict) and validated."""
    value = props.get(name, default) if name in props else default
    return validate(plugin_kind, name, value, owner)


def check_texture_values(plugin_kind: str, name: str, texture, owner: str | None = None,
                         context: str = "") -> None:
    """Check what a texture holds: each constant ``value`` and bitmap ``data`` entry it
    traverses (nested textures included) must lie in the rule's range.  Procedural
    textures (noise, ...) hold no such arrays and pass; their values are clipped where
    they are used."""
    import mitsuba as mi
    rule = rule_for(plugin_kind, name)
    params = mi.traverse(texture)
    for key in params.keys():
        leaf = key.rsplit(".", 1)[-1]
        if leaf not in ("value", "data"):
            continue
        arr = np.array(params[key], dtype=np.float64).ravel()
        bad = ~np.isfinite(arr)
        if rule.lo is not None:
            bad |= arr < rule.lo
        if rule.hi is not None:
            bad |= arr > rule.hi
        if bad.any():
            shown = arr[np.argmax(bad)] if leaf == "data" else \
                (float(arr[0]) if arr.size == 1 else tuple(float(x) for x in arr))
            where = f" ({np.count_nonzero(bad)} of {arr.size} texels)" if leaf == "data" else ""
            ctx = f" {context}" if context else ""
            raise ParameterError(f"{owner or plugin_kind}: '{name}' must be "
                                 f"{rule.describe()}, got {_show(shown)}{where}{ctx}",
                                 owner or plugin_kind, name, shown)


def parse_vector(value, size: int, name: str, owner: str, context: str = "") -> list[float]:
    """``value`` as ``size`` Python floats: a number (broadcast), a string of 1 or
    ``size`` numbers separated by commas or blanks ('2' or '1, 2, 3'), a sequence, or a
    Dr.Jit / NumPy array of 1 or ``size`` entries (e.g. an mi.Vector3f of width 1)."""
    what = "a number" if size == 1 else f"a number or {size} numbers"
    ctx = f" {context}" if context else ""
    try:
        if isinstance(value, bool) or value is None:
            raise TypeError
        if isinstance(value, str):
            items = [float(v) for v in value.replace(",", " ").split()]
        else:
            items = [float(v) for v in _numpy(value).ravel()]
    except (TypeError, ValueError):
        raise ParameterError(f"{owner}: '{name}' must be {what}, got {_show(value)}{ctx}",
                             owner, name, value) from None
    if len(items) == 1:
        items = items * size
    if len(items) != size:
        raise ParameterError(f"{owner}: '{name}' must be {what}, got {_show(value)}{ctx}",
                             owner, name, value)
    return items


def kind_of(obj) -> str | None:
    """The plugin kind (a key of :data:`RULES`) of a plugin object, or None."""
    return getattr(type(obj), "VALIDATION_KIND", None)


def check_traversed(params, key: str, value, context: str = "") -> None:
    """Validate ``value`` as the new ``params[key]`` of ``mi.SceneParameters`` before it
    is written: the key's last component is checked by the rule of the plugin owning it
    (a texture's ``value`` by the rule of the medium parameter holding that texture)."""
    props = getattr(params, "properties", {})
    entry = props.get(key)
    if entry is None:
        return
    node = entry[2]
    parts = key.split(".")
    kind = kind_of(node)
    if kind is not None:
        owner = getattr(node, "VALIDATION_OWNER", kind)
        if rule_for(kind, parts[-1]) is not None:
            validate(kind, parts[-1], value, owner, context)
        return
    # a texture's constant inside one of our media: 'medium.albedo.value'
    if len(parts) >= 2 and parts[-1] in ("value", "data"):
        parent_key = ".".join(parts[:-2])
        parent = _node_at(params, parent_key)
        pkind = kind_of(parent)
        rule = rule_for(pkind, parts[-2]) if pkind else None
        if rule is not None and rule.kind == "texture":
            arr = _numpy(value).ravel()
            rr = Rule(rule.name, "real", rule.lo, rule.hi, rule.lo_open, rule.hi_open,
                      what=rule.describe())
            for v in arr:
                rr.check(float(v), getattr(parent, "VALIDATION_OWNER", pkind), context)


# ------------------------------------------------------------------------ helpers
def _node_at(params, prefix: str):
    """The plugin object whose parameters start with ``prefix.`` (None if unknown)."""
    for k, entry in getattr(params, "properties", {}).items():
        parent = k.rsplit(".", 1)[0] if "." in k else ""
        if parent == prefix and kind_of(entry[2]) is not None:
            return entry[2]
    return None


def _is_texture(value) -> bool:
    try:
        import mitsuba as mi
    except ImportError:                                        # pragma: no cover
        return False
    return isinstance(value, mi.Texture)


def _numpy(value) -> np.ndarray:
    """Any number, sequence, NumPy or Dr.Jit array (detached) as a float64 array."""
    mod = type(value).__module__ or ""
    if mod.startswith("drjit") or mod.startswith("mitsuba"):
        import drjit as dr
        value = dr.detach(value)
    return np.asarray(value, dtype=np.float64)


def _scalar(value) -> float | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, numbers.Real):
        return float(value)
    try:
        a = _numpy(value).ravel()
    except (TypeError, ValueError):
        return None
    return float(a[0]) if a.size == 1 else None


def _show(value) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple) and all(isinstance(v, float) for v in value):
        return "(" + ", ".join(f"{v:g}" for v in value) + ")"
    mod = type(value).__module__ or ""
    if mod.startswith("drjit") or mod.startswith("mitsuba"):
        try:
            a = _numpy(value).ravel()
            return f"{a[0]:g}" if a.size == 1 else "(" + ", ".join(f"{v:g}" for v in a) + ")"
        except (TypeError, ValueError):
            pass
    return repr(value)
