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

__all__ = ["FitError", "Bound", "Unknown", "resolve", "bound_for", "read_target"]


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

    @property
    def label(self) -> str:
        return self.key if self.index is None else f"{self.key}[{self.index}]"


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
