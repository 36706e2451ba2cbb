"""Emitted radiance of a field medium: constant colours, colour ramps along W and the
blackbody temperature ramp of fire (paper Fig. 12 right: yellow at the skeleton, red at
the boundary).

Blackbody normalisation (the same in every variant).  Planck's law B(λ, T) is divided by
its own luminance,

    Le(λ, T) = B(λ, T) / Y(T),   Y(T) = ∫ B(λ, T) ȳ(λ) dλ / ∫ ȳ(λ) dλ,

so a blackbody colour has luminance Y = 1 at every temperature: the temperature sets the
hue, ``emission_scale`` the brightness.  Spectral variants return Le(λ, T) at the sampled
wavelengths; RGB variants return the linear sRGB colour of that spectrum, XYZ → sRGB of
∫ Le x̄, ∫ Le ȳ, ∫ Le z̄ (normalised by ∫ ȳ, as Mitsuba's spectral film does), with the
negative components of out-of-gamut colours (T below ~1900 K is redder than sRGB's red)
clipped to 0; monochrome variants return the luminance, 1.  The integrals are a fixed
10 nm quadrature over 360–830 nm, evaluated in log space, so any T > 0 stays finite
(temperatures are clamped to ≥ 1 K inside the kernel).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .profile import ramp

#: Second radiation constant hc/k in nm·K.
C2_NM_K = 1.438776877e7
#: Quadrature nodes (nm) of the colour integrals.
_NODES = np.arange(360.0, 830.0 + 1e-9, 10.0)

_tables: dict = {}          # variant -> (x̄, ȳ, z̄ at the nodes, trapezoid weights)


def blackbody(temperature, wavelengths=None):
    """Luminance-normalised blackbody Le(T) as the active variant's Spectrum (see the
    module docstring); ``wavelengths`` are the sampled ones in spectral variants."""
    t = dr.maximum(temperature, 1.0)
    if mi.is_monochromatic:
        return mi.Spectrum(1.0) + 0.0 * t
    xbar, ybar, zbar, weights = _cmf_table()
    log_b = [_log_planck(float(lam), t) for lam in _NODES]
    peak = log_b[0]
    for lb in log_b[1:]:
        peak = dr.maximum(peak, lb)
    rel = [dr.exp(lb - peak) for lb in log_b]               # B / B_max ∈ (0, 1]
    y = sum(w * yb * r for w, yb, r in zip(weights, ybar, rel))
    inv_y = dr.rcp(dr.maximum(y, 1e-30))
    if mi.is_spectral:
        lam = mi.Spectrum(wavelengths)
        return mi.Spectrum(dr.exp(_log_planck(lam, t) - peak) * inv_y)
    x = sum(w * xb * r for w, xb, r in zip(weights, xbar, rel)) * inv_y
    z = sum(w * zb * r for w, zb, r in zip(weights, zbar, rel)) * inv_y
    rgb = mi.xyz_to_srgb(mi.Color3f(x, 1.0 + 0.0 * x, z))
    return mi.Spectrum(dr.maximum(rgb, 0.0))


def prepare_blackbody() -> None:
    """Build the colour-matching table for the active variant.  Call it outside kernels
    (e.g. when a medium loads): :func:`blackbody` may be traced inside a symbolic loop,
    where Mitsuba's CIE tables cannot be read back."""
    _cmf_table()


def temperature_ramp(w, at_boundary, at_skeleton):
    """Temperature along W: ``at_boundary`` where W ≤ 0, ``at_skeleton`` where W ≥ 1."""
    return ramp(w, at_boundary, at_skeleton)


def _log_planck(lam, t):
    """log B(λ, T) up to a constant: −5 log λ − log(exp(c₂/λT) − 1), overflow-free."""
    x = C2_NM_K / (lam * t)
    small = x < 1e-2
    log_expm1 = dr.select(small, dr.log(dr.maximum(x, 1e-30)) + 0.5 * x,
                          x + dr.log(1.0 - dr.exp(-dr.select(small, 1.0, x))))
    return -5.0 * dr.log(lam) - log_expm1


def _cmf_table():
    """CIE 1931 colour matching functions at the nodes, divided by ∫ȳ, with trapezoid
    weights: Python floats (kernel literals), built once per variant."""
    key = mi.variant()
    if key not in _tables:
        xyz = np.array(mi.cie1931_xyz(mi.Float(_NODES.astype(np.float32))), dtype=np.float64)
        xyz = xyz.reshape(3, len(_NODES))          # rows x̄, ȳ, z̄
        weights = np.full(len(_NODES), 10.0)
        weights[[0, -1]] = 5.0
        norm = float(np.sum(weights * xyz[1]))
        _tables[key] = tuple([float(v) for v in row / norm] for row in xyz) + \
            ([float(v) for v in weights],)
    return _tables[key]
