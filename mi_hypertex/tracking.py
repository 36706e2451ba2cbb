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
    ratio = dr.select(ok, mei.sigma_t / dr.select(ok, sigma_maj, 1.0), 0.0)
    # the channels' sum over their count: dr.mean (Dr.Jit 1.5) scales by the array's
    # total size over its width, both literals, so every wavefront size (spp) compiled
    # its own kernels
    return dr.detach(mi.Float(dr.sum(ratio, axis=0) / len(ratio)))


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
        #: c, the probability that a vertex draws a point besides its cone direction,
        #: from the share s of the bound's mass that can be seen (:func:`visible_share`):
        #: c = s²/(s² + (1 − s)²), 1/2 at s = 1/2, → 1 for a thin flame, → 0 for a dense
        #: core whose points are hidden by the core itself (a shadow ray to nothing).
        #: Any c in [0, 1] is unbiased: the cone alone reaches every emitting point.
        self.share = visible_share([(np.array(p[1].numpy()) * p[5],
                                     np.array(p[6].numpy()), p[2], p[4]) for p in parts])
        s = self.share
        self.chance_value = s * s / max(s * s + (1.0 - s) ** 2, 1e-30)
        self.chance = dr.opaque(mi.Float, self.chance_value)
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


#: Most tentative collisions one inner tracking loop (:func:`track_real`,
#: :func:`track_transmittance`) visits before it gives up (media are refused above an
#: optical depth of 1e6: a loop that gets here is stuck and ends as a miss / opaque).
MAX_INNER = 10_000_000


def _grid(medium, grid):
    grid_of = getattr(medium, "majorant_grid", None) if grid else None
    return grid_of() if callable(grid_of) else None


def _coefficients_at(medium, ray, t, active):
    """(σs, σt, mei) of a field medium at ray(t) (primal)."""
    mei = dr.zeros(mi.MediumInteraction3f)
    mei.t = t
    mei.p = ray(t)
    mei.wi = -ray.d
    mei.sh_frame = mi.Frame3f(mei.wi)
    mei.time = ray.time
    mei.wavelengths = ray.wavelengths
    mei.medium = dr.select(active, mi.MediumPtr(medium), dr.zeros(mi.MediumPtr))
    sigma_s, _, sigma_t = medium.get_scattering_coefficients(mei, active)
    return sigma_s, sigma_t, mei


def _segment(medium, ray, si_t, active):
    hit, mint, maxt = medium.intersect_aabb(ray)
    mint = dr.maximum(mint, 0.0)
    maxt = dr.minimum(dr.minimum(maxt, ray.maxt), si_t)
    return mint, maxt, mi.Bool(active) & hit & (maxt > mint)


def _exp1(sampler, active):
    return -dr.log(dr.maximum(1.0 - sampler.next_1d(active), 1e-30))


def _redraw(user, lanes):
    """The next Exp(1) depth after a collision the grid proves null (σt = 0 there)."""
    return user, _exp1(user[0], lanes)


def _walk(medium, g, ray, mint, maxt, sampler, active, collide, user):
    """Every tentative collision of [mint, maxt] in one loop: through the majorant grid
    ``g`` (:meth:`MajorantGrid.track`), else against the global majorant.  ``user`` is
    the loop state ``collide`` reads and returns; its first entry the sampler."""
    if g is not None:
        user, t, stopped = g.track(ray.o, ray.d, mint, maxt, _exp1(sampler, active),
                                   collide, user, active, redraw=_redraw)
        return user, t, stopped
    sigma_maj = dr.detach(mi.Float(medium.get_majorant(
        dr.zeros(mi.MediumInteraction3f), active)[0]))
    inv = dr.rcp(dr.select(sigma_maj > 0, sigma_maj, 1.0))

    def cond(user, t, stopped, count, lanes):
        return lanes

    def body(user, t, stopped, count, lanes):
        t = t + _exp1(user[0], lanes) * inv
        hit = lanes & (sigma_maj > 0) & (t <= maxt)
        user, _, stop = collide(user, t, sigma_maj, hit)
        stopped |= hit & stop
        count += 1
        return user, t, stopped, count, hit & ~stop & (count < MAX_INNER)

    user, t, stopped, _, _ = dr.while_loop(
        (user, mi.Float(mint), mi.Bool(False), mi.UInt32(0), mi.Bool(active)), cond, body,
        label="hypertexture_global_tracking")
    return user, t, stopped


def track_real(medium, ray, si_t, sampler, active, grid=True):
    """Delta tracking through a field medium up to the surface at ``si_t``, every null
    collision taken inside one loop (primal renders of non-emissive media only):
    (mei, weight, collided) as :func:`field_step` returns them for a collision that is
    real with probability 1 — ``combined_extinction`` = σt, σn = 0, weight 1/σt — or no
    collision (weight 1).

    Same estimator as one :func:`field_step` per tentative collision with the integrator
    deciding real or null: σt is grey (field media have no spectral extinction), so a
    null collision's weight σn/(σ̄·(1 − σt/σ̄)) is exactly 1 and a real one's σs/(σ̄·σt/σ̄)
    = σs/σt.  What it saves per null collision: the integrator's other work (one
    iteration of a tight loop per tentative collision, the field evaluated on all its
    lanes together: :meth:`MajorantGrid.track`).  Not for derivatives (path replay needs the per-collision weights) nor for
    emissive media (σa·Le is collected at every tentative collision)."""
    mint, maxt, active = _segment(medium, ray, si_t, active)

    def collide(user, t, mu, hit):
        sampler, sigma_s, sigma_t, p = user
        s_s, s_t, mei = _coefficients_at(medium, ray, t, hit)
        real = hit & (sampler.next_1d(hit) * mu < s_t[0])
        sigma_s[real] = s_s
        sigma_t[real] = s_t
        p[real] = mei.p
        return (sampler, sigma_s, sigma_t, p), _exp1(sampler, hit & ~real), real

    # (the sampler is loop state: it draws inside the walk; distinct objects: collide
    # assigns into them in place)
    user = (sampler, mi.UnpolarizedSpectrum(0.0), mi.UnpolarizedSpectrum(0.0),
            dr.zeros(mi.Point3f))
    (_, sigma_s, sigma_t, p), t, real = _walk(medium, _grid(medium, grid), ray, mint, maxt,
                                           sampler, active, collide, user)
    real &= active
    mei = dr.zeros(mi.MediumInteraction3f)
    mei.t = dr.select(real, t, dr.inf)
    mei.mint = mint
    mei.p = p
    mei.wi = -ray.d
    mei.sh_frame = mi.Frame3f(mei.wi)
    mei.time = ray.time
    mei.wavelengths = ray.wavelengths
    mei.medium = dr.select(active, mi.MediumPtr(medium), dr.zeros(mi.MediumPtr))
    mei.sigma_t = sigma_t
    mei.sigma_s = sigma_s
    mei.sigma_n = mi.UnpolarizedSpectrum(0.0)
    mei.combined_extinction = sigma_t
    weight = dr.select(real, dr.rcp(dr.maximum(sigma_t[0], 1e-30)), 1.0)
    return mei, mi.Spectrum(weight), real


def track_transmittance(medium, ray, si_t, sampler, active, grid=True, roulette=None):
    """Ratio tracking through a field medium up to the surface at ``si_t`` in one loop:
    T = ∏ (1 − σt/σ̄) over the tentative collisions (primal, non-emissive; the same
    estimator as one :func:`field_step` per collision multiplied by σn/σ̄), ended once
    T ≤ :data:`OPAQUE` (a hard profile's first collision inside gives T = 0).

    ``roulette`` (a Python float r ≥ 0, default :data:`ROULETTE`; 0 disables): Russian
    roulette on T.  Where T falls below r after a collision, the walk goes on with
    probability T/r carrying T = r, else it ends with T = 0: E[T] is unchanged
    (p·r = T) and the variance it adds is at most T·(r − T) ≤ r²/4 per segment, while
    the walk no longer takes the many evaluations that only refine a T already below r
    (on the cotton torus 48 % of the shadow rays' field evaluations came at T < 0.05,
    25 % at T < 0.001)."""
    r = ROULETTE if roulette is None else float(roulette)
    mint, maxt, active = _segment(medium, ray, si_t, active)

    def collide(user, t, mu, hit):
        sampler, tr = user
        _, s_t, _ = _coefficients_at(medium, ray, t, hit)
        ratio = dr.maximum(1.0 - s_t[0] * dr.rcp(dr.maximum(mu, 1e-30)), 0.0)
        tr[hit] *= ratio
        if r > 0.0:
            low = hit & (tr < r) & (tr > OPAQUE)
            survive = sampler.next_1d(low) * r < tr
            tr[low] = dr.select(survive, r, 0.0)
        stop = tr <= OPAQUE
        return (sampler, tr), _exp1(sampler, hit & ~stop), stop

    (_, tr), _, _ = _walk(medium, _grid(medium, grid), ray, mint, maxt, sampler, active,
                          collide, (sampler, mi.Float(1.0)))
    return mi.Spectrum(tr)


#: Transmittance below which ratio tracking stops (e^-50: what is left cannot add more
#: than 2e-22 · Le), as the integrator's shadow rays do.
OPAQUE = 1.9e-22

#: Transmittance below which :func:`track_transmittance` plays Russian roulette: a
#: shadow ray that has come down to 5 % goes on with probability T/0.05 (pbrt-v4 also
#: roulettes its transmittance below 0.05).  0.2 rendered the cotton torus about 4 %
#: faster at the same measured variance, but adds more noise where T ≈ 0.1–0.2 is typical
#: (thin haze): not the default.
ROULETTE = 0.05


def visible_share(parts, blocks: int = 8) -> float:
    """The share of the point strategy's mass that a vertex outside can see: per medium
    (``(mass per cell, μ̄ per cell, (nx, ny, nz), cell size)``, cells x fastest) the grid
    is cut into about ``blocks`` blocks per axis, each block's optical size
    τ = mean μ̄ × its mean edge, and its mass counted with (1 − e^−τ)/τ, the mean
    transmittance from a uniform point of a slab of optical thickness τ to its face.
    A heuristic for the strategy's probability, not a bound."""
    num = den = 0.0
    for mass, mu, res, size in parts:
        nx, ny, nz = res
        k = max(1, int(np.ceil(max(res) / blocks)))
        shape = tuple(int(np.ceil(n / k)) * k for n in (nz, ny, nx))

        def block_sum(a):
            padded = np.zeros(shape)
            padded[:nz, :ny, :nx] = np.asarray(a, np.float64).reshape(nz, ny, nx)
            z, y, x = (n // k for n in shape)
            return padded.reshape(z, k, y, k, x, k).sum(axis=(1, 3, 5))
        tau = block_sum(mu) / k ** 3 * k * float(np.mean(size))
        seen = np.where(tau > 1e-6, -np.expm1(-tau) / np.maximum(tau, 1e-6), 1.0)
        m = block_sum(mass)
        num += float(np.sum(m * seen))
        den += float(np.sum(m))
    return num / den if den > 0 else 0.0
