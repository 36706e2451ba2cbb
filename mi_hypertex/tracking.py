"""Null-scattering free-flight sampling in field media (``hypertexture``,
``hypertexture_blend``): the delta-tracking step of the ``hypertexture_volpath``
integrator, written once for its camera paths and its shadow rays.

Theory (Novák et al. 2014; Miller et al. 2019).  With a majorant μ̄ ≥ σt along the ray,
the radiance satisfies, for any μ̄,

    L(x, ω) = ∫ T̄(t) [σa Le + σs Ls + σn L] dt + T̄(d) L(x_d),   σn = μ̄ − σt,
    T̄(t) = exp(−∫₀ᵗ μ̄).

Sampling t ∝ μ̄ T̄ leaves the weight 1/μ̄ at a tentative collision and 1 past the end.
For derivatives by path replay the weight is f/p with the sampling pdf p detached:
exp(−(μ̄ − μ̄₀)Δ)/μ̄₀ (μ̄₀ the detached value, Δ the tracked length), so a majorant that
depends on a parameter (the global one is ``density``) keeps its derivative.

Majorant grids: when a medium offers ``majorant_grid()`` returning a grid (not None),
its ``sample_distance`` (a ``drjit.dda`` walk) replaces the global majorant.  Its values
are detached and scaled by s = density/detach(density) (μ̄ ∝ density, so this derivative
is exact); the weight then needs the whole tracked depth, exp(−(s − 1)·∫μ̄₀), not μ̄ at
the collision times the length (μ̄ varies along the ray).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .numerics import safe_div


def free_flight(medium, ray, mint, maxt, u, active, grid=True):
    """Tentative collision of a field medium on [mint, maxt] along ``ray``:
    (t, σ̄ at t (Float, grey), collided, ∫σ̄ over [mint, min(t, maxt)] with the
    majorant's derivatives), t sampled with density σ̄·exp(−∫σ̄).  ``grid``: use the
    medium's majorant grid when it has one (else its global majorant)."""
    tau = -dr.log(dr.maximum(1.0 - u, 1e-30))               # Exp(1) optical depth
    grid_of = getattr(medium, "majorant_grid", None) if grid else None
    grid = grid_of() if callable(grid_of) else None
    if grid is not None:                                     # per-cell majorants
        t, sigma_maj, collided, depth = grid.sample_distance(ray.o, ray.d, mint, maxt,
                                                             tau, active, with_depth=True)
        sigma_maj, depth = dr.detach(mi.Float(sigma_maj)), dr.detach(mi.Float(depth))
        density = getattr(medium, "density", None)
        if density is not None:     # μ̄ ∝ density: keep that derivative (exact)
            scale = safe_div(density, dr.detach(density))
            sigma_maj, depth = sigma_maj * scale, depth * scale
        return t, sigma_maj, mi.Bool(collided) & active, depth
    # global majorant: independent of the position (Mitsuba's get_majorant contract)
    sigma_maj = mi.Float(medium.get_majorant(dr.zeros(mi.MediumInteraction3f), active)[0])
    t = mint + tau / dr.detach(sigma_maj)
    collided = active & (sigma_maj > 0.0) & (t <= maxt)
    depth = sigma_maj * dr.maximum(dr.select(collided, t, maxt) - mint, 0.0)
    return t, sigma_maj, collided, depth


def field_step(medium, ray, si_t, u, active, grid=True, emission=False):
    """One delta-tracking step in a field medium up to the surface at ``si_t``:
    (mei, weight, collided, Le).  ``mei`` holds σt, σs, σn = σ̄ − σt and σ̄ at a tentative
    collision (t = inf where there is none); ``weight`` is T̄/pdf (see the module
    docstring): 1/σ̄ at a collision, 1 past the end, derivatives of σ̄ kept.
    ``emission`` (a Python bool): also Le at the collision, from the same field
    evaluation (``medium.collision_coefficients``); else Le is None and no emission
    code is traced."""
    hit, mint, maxt = medium.intersect_aabb(ray)
    mint = dr.maximum(mint, 0.0)
    maxt = dr.minimum(dr.minimum(maxt, ray.maxt), si_t)
    active = mi.Bool(active) & hit & (maxt > mint)
    t, sigma_maj, collided, depth = free_flight(medium, ray, mint, maxt, u, active, grid)

    mei = dr.zeros(mi.MediumInteraction3f)
    mei.t = dr.select(collided, t, dr.inf)
    mei.mint = mint
    mei.p = ray(dr.select(collided, t, 0.0))
    mei.wi = -ray.d
    mei.sh_frame = mi.Frame3f(mei.wi)
    mei.time = ray.time
    mei.wavelengths = ray.wavelengths
    mei.medium = dr.select(active, mi.MediumPtr(medium), dr.zeros(mi.MediumPtr))
    le = None
    if emission:
        sigma_s, _, sigma_t, le = medium.collision_coefficients(mei, collided)
    else:
        sigma_s, _, sigma_t = medium.get_scattering_coefficients(mei, collided)
    majorant = mi.UnpolarizedSpectrum(sigma_maj)
    mei.sigma_t = sigma_t
    mei.sigma_s = sigma_s
    mei.sigma_n = majorant - sigma_t
    mei.combined_extinction = majorant

    detached = dr.detach(sigma_maj)
    weight = dr.exp(-(depth - dr.detach(depth))) \
        * dr.select(collided, dr.rcp(dr.maximum(detached, 1e-30)), 1.0)
    return mei, mi.Spectrum(dr.select(active, weight, 1.0)), collided, le


def channel_value(spectrum, channel):
    """Component ``channel`` (UInt32 per lane) of an RGB spectrum; the first otherwise."""
    value = mi.Float(spectrum[0])
    if mi.is_rgb:
        value = dr.select(channel == 1, spectrum[1], value)
        value = dr.select(channel == 2, spectrum[2], value)
    return value
