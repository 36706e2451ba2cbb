"""What a fit changes and what it compares against: parameter names, bounds, targets.

* :func:`resolve` turns user names into ``mi.traverse`` keys through
  :func:`mi_hypertex.scene_params.resolve_key` (the key, else a dot-aligned suffix with
  ``.value`` optional: ``alpha``, ``albedo`` → ``….albedo.value``,
  ``perturbation.frequency``); ``name[i]`` picks component i of a vector parameter.
  Unknown or ambiguous names are :class:`FitError` listing the candidates.
* Every unknown is a scalar.  A plain name on a vector parameter (``frequency`` is a
  Vector3f) fits one scalar broadcast to every component, which needs the components to
  be equal at the start (else use ``frequency[0]`` …).
* Bounds are reparameterisations, never clipping: the optimisers work on u ∈ ℝ and the
  scene sees θ(u) — a logistic for (lo, hi) intervals (α, gain, albedo), exp for
  positive quantities (frequency, density, …), the identity otherwise.
* A hypertexture's placement is fitted through its medium's ``to_world`` (a similarity):
  ``<to_world key>.translate`` (world units; ``translate[i]`` per axis), ``.scale`` (a
  uniform factor, log-bounded) and ``.rotate_x`` / ``.rotate_y`` / ``.rotate_z``
  (degrees about that world axis), all relative to the start: T(θ) = Tr(c + t)·R·s·Tr(−c)·T₀
  with c the start's origin T₀·0 (the object turns and scales about where it is), so
  θ = (0, 1, 0) is the scene's own placement (:class:`Placement`), e.g.
  ``interior_medium.to_world.translate[0]``.
* :func:`read_target` reads an EXR, PNG or JPEG (mi.Bitmap, sRGB decoded to
  linear) and checks its size and values.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

import numpy as np

from ..scene_params import ParameterNameError, resolve_key

__all__ = ["FitError", "Bound", "Unknown", "resolve", "bound_for", "read_target", "PLACEMENT",
           "Placement"]


class FitError(ValueError):
    """A fit was set up wrongly (parameter name, target, optimiser, integrator)."""


# -- bounds ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Bound:
    """θ = lo + (hi − lo)·s(u) (logistic s) for a finite interval, θ = lo + exp(u) for
    (lo, ∞), θ = u for ℝ.  Smooth and bijective: gradients never vanish by clipping."""

    lo: float = -math.inf
    hi: float = math.inf

    @property
    def kind(self) -> str:
        if math.isfinite(self.lo) and math.isfinite(self.hi):
            return "logistic"
        return "log" if math.isfinite(self.lo) else "identity"

    def to_theta(self, u):
        u = np.asarray(u, np.float64)
        if self.kind == "logistic":
            return self.lo + (self.hi - self.lo) / (1.0 + np.exp(-u))
        if self.kind == "log":
            return self.lo + np.exp(u)
        return u

    def dtheta_du(self, u):
        u = np.asarray(u, np.float64)
        if self.kind == "logistic":
            s = 1.0 / (1.0 + np.exp(-u))
            return (self.hi - self.lo) * s * (1.0 - s)
        if self.kind == "log":
            return np.exp(u)
        return np.ones_like(u)

    def to_u(self, theta, name="parameter"):
        theta = float(theta)
        # a start exactly on a bound cannot be represented (u = ±∞): nudge inside
        span = (self.hi - self.lo) if self.kind == "logistic" else max(abs(theta), 1.0)
        eps = 1e-6 * span
        if not (self.lo < theta < self.hi):
            if self.lo - eps <= theta <= self.hi + eps:
                theta = min(max(theta, self.lo + eps), self.hi - eps)
            else:
                raise FitError(f"fit: the start value {theta:g} of '{name}' lies outside "
                               f"its range ({self.lo:g}, {self.hi:g})")
        if self.kind == "logistic":
            s = (theta - self.lo) / (self.hi - self.lo)
            return math.log(s / (1.0 - s))
        if self.kind == "log":
            return math.log(theta - self.lo)
        return theta


#: Ranges by the last component of a key (the property's name).  The endpoints are open:
#: the logistic/log never reaches them.  Names not listed are unbounded.
BOUNDS = {
    "alpha": Bound(0.0, 1.0),
    "gain": Bound(0.0, 1.0),
    "albedo": Bound(0.0, 1.0),
    "albedo_skeleton": Bound(0.0, 1.0),
    "albedo_boundary": Bound(0.0, 1.0),
    "reflectance": Bound(0.0, 1.0),
    "frequency": Bound(0.0),
    "density": Bound(0.0),
    "smoothing": Bound(0.0),
    "exponent": Bound(0.0),
    "lacunarity": Bound(1.0, 16.0),
    "pw": Bound(0.0),
    "span": Bound(0.0),
    "emission_scale": Bound(0.0),
    "temperature_skeleton": Bound(0.0),
    "temperature_boundary": Bound(0.0),
    "radiance": Bound(0.0),
    "irradiance": Bound(0.0),
    "intensity": Bound(0.0),
    "sigma_t": Bound(0.0),
    "scale": Bound(0.0),
}


def bound_for(key: str) -> Bound:
    """The reparameterisation of a traverse key, from its property name (``….value`` of a
    nested rgb/float texture takes its parent's name: ``albedo.value`` → albedo)."""
    parts = [p for p in key.split(".") if p not in ("value", "data")] or key.split(".")
    return BOUNDS.get(parts[-1], Bound())


# -- names -------------------------------------------------------------------------------
@dataclass
class Unknown:
    """One scalar unknown: a traverse key, the component it drives (None: all, broadcast)
    and its bound."""

    name: str            # as the user wrote it
    key: str             # the mi.traverse key
    index: int | None    # component of a vector value, None = every component
    width: int           # components of the value (1 for a Float)
    bound: Bound
    start: float         # θ at the start
    placement: str | None = None   # translate, scale, rotate_x|y|z of a to_world key

    @property
    def label(self) -> str:
        base = self.key if self.placement is None else f"{self.key}.{self.placement}"
        return base if self.index is None else f"{base}[{self.index}]"


_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")


def _components(value) -> np.ndarray:
    import drjit as dr
    return np.asarray(dr.detach(value).numpy() if hasattr(value, "numpy") else value,
                      np.float64).ravel()


def resolve(params, names) -> list[Unknown]:
    """The :class:`Unknown` of every name (a list, or a comma-separated string)."""
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",")]
    names = [n.strip() for n in names if n and n.strip()]
    if not names:
        raise FitError("fit: no parameter to fit (e.g. params='alpha' or "
                       "'alpha,perturbation.frequency')")
    keys = list(params.keys())
    out, seen = [], set()
    for name in names:
        m = _INDEXED.match(name)
        base, index = (m[1], int(m[2])) if m else (name, None)
        head, _, last = base.rpartition(".")
        if last in PLACEMENT and head.rpartition(".")[2] == "to_world":
            unknown = _placement_unknown(params, keys, name, head, last, index)
            label = (unknown.key + "." + last, index)
            if label in seen or (label[0], None) in seen or (index is None and any(
                    k == label[0] for k, _ in seen)):
                raise FitError(f"fit: parameter '{name}' is given twice")
            seen.add(label)
            out.append(unknown)
            continue
        try:
            key = resolve_key(keys, base)
        except ParameterNameError as e:
            raise FitError(f"fit: {e}") from None
        value = params[key]
        if not _is_float_array(value):
            raise FitError(f"fit: parameter '{key}' is a {type(value).__name__}, not a "
                           "continuous float value")
        comps = _components(value)
        if len(comps) not in (1, 3):
            raise FitError(f"fit: parameter '{key}' has {len(comps)} components; only "
                           "scalars and 3-vectors/colours can be fitted")
        if index is not None and not 0 <= index < len(comps):
            raise FitError(f"fit: '{name}': '{key}' has {len(comps)} component(s), "
                           f"index {index} is out of range")
        if index is None and len(comps) > 1 and np.ptp(comps) > 1e-6 * max(
                1.0, np.abs(comps).max()):
            raise FitError(f"fit: '{key}' has unequal components {comps.tolist()}: fit "
                           f"them one by one ('{base}[0]', '{base}[1]', …)")
        label = (key, index)
        if label in seen or (key, None) in seen or (index is None and any(
                k == key for k, _ in seen)):
            raise FitError(f"fit: parameter '{name}' is given twice")
        seen.add(label)
        start = float(comps[index if index is not None else 0])
        bound = bound_for(key)
        bound.to_u(start, key)                      # raises when the start is out of range
        out.append(Unknown(name, key, index, len(comps), bound, start))
    return out


# -- placement (to_world) ------------------------------------------------------------------
#: The placement unknowns of a ``to_world`` key, their start values and bounds.
PLACEMENT = {"translate": (0.0, Bound()), "scale": (1.0, Bound(0.0)),
             "rotate_x": (0.0, Bound()), "rotate_y": (0.0, Bound()),
             "rotate_z": (0.0, Bound())}


def _placement_unknown(params, keys, name, head, kind, index) -> Unknown:
    try:
        key = resolve_key(keys, head)
    except ParameterNameError as e:
        raise FitError(f"fit: '{name}': {e} (a placement is fitted through a medium's "
                       "to_world: give the medium a <transform name=\"to_world\"> — the "
                       "identity is fine)") from None
    if _matrix_of(params[key]) is None:
        raise FitError(f"fit: '{name}': '{key}' is not a transform")
    width = 3 if kind == "translate" else 1
    if index is not None and not (kind == "translate" and 0 <= index < 3):
        raise FitError(f"fit: '{name}': only 'translate' has components (0, 1, 2); "
                       f"'{kind}' is one scalar")
    start, bound = PLACEMENT[kind]
    return Unknown(name, key, index, width, bound, start, placement=kind)


def _matrix_of(value):
    """The 4×4 matrix (numpy float64) of a traversed transform, or None."""
    import drjit as dr
    m = getattr(value, "matrix", None)
    if m is None:
        return None
    try:
        a = np.array(dr.detach(m), dtype=np.float64)
    except Exception:
        return None
    a = a[..., 0] if a.ndim == 3 else a
    return a if a.shape == (4, 4) else None


class Placement:
    """Writes the placement unknowns of one ``to_world`` key: T(θ) = Tr(c + t)·R·s·
    Tr(−c)·T₀ (module docstring), R = R_z·R_y·R_x (degrees), built from the unknowns'
    Dr.Jit values so that their derivatives reach the medium (``TransformedField.refresh``
    derives T⁻¹ differentiably)."""

    def __init__(self, params, key):
        self.key = key
        self.base = _matrix_of(params[key])
        self.pivot = self.base[:3, 3].copy()

    def check(self, values: dict, name_of) -> None:
        """Finite placement values (the medium's own rule, a similarity, checks T)."""
        for kind, v in values.items():
            for x in (v if isinstance(v, list) else [v]):
                x = float(x[0]) if hasattr(x, "__len__") else float(x)
                if not np.isfinite(x) or (kind == "scale" and not x > 0):
                    raise FitError(f"fit: placement '{name_of(kind)}' = {x!r} is not "
                                   + ("a positive finite scale" if kind == "scale" else
                                      "finite"))

    def matrix(self, values: dict):
        """mi.Matrix4f of T(θ); ``values``: {kind: Float (translate: [Float]×3)}."""
        import mitsuba as mi
        t = values.get("translate", [0.0, 0.0, 0.0])
        s = values.get("scale", 1.0)
        r = _rotation([values.get(f"rotate_{a}", None) for a in "xyz"])
        c = [float(x) for x in self.pivot]
        b0 = [[float(self.base[i][j]) for j in range(4)] for i in range(4)]
        # M = s·R·(B₀ − c·e₄ᵀ) + (c + t)·e₄ᵀ, e₄ = (0, 0, 0, 1)
        shifted = [[b0[i][j] - (c[i] if j == 3 else 0.0) for j in range(4)]
                   for i in range(3)]
        rows = []
        for i in range(3):
            row = []
            for j in range(4):
                v = sum(r[i][k] * shifted[k][j] for k in range(3)) * s
                if j == 3:
                    v = v + c[i] + t[i]
                row.append(mi.Float(v))
            rows.append(row)
        rows.append([mi.Float(0.0), mi.Float(0.0), mi.Float(0.0), mi.Float(1.0)])
        return mi.Matrix4f(*[v for row in rows for v in row])


def _rotation(angles):
    """R_z·R_y·R_x (3×3 nested lists of Dr.Jit or Python floats), angles in degrees
    (None: no turn about that axis)."""
    import drjit as dr
    r = [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]
    for axis, angle in enumerate(angles):
        if angle is None:
            continue
        a = angle * (np.pi / 180.0)
        c, s = dr.cos(a), dr.sin(a)
        i, j = [(1, 2), (0, 2), (0, 1)][axis]
        turn = [[1.0 if p == q else 0.0 for q in range(3)] for p in range(3)]
        turn[i][i], turn[j][j] = c, c
        turn[i][j], turn[j][i] = (-s, s) if axis != 1 else (s, -s)
        r = [[sum(turn[p][k] * r[k][q] for k in range(3)) for q in range(3)]
             for p in range(3)]
    return r


def placements(params, unknowns) -> list:
    """A :class:`Placement` per ``to_world`` key among the unknowns."""
    keys = list(dict.fromkeys(u.key for u in unknowns if u.placement is not None))
    return [Placement(params, k) for k in keys]


def _is_float_array(value) -> bool:
    import drjit as dr
    try:
        return dr.is_array_v(value) and dr.type_v(value) in (dr.VarType.Float32,
                                                               dr.VarType.Float64)
    except Exception:
        return False


# -- targets -----------------------------------------------------------------------------
def read_target(path, size: tuple[int, int] | None = None) -> np.ndarray:
    """A target image as linear float32 H×W×3.  ``size`` = (W, H) of the sensor's film:
    a different size is an error.  EXR, PNG or JPEG through ``mi.Bitmap``
    (:func:`mi_hypertex.images.read_image`: RGB, else Y; 8/16-bit sRGB decoded).  NaN
    or infinite pixels are an error."""
    from ..images import IMAGE_SUFFIXES, read_image
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FitError(f"fit: target image '{path}' not found")
    ext = os.path.splitext(path)[1].lower()
    if ext not in IMAGE_SUFFIXES:
        raise FitError(f"fit: target '{path}': unsupported format '{ext}' (use .exr, "
                       ".png or .jpg)")
    try:
        image = read_image(path)
    except Exception as e:
        raise FitError(f"fit: cannot read target image '{path}': {e}") from e
    if not any(c in image.channels for c in ("R", "Y")):
        raise FitError(f"fit: target '{path}' has no RGB or Y channels "
                       f"(found {', '.join(image.channels)})")
    return check_target(image.rgb(), size, path)


def check_target(img, size: tuple[int, int] | None = None, what="target") -> np.ndarray:
    """Validate an in-memory target (H×W, H×W×1, ×3 or ×4) and return it as H×W×3."""
    img = np.asarray(img, np.float32)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[-1] not in (1, 3, 4):
        raise FitError(f"fit: {what}: expected an H×W×3 image, got shape {img.shape}")
    if img.shape[-1] == 1:
        img = np.repeat(img, 3, axis=-1)
    img = img[..., :3]
    bad = ~np.isfinite(img)
    if bad.any():
        raise FitError(f"fit: {what}: {int(bad.any(axis=-1).sum())} pixel(s) are NaN or "
                       "infinite; a target must be finite everywhere")
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        raise FitError(f"fit: {what} is {img.shape[1]}x{img.shape[0]} pixels but its "
                       f"sensor's film is {size[0]}x{size[1]}; render the target at the "
                       "film size (or set the scene's resx/resy with -D)")
    return np.ascontiguousarray(img)
