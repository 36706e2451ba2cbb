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
import numpy as np

from .numerics import safe_div


def free_flight(medium, ray, mint, maxt, u, active, grid=True, margin=0.0):
    """Tentative collision of a field medium on [mint, maxt] along ``ray``:
    (t, σ̄ at t (Float, grey), collided, ∫σ̄ over [mint, min(t, maxt)] with the
    majorant's derivatives), t sampled with density σ̄·exp(−∫σ̄).  ``grid``: use the
    medium's majorant grid when it has one (else its global majorant).  ``margin``
    (a Python float in [0, 1)): σ̄ is the medium's majorant raised by 1/(1 − margin)
    (see :func:`field_step`)."""
    tau = -dr.log(dr.maximum(1.0 - u, 1e-30))               # Exp(1) optical depth
    raise_by = 1.0 / (1.0 - margin)
    grid_of = getattr(medium, "majorant_grid", None) if grid else None
    grid = grid_of() if callable(grid_of) else None
    if grid is not None:                                     # per-cell majorants
        tau_grid = tau * (1.0 - margin) if margin > 0.0 else tau   # ∫ raise_by·σ̄ = τ
        t, sigma_maj, collided, depth = grid.sample_distance(ray.o, ray.d, mint, maxt,
                                                             tau_grid, active,
                                                             with_depth=True)
        sigma_maj, depth = dr.detach(mi.Float(sigma_maj)), dr.detach(mi.Float(depth))
        density = getattr(medium, "density", None)
        if density is not None:     # μ̄ ∝ density: keep that derivative (exact)
            scale = safe_div(density, dr.detach(density))
            sigma_maj, depth = sigma_maj * scale, depth * scale
        if margin > 0.0:
            sigma_maj, depth = sigma_maj * raise_by, depth * raise_by
        return t, sigma_maj, mi.Bool(collided) & active, depth
    # global majorant: independent of the position (Mitsuba's get_majorant contract)
    sigma_maj = mi.Float(medium.get_majorant(dr.zeros(mi.MediumInteraction3f), active)[0])
    if margin > 0.0:
        sigma_maj = sigma_maj * raise_by
    t = mint + tau / dr.detach(sigma_maj)
    collided = active & (sigma_maj > 0.0) & (t <= maxt)
    depth = sigma_maj * dr.maximum(dr.select(collided, t, maxt) - mint, 0.0)
    return t, sigma_maj, collided, depth


def field_step(medium, ray, si_t, u, active, grid=True, emission=False, margin=0.0):
    """One delta-tracking step in a field medium up to the surface at ``si_t``:
    (mei, weight, collided, Le).  ``mei`` holds σt, σs, σn = σ̄ − σt and σ̄ at a tentative
    collision (t = inf where there is none); ``weight`` is T̄/pdf (see the module
    docstring): 1/σ̄ at a collision, 1 past the end, derivatives of σ̄ kept.
    ``emission`` (a Python bool): also Le at the collision, from the same field
    evaluation (``medium.collision_coefficients``); else Le is None and no emission
    code is traced.

    ``margin`` (a Python float in [0, 1)): the *differential-tracking majorant*.  With
    margin m > 0 the majorant is raised to σ̄/(1 − m) and **detached**: σn ≥ m·σ̄' > 0
    everywhere, so a null collision happens with probability ≥ m wherever σt is, and
    the path-replay derivative of a null weight, −∂σt/σn, is bounded by ∂σt/(m·σ̄').
    With m = 0 (the tight majorant) σn → 0 where σt reaches its bound and that term's
    variance ∝ 1/σn is unbounded; and a majorant ∝ density carried its own derivative,
    a score term (N_collisions − ∫σ̄)/density whose variance grows with the optical
    depth.  Both estimators are unbiased (any majorant ≥ σt gives the same expectation
    for every θ near the current one, and with m > 0 the null events cover every point
    where ∂σt ≠ 0: :mod:`tests.test_fit_estimators`); m > 0 costs 1/(1 − m) more
    tentative collisions."""
    hit, mint, maxt = medium.intersect_aabb(ray)
    mint = dr.maximum(mint, 0.0)
    maxt = dr.minimum(dr.minimum(maxt, ray.maxt), si_t)
    active = mi.Bool(active) & hit & (maxt > mint)
    t, sigma_maj, collided, depth = free_flight(medium, ray, mint, maxt, u, active, grid,
                                                margin)
    if margin > 0.0:                    # a sampling construct only: no derivative
        sigma_maj, depth = dr.detach(sigma_maj), dr.detach(depth)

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


def real_probability(mei):
    """Probability that a tentative collision is real: mean(σt/σ̄) over the channels,
    detached (delta tracking; the real weight is σs/(σ̄·p), the null one
    σn/(σ̄·(1 − p))).  (A floor p ≥ m wherever σt > 0 would bound the variance of the
    real weight's derivative ∂σs/σs at the thin edge of a profile, but the weights then
    leave 1 and the primal's noise rose 17×, the radiance derivative's with it: not
    used.)"""
    sigma_maj = mei.combined_extinction
    ok = sigma_maj > 0.0
    return dr.detach(mi.Float(dr.mean(dr.select(ok, mei.sigma_t / dr.select(ok, sigma_maj,
                                                                             1.0), 0.0))))


def channel_value(spectrum, channel):
    """Component ``channel`` (UInt32 per lane) of an RGB spectrum; the first otherwise."""
    value = mi.Float(spectrum[0])
    if mi.is_rgb:
        value = dr.select(channel == 1, spectrum[1], value)
        value = dr.select(channel == 2, spectrum[2], value)
    return value


class EmissionPoints:
    r"""Points of the emissive field media drawn in proportion to a bound of σa·Le: the
    point strategy of ``hypertexture_volpath``'s emission sampling.

    Per medium k and majorant-grid cell c (one cell over the medium's bounds where it has
    no grid), the bound is b = μ̄_c · E_k with μ̄_c ≥ σt the cell's majorant and
    E_k ≥ (1 − albedo)·Le its medium's bound of the emitted radiance
    (:meth:`FieldMedium.emission_bound`), so b ≥ σa·Le on the cell.  A cell is drawn with
    probability ∝ b·V_c (``mi.DiscreteDistribution``; the E_k taken relative to the
    largest, so a single emitter's cells are drawn ∝ μ̄_c·V_c whatever its emission
    parameters), then a point uniformly in it:
    the volume density is p(x) = Σ_k b_k(x) / Σ b·V, > 0 wherever σa·Le can be.  Built
    at top level (it reads the grids); :meth:`sample` and :meth:`pdf` work inside loops.
    A plain class (not traversed into loop state)."""

    def __init__(self, media, grid=True):
        parts = []
        bounds = [float(m.emission_bound()) for m in media]
        top = max(bounds + [1e-30])
        for m, bound in zip(media, bounds):
            grid_of = getattr(m, "majorant_grid", None) if grid else None
            g = grid_of() if callable(grid_of) else None
            if g is not None:
                values, res = mi.Float(g.values.array), g.resolution
                lo, hi = g.bbox_arrays
            else:
                values, res = mi.Float(dr.detach(m.density)), (1, 1, 1)   # opaque
                lo, hi = m.bbox_arrays
            lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
            size = np.maximum(hi - lo, 1e-12) / np.array(res)
            # relative to the largest: one emitter's sampling does not depend on its
            # emission parameters (finite differences in them see the same paths)
            parts.append((m, values * dr.opaque(mi.Float, bound / top), res, lo, size,
                          float(np.prod(size)), values))
        self.media = [p[0] for p in parts]
        weights = dr.concat([p[1] * p[5] for p in parts]) if len(parts) > 1 \
            else parts[0][1] * parts[0][5]
        dr.eval(weights)
        self.total = float(dr.sum(weights)[0]) if len(parts) else 0.0
        self.distribution = mi.DiscreteDistribution(weights) if self.total > 0 else None
        self._cells = []                    # per medium: (first index, count, res, lo, size)
        first = 0
        self._mu = []                       # per medium: μ̄ per cell
        for m, values, res, lo, size, _, mu in parts:
            n = res[0] * res[1] * res[2]
            self._cells.append((m, values, first, n, res,
                                dr.opaque(mi.Point3f, [float(x) for x in lo]),
                                dr.opaque(mi.Vector3f, [float(x) for x in size]),
                                dr.opaque(mi.Float, 1.0 / self.total if self.total > 0 else 0)))
            self._mu.append(mu)
            first += n

    def sample(self, u1, u2, u3, active):
        """(point, medium index k as UInt32, volume pdf) from 1-D samples ``u1`` (the
        cell), ``u3`` and a 2-D sample ``u2`` (the point in it).  (Reusing u1 for the
        point is not precise enough: the float32 CDF of a 64³ grid is coarse.)"""
        index = self.distribution.sample(u1, active)
        p = dr.zeros(mi.Point3f)
        which = dr.zeros(mi.UInt32)
        for k, (m, values, first, n, res, lo, size, _) in enumerate(self._cells):
            lanes = active & (index >= first) & (index < first + n)
            j = index - first
            ix, rest = j % res[0], j // res[0]
            iy, iz = rest % res[1], rest // res[1]
            cell = mi.Vector3f(mi.Float(ix), mi.Float(iy), mi.Float(iz))
            p[lanes] = lo + (cell + dr.minimum(mi.Vector3f(u2.x, u2.y, u3), 0.99999)) * size
            which[lanes] = k
        return p, which, self.pdf(p, active)

    def pdf(self, p, active=True):
        """Volume density of :meth:`sample` at world points ``p`` (detached)."""
        return self._lookup(p, active, density=True)

    def majorant(self, p, active=True):
        """μ̄ of the emissive media at ``p`` (detached; summed where bounds overlap): the
        collision density of the tracking strategies, for the MIS weights."""
        return self._lookup(p, active, density=False)

    def _lookup(self, p, active, density):
        p = dr.detach(mi.Point3f(p))
        out = mi.Float(0.0)
        for (m, values, first, n, res, lo, size, inv_total), mu in zip(self._cells, self._mu):
            rel = (p - lo) / size
            inside = mi.Bool(active) & dr.all(rel >= 0.0) & dr.all(rel < mi.Vector3f(res))
            idx = mi.Vector3u(dr.clip(mi.Vector3i(dr.floor(rel)), 0, mi.Vector3i(res) - 1))
            flat = (idx.z * res[1] + idx.y) * res[0] + idx.x
            if density:
                out += dr.select(inside, dr.gather(mi.Float, values, flat, inside) * inv_total,
                                 0.0)
            else:
                out += dr.select(inside, dr.gather(mi.Float, mu, flat, inside), 0.0)
        return out
