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

import functools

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


def blackbody_upper_bound(t_lo: float, t_hi: float, tolerance: float = 0.02,
                          max_pieces: int = 1 << 12) -> np.ndarray:
    """A proved upper bound, per channel of the active variant's Spectrum (numpy), of
    :func:`blackbody` over every temperature in [t_lo, t_hi] (top level, float64).

    Planck's B(λ, T) increases with T at every λ (∂B/∂T > 0), and so does
    Y(T) = Σᵢ wᵢ ȳᵢ B(λᵢ, T) (weights and ȳ ≥ 0).  On a piece [a, b] of the range
    (geometric pieces) Le(λ, T) = B(λ, T)/Y(T) therefore lies in
    [B(λ, a)/Y(b), B(λ, b)/Y(a)]; X and Z, sums of it with weights wᵢ x̄ᵢ, wᵢ z̄ᵢ ≥ 0, lie in
    the same sums of the ends, Y is 1; each sRGB channel Σⱼ Mᵢⱼ XYZⱼ is at most
    Σⱼ (M⁺ᵢⱼ·XYZ⁺ⱼ − M⁻ᵢⱼ·XYZ⁻ⱼ) with M = M⁺ − M⁻ (the kernel's own matrix), and the kernel
    clips it at 0.  Spectral variants: Le(λ, T) ≤ max over λ ∈ [360, 830] of B(λ, b)/Y(a),
    B being unimodal in λ (largest at Wien's λ·T = 2.8978·10⁶ nm·K, clamped to the
    range).  Everything in log space (no underflow at any T ≥ 1 K).  The pieces are
    fine enough that B(λ, b)/B(λ, a) ≤ e^tolerance at every node (at most
    ``max_pieces``: looser, still valid, below ~100 K), so the bound is within a few % of
    the true maximum; a relative margin of 10⁻³ covers the kernel's float32 rounding."""
    lo, hi = sorted((max(float(t_lo), 1.0), max(float(t_hi), 1.0)))
    return _upper_bound_cached(mi.variant(), lo, hi, float(tolerance), int(max_pieces)).copy()


@functools.lru_cache(maxsize=64)
def _upper_bound_cached(variant, lo, hi, tolerance, max_pieces):
    """:func:`blackbody_upper_bound` for one variant and range (a render rebuilds the
    emission bounds; the same range costs nothing the second time)."""
    if mi.is_monochromatic:
        return np.ones(1)
    x_max = 1.438776877e7 / (_NODES[0] * lo)          # c₂/(λT), largest at λ_min, T_lo
    pieces = int(min(max_pieces, max(1, np.ceil(x_max * np.log(hi / lo) / tolerance))))
    edges = np.geomspace(lo, hi, pieces + 1)
    a, b = edges[:-1, None], edges[1:, None]
    xbar, ybar, zbar, weights = (np.array(v) for v in _cmf_table())
    lam = _NODES[None, :]
    la, lb = _log_planck_np(lam, a), _log_planck_np(lam, b)
    log_ya, log_yb = _log_sum(la, weights * ybar), _log_sum(lb, weights * ybar)
    margin = 1 + 1e-3
    if mi.is_spectral:
        wien = np.clip(2.897771955e6 / b[:, 0], _NODES[0], _NODES[-1])
        return np.array([float(np.exp(np.max(_log_planck_np(wien, b[:, 0]) - log_ya)))
                         * margin])
    rows = np.stack([weights * xbar, weights * zbar])          # X and Z weights
    upper = np.stack([np.exp(_log_sum(lb, r) - log_ya) for r in rows], axis=1)
    lower = np.stack([np.exp(_log_sum(la, r) - log_yb) for r in rows], axis=1)
    m = _srgb_matrix()                               # rgb = m @ (X, Y, Z)
    mx, mz = m[:, 0][None, :], m[:, 2][None, :]
    rgb = (np.maximum(mx, 0) * upper[:, :1] - np.maximum(-mx, 0) * lower[:, :1]
           + m[:, 1][None, :]
           + np.maximum(mz, 0) * upper[:, 1:] - np.maximum(-mz, 0) * lower[:, 1:])
    return np.maximum(rgb.max(axis=0), 0.0) * margin


def _log_sum(log_b, w):
    """log Σᵢ wᵢ·exp(log_bᵢ) along the last axis (wᵢ ≥ 0), without underflow."""
    peak = np.max(log_b, axis=-1, keepdims=True)
    return peak[..., 0] + np.log(np.maximum(np.exp(log_b - peak) @ w, 1e-300))


def _log_planck_np(lam, t):
    """:func:`_log_planck` in NumPy float64."""
    x = 1.438776877e7 / (lam * t)
    return -5.0 * np.log(lam) - (x + np.log(-np.expm1(-x)))


def _srgb_matrix() -> np.ndarray:
    """The 3×3 XYZ → linear sRGB matrix of ``mi.xyz_to_srgb`` (columns: its images of
    the unit vectors)."""
    cols = [np.array(mi.xyz_to_srgb(mi.Color3f(*[float(v) for v in e]))).ravel()
            for e in np.eye(3)]
    return np.stack(cols, axis=1).astype(np.float64)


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
