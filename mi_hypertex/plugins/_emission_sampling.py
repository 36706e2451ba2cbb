"""Emission sampling of ``hypertexture_volpath`` (issue 16): fire as a light source for
surfaces and other media.  Methods of the integrator (they use its ``_medium_step``,
``_visibility``, ``_homogeneous_transmittance`` and ``_propagate``).

Two strategies at every vertex y that does next-event estimation, combined with the
emission the BSDF/phase free flight from y collects itself:

- *cone*: ω uniform in the cone of a sphere around the emissive media's majorant cells
  with μ̄ > 0 (:func:`emitter_sphere`), then ∫ T σa·Le along ω by ratio tracking
  (:meth:`EmissionSampling._emission_ray`);
- *points*: x drawn ∝ per-cell bounds of σa·Le
  (:class:`~mi_hypertex.tracking.EmissionPoints`), a ratio-tracked shadow ray to it.

MIS (:meth:`EmissionSampling._mis`): power heuristic in volume measure at the emission
point x, p = p_dir(ω)·μ̄(x)/t² and p_cone(ω)·μ̄(x)/t² for the two tracked strategies
(tentative collisions have density μ̄ along a ray; the transmittance is left out, the same
on both sides) and the point density for the third.  Every side evaluates the same
function of (y, ω, x), so the weights sum to one at every x and the estimate is unbiased
for any choice of the densities.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

NAME = "hypertexture_volpath"
#: Bounded work: most loop iterations (events: null collisions included) of one camera
#: path, shadow ray or emission ray.  Media are refused above an optical depth of 1e6
#: (plugins/medium.py), so a path that gets here is stuck (a walk that cannot advance);
#: it is ended (its radiance so far kept) instead of hanging the render.
MAX_EVENTS = 10_000_000
#: Mitsuba's ray epsilon (1500 float32 ulps of 1): the scale of its spawn offsets.
RAY_EPSILON = 1500 * 2.0 ** -24
#: Spawn offsets the emitters' sphere is grown by (several null surfaces crossed).
SPAWN_MARGIN = 4
#: Share of a medium's mass the cone's sphere may leave out, times the point chance c
#: (the points and the free flights find it; c ≈ 0 for a dense core: its whole ball).
MASS_SLACK = 0.2


class EmissionSampling:
    """The emission-sampling methods of :class:`HypertextureVolpath`, bound into its
    class body (a nanobind-derived class cannot take a second base)."""

    def _cone(self, p):
        """(axis, cos θmax, p inside, pdf) of the cone from ``p`` around the emissive
        media's bounding sphere: uniform directions in it (all directions from inside)."""
        centre, radius = self._sphere
        d = centre - p
        dist2 = dr.squared_norm(d)
        inside = dist2 <= dr.square(radius)
        sin2 = dr.minimum(dr.square(radius) / dr.maximum(dist2, 1e-30), 1.0)
        cos_max = dr.safe_sqrt(1.0 - sin2)
        solid = 2.0 * dr.pi * sin2 / (1.0 + cos_max)            # 2π(1 − cos θmax)
        pdf = dr.select(inside, dr.inv_four_pi, dr.rcp(dr.maximum(solid, 1e-30)))
        return d * dr.rsqrt(dr.maximum(dist2, 1e-30)), cos_max, inside, pdf

    def _cone_pdf(self, p, wo):
        """Solid-angle density of the emission-sampling direction ``wo`` from ``p`` (the
        same function on both sides of the MIS)."""
        axis, cos_max, inside, pdf = self._cone(dr.detach(p))
        return dr.select(inside | (dr.dot(axis, dr.detach(wo)) >= cos_max), pdf, 0.0)

    def _collected_weight(self, prev_pdf, prev_p, d, x):
        """MIS weight of emission collected at ``x`` by the free flight from a vertex at
        ``prev_p`` that sampled direction ``d`` with density ``prev_pdf`` and also
        sampled emission (the other sides: :meth:`_sample_emission`)."""
        return self._mis(0, prev_p, d, x, prev_pdf)

    def _mis(self, strategy, y, wo, x, p_dir):
        """Power-heuristic weight of ``strategy`` (0: the BSDF/phase free flight, 1: the
        cone direction tracked, 2: the point) for emission at ``x`` reached from ``y``
        along ``wo``, every density in volume measure at x and times its strategy's
        expected number of samples per vertex (1 for the free flight and the cone, c for
        the point, drawn with probability c = :attr:`EmissionPoints.chance`):
        p₀ = p_dir(ω)·μ̄(x)/t², p₁ = p_cone(ω)·μ̄(x)/t² (tentative collisions have density
        μ̄ along a ray; the transmittance is left out, the same on both tracked sides),
        p₂ = c·p_points(x).  The same function on every side, so the weights sum to 1 at
        each x."""
        y, wo, p_dir = dr.detach(y), dr.detach(wo), dr.detach(p_dir)
        pdfs = [p_dir, self._cone_pdf(y, wo)]
        if dr.hint(self._points is None, mode="scalar"):
            own = pdfs[strategy]
            return _safe_ratio(dr.square(own), dr.square(pdfs[0]) + dr.square(pdfs[1]))
        x = dr.detach(x)
        scale = self._points.majorant(x) * dr.rcp(dr.maximum(dr.squared_norm(x - y), 1e-12))
        # the cone's sphere may leave out a little of the mass (emitter_sphere's
        # mass_fraction): its ray tracks up to the sphere's far side only
        cone = dr.select(dr.dot(x - y, wo) <= self._far(y, wo), pdfs[1], 0.0)
        pdfs = [pdfs[0] * scale, cone * scale, self._points.chance * self._points.pdf(x)]
        top = dr.maximum(dr.maximum(pdfs[0], pdfs[1]), pdfs[2])
        pdfs = [_safe_ratio(q, top) for q in pdfs]          # no overflow in the squares
        return _safe_ratio(dr.square(pdfs[strategy]),
                           dr.square(pdfs[0]) + dr.square(pdfs[1]) + dr.square(pdfs[2]))

    def _far(self, p, wo):
        """Distance from ``p`` along ``wo`` to the far side of the emitters' sphere (the
        end of the cone strategy's tracking)."""
        centre, radius = self._sphere
        perp = (centre - p) - dr.dot(centre - p, wo) * wo
        return dr.dot(centre - p, wo) + dr.safe_sqrt(dr.square(radius) - dr.squared_norm(perp))

    def _draw_cone(self, sampler, ref, active):
        """A direction ω uniform in the cone of the emitters' sphere from ``ref`` (all
        directions from inside it): (ω, distance to the sphere's far side, its pdf)."""
        axis, cos_max, inside, pdf = self._cone(ref.p)
        u = sampler.next_2d(active)
        local = dr.select(inside, mi.warp.square_to_uniform_sphere(u),
                          mi.warp.square_to_uniform_cone(u, cos_max))
        wo = dr.select(inside, local, mi.Frame3f(axis).to_world(local))
        return wo, self._far(ref.p, wo), pdf

    def _draw_point(self, sampler, ref, active):
        """With probability c (:attr:`EmissionPoints.chance`) a point x of the emitters
        drawn ∝ the per-cell bounds of σa·Le: (lanes that draw one and can use it, x,
        medium index k, p(x), ω towards x, distance).  The same sampler calls on every
        lane of ``active``, so a replay draws the same."""
        chosen = active & (sampler.next_1d(active) < self._points.chance)
        x, which, pdf_x = self._points.sample(sampler.next_1d(active),
                                              sampler.next_2d(active),
                                              sampler.next_1d(active), chosen)
        to_x = x - ref.p
        dist = dr.norm(to_x)
        chosen &= (pdf_x > 0.0) & (dist > 1e-6)
        return chosen, x, which, pdf_x, to_x * dr.rcp(dr.maximum(dist, 1e-12)), dist

    def _sample_emission(self, mode, scene, sampler, mei, si, bsdf, ctx, phase, phase_ctx,
                         on_medium, on_surface, medium, channel, β, L, δL):
        """Medium emission sampled from a scattering vertex: a direction ω uniform in the
        cone of the emitters' bounding sphere, ∫ T σa·Le along it by ratio tracking
        (:meth:`_emission_ray`), weighted f(ω)/p(ω); and with probability c a point x
        drawn ∝ the per-cell bounds of σa·Le, its transmittance T(y, x) by the same loop,
        f·T·σa·Le(x)/(c·t²·p(x)) (c ≈ 0 for a dense core, whose points are hidden: one
        tracked ray per vertex there).  Power heuristic (:meth:`_mis`) against each other
        and the BSDF/phase free flight that collects the same emission."""
        primal = mode == dr.ADMode.Primal
        active = on_medium | on_surface
        ref = _vertex(mei, si, on_medium, on_surface)
        replay_sampler = sampler if primal else sampler.clone()
        with dr.suspend_grad():
            wo, dist, pdf = self._draw_cone(sampler, ref, active)
        f, p_dir = self._scattering(bsdf, ctx, si, phase, phase_ctx, mei, wo, on_medium,
                                    on_surface)
        weight = f * dr.select(self._cone_pdf(ref.p, wo) > 0.0,
                               dr.rcp(dr.maximum(pdf, 1e-30)), 0.0)
        lanes = active & dr.any(dr.detach(weight) != 0.0) & dr.any(β != 0.0)
        ray = (scene, ref, si, on_surface, medium, channel, wo, dist)
        L, δL = self._strategy(mode, sampler, replay_sampler, ray, True, lanes, β * weight,
                               L, δL, lambda: self._draw_cone(replay_sampler, ref, active),
                               p_dir)
        if dr.hint(self._points is None, mode="scalar"):
            return L, δL

        # the point strategy, on the lanes that draw it
        with dr.suspend_grad():
            chosen, x, which, pdf_x, wo, dist = self._draw_point(sampler, ref, active)
        f, p_dir = self._scattering(bsdf, ctx, si, phase, phase_ctx, mei, wo, on_medium,
                                    on_surface)
        source = self._point_source(x, wo, ref, which, chosen)
        weight = f * source * self._mis(2, ref.p, wo, x, p_dir) * dr.rcp(
            dr.maximum(dr.square(dist) * pdf_x * self._points.chance, 1e-30))
        chosen &= dr.any(dr.detach(weight) != 0.0) & dr.any(β != 0.0)
        ray = (scene, ref, si, on_surface, medium, channel, wo, dist)
        return self._strategy(mode, sampler, replay_sampler, ray, False, chosen, β * weight,
                              L, δL, lambda: self._draw_point(replay_sampler, ref, active))

    def _strategy(self, mode, sampler, replay_sampler, ray, collect, lanes, factor, L, δL,
                  redraw, p_dir=None):
        """One strategy's contribution ``factor`` × its emission ray's estimate (the
        collected emission with ``collect``, else the transmittance) on ``lanes``: added
        to L in the primal, taken off it in a replay (where L is the radiance still to
        come), whose sample is then drawn again as is (``redraw``) and whose ray and
        factor propagate their derivatives.  ``ray`` = (scene, ref, si, on_surface,
        medium, channel, ω, distance)."""
        primal = mode == dr.ADMode.Primal
        scene, ref, si, *rest = ray
        with dr.suspend_grad():
            collected, tr, _ = self._emission_ray(dr.ADMode.Primal, scene, sampler, ref, si,
                                                  *rest, collect, lanes, p_dir=p_dir)
        estimate = collected if collect else tr
        contrib = dr.select(lanes, factor * estimate, 0.0)
        L[lanes] += dr.detach(contrib if primal else -contrib)
        if dr.hint(not primal, mode="scalar"):
            redraw()                                              # replayed as is
            _, _, δ = self._emission_ray(mode, scene, replay_sampler, ref, si, *rest,
                                         collect, lanes, adjoint=dr.detach(factor),
                                         total=estimate, δL=δL, p_dir=p_dir)
            δL += δ
            if dr.hint(dr.grad_enabled(contrib), mode="scalar"):
                δL = self._propagate(mode, δL, contrib)
        return L, δL

    @staticmethod
    def _scattering(bsdf, ctx, si, phase, phase_ctx, mei, wo, on_medium, on_surface):
        """(f, detached pdf) of scattering towards ``wo``: the BSDF on surface lanes,
        the phase function on medium lanes."""
        bsdf_val, bsdf_pdf = bsdf.eval_pdf(ctx, si, si.to_local(wo), on_surface)
        phase_val, phase_pdf = phase.eval_pdf(phase_ctx, mei, wo, on_medium)
        return (dr.select(on_surface, bsdf_val, phase_val),
                dr.detach(dr.select(on_surface, bsdf_pdf, phase_pdf)))

    def _point_source(self, x, wo, ref, which, active):
        """σa·Le at the drawn points ``x``, from the medium whose cell was drawn."""
        mei_x = dr.zeros(mi.MediumInteraction3f)
        mei_x.p, mei_x.wi, mei_x.time = x, -wo, ref.time
        mei_x.wavelengths = ref.wavelengths
        mei_x.sh_frame = mi.Frame3f(mei_x.wi)
        source = mi.Spectrum(0.0)
        for k, m in enumerate(self._points.media):
            lanes = active & (which == k)
            sigma_s, _, sigma_t, le = m.collision_coefficients(mei_x, lanes)
            source[lanes] = mi.Spectrum(dr.maximum(sigma_t - sigma_s, 0.0) * le)
        return source

    @dr.syntax
    def _emission_ray(self, mode, scene, sampler, ref, si, on_surface, medium, channel,
                      wo, dist, collect, active, adjoint=None, total=None, δL=None,
                      p_dir=None):
        """Ratio tracking along ``wo`` from ``ref`` over ``dist`` through every medium
        and null surface, stopped by any other surface; Russian roulette once the
        transmittance is below 0.1.  With ``collect`` (the cone strategy) it gathers
        ∫ T(t) σa·Le(t) dt: σa·Le/σ̄ at each tentative collision in an emissive medium,
        times the transmittance so far and the MIS weight there; on the others (the point
        strategy) only the transmittance T(ref, ref + dist·wo).  ``collect`` is a Python
        bool: the point strategy's loop traces no emission.  Returns (the collected
        estimate, the transmittance, both detached; tangent).  In the replay (``adjoint``
        = the contribution's factor, ``total`` = the primal estimate: the collected one
        or the transmittance), the derivatives of the collected terms and of the
        transmittance factors (times what is found after them) are propagated."""
        primal = mode == dr.ADMode.Primal
        active = mi.Bool(active)
        medium = dr.select(active, medium, dr.zeros(mi.MediumPtr))
        medium[on_surface & si.is_medium_transition()] = si.target_medium(wo)
        ray = ref.spawn_ray(wo)
        max_dist = mi.Float(dist)
        active &= max_dist > 0.0
        travelled = mi.Float(0.0)
        si_s = dr.zeros(mi.SurfaceInteraction3f)
        needs_intersection = mi.Bool(True)
        transmittance = mi.Spectrum(1.0)
        collected = mi.Spectrum(0.0)
        remaining_L = mi.Spectrum(0.0 if total is None else total)
        tangent = mi.Spectrum(0.0)
        events = mi.UInt32(0)
        while dr.hint(active, label=f"{NAME} emission ray ({mode.name})",
                      exclude=[scene, self]):
            remaining, active, events, needs_intersection, in_medium, on_surf = \
                segment_start(scene, ray, max_dist, travelled, si_s, needs_intersection,
                              events, active, medium)

            mei_s, w, homog, source = self._medium_step(
                medium, ray, si_s, sampler.next_1d(in_medium), channel, in_medium,
                emission=collect)
            collided = in_medium & mei_s.is_valid()
            if dr.hint(collect, mode="scalar"):
                # emission at the tentative collision: T·σa·Le/σ̄, MIS-weighted there
                mis = self._mis(1, ref.p, wo, mei_s.p, p_dir)
                term = dr.select(collided, w * source * mis, 0.0)
                collected += transmittance * dr.detach(term)
                if dr.hint(not primal, mode="scalar"):
                    remaining_L -= transmittance * dr.detach(term)
                    if dr.hint(dr.grad_enabled(term), mode="scalar"):
                        tangent = self._propagate(mode, tangent,
                                                  adjoint * transmittance * term, δL)
            multiplier = dr.select(collided, w * mei_s.sigma_n, w)
            if dr.hint(self._homogeneous, mode="scalar"):
                multiplier[homog] = self._homogeneous_transmittance(
                    medium, mei_s, si_s, dr.minimum(remaining, si_s.t), homog)
                collided &= ~homog
            escaped = in_medium & ~collided
            on_surf |= escaped
            on_surf &= si_s.is_valid() & (si_s.t < remaining)
            bsdf = si_s.bsdf(ray)
            multiplier[on_surf] *= bsdf.eval_null_transmission(si_s, on_surf)
            if dr.hint(not primal and dr.grad_enabled(multiplier), mode="scalar"):
                lanes = (on_surf | collided | escaped) & (multiplier > 0.0)
                x = multiplier * dr.detach(dr.select(lanes, adjoint * remaining_L
                                                     / multiplier, 0.0))
                tangent = self._propagate(mode, tangent, x, δL)
            transmittance *= dr.detach(multiplier)

            # Russian roulette on a faint transmittance (unbiased: survivors are rescaled)
            faint = active & (dr.max(transmittance) < 0.1)
            q = dr.minimum(dr.max(transmittance) * 10.0, 1.0)
            survive = sampler.next_1d(faint) < q
            transmittance[faint] = dr.select(survive, transmittance / dr.maximum(q, 1e-30), 0.0)
            remaining_L[faint] = dr.select(survive, remaining_L, 0.0)

            ray.o[collided] = dr.detach(mei_s.p)
            si_s.t[collided] = dr.detach(si_s.t - mei_s.t)
            ray[on_surf] = dr.detach(si_s.spawn_ray(mi.Vector3f(ray.d)))
            needs_intersection |= on_surf
            active &= (collided | on_surf) & dr.any(transmittance != 0.0)
            travelled[active] += dr.select(collided, mei_s.t, si_s.t)
            medium[on_surf & si_s.is_medium_transition()] = si_s.target_medium(ray.d)
        return dr.detach(collected), dr.detach(transmittance), tangent


def emitter_sphere(media, grid=True, mass_fraction=0.0):
    """The sphere of the cone strategy: per medium the smaller of the ball around its
    majorant grid's cells with μ̄ > 0 (padded by half a cell diagonal; its bounds' ball
    where it has no grid) and its field's proved ball
    (:meth:`FieldBase.support_sphere`), then the ball around those.  With
    ``mass_fraction`` ε > 0 (a point strategy and the free flights find the rest) the
    grid's ball may leave out up to ε of the medium's cell mass Σ μ̄·V: the ball around
    the mass centroid holding the rest, a narrower cone for a flame whose mass sits in
    its core.  Grown by a few of Mitsuba's spawn offsets."""
    balls = [b for b in (medium_sphere(m, grid, mass_fraction) for m in media)
             if b is not None]
    if not balls:                               # nothing can emit: a tiny sphere
        return np.zeros(3), 1e-6
    lo = np.min([c - r for c, r in balls], axis=0)
    hi = np.max([c + r for c, r in balls], axis=0)
    centre = 0.5 * (lo + hi)
    radius = max(float(np.linalg.norm(c - centre)) + r for c, r in balls)
    # rays leave surfaces offset by up to (1 + max|p|)·RayEpsilon along the normal, so a
    # free flight through null surfaces runs beside the line from its vertex: a cone that
    # fits the emitter exactly would miss emission those rays find (MIS weight 1 where
    # the cone's should share it: rare, large spikes at the silhouette)
    spawn = SPAWN_MARGIN * RAY_EPSILON * (1.0 + float(np.max(np.abs(centre))) + radius)
    return centre, radius * 1.0001 + spawn + 1e-6


def medium_sphere(m, grid=True, mass_fraction=0.0):
    """(centre, radius) of a ball holding {σt > 0} of one field medium, or all but
    ``mass_fraction`` of its grid's mass (see :func:`emitter_sphere`); None where its
    majorant grid is all zero."""
    grid_of = getattr(m, "majorant_grid", None) if grid else None
    g = grid_of() if callable(grid_of) else None
    if g is None:
        lo, hi = (np.asarray(a, dtype=np.float64) for a in m.bbox_arrays)
        best = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    else:
        nx, ny, nz = g.resolution
        values = np.array(g.values.array).reshape(nz, ny, nx)
        iz, iy, ix = np.nonzero(values > 0)
        if len(ix) == 0:
            return None
        lo, hi = (np.asarray(a, dtype=np.float64) for a in g.bbox_arrays)
        size = (hi - lo) / np.array([nx, ny, nz])
        cells = np.stack([ix, iy, iz], axis=1)
        centres = lo + (cells + 0.5) * size
        half = 0.5 * float(np.linalg.norm(size))
        centre = lo + 0.5 * (cells.min(axis=0) + cells.max(axis=0) + 1) * size
        best = centre, float(np.max(np.linalg.norm(centres - centre, axis=1))) + half
        if mass_fraction > 0:
            mass = values[iz, iy, ix].astype(np.float64)
            core = (centres * mass[:, None]).sum(axis=0) / mass.sum()
            reach = np.linalg.norm(centres - core, axis=1) + half
            order = np.argsort(reach)
            kept = np.cumsum(mass[order]) / mass.sum()
            radius = float(reach[order][np.searchsorted(kept, 1.0 - mass_fraction)
                                        .clip(0, len(order) - 1)])
            if radius < best[1]:
                best = core, radius
    support = getattr(m, "support_arrays", None)
    if support is not None and support[1] < best[1]:
        best = np.asarray(support[0], dtype=np.float64), float(support[1])
    return best


def _safe_ratio(a, b):
    return dr.select(b > 0.0, a / dr.select(b > 0.0, b, 1.0), 0.0)


def _vertex(mei, si, on_medium, on_surface):
    """The scattering vertex the emission strategies start from (detached): the medium
    interaction on medium lanes, the surface interaction on surface lanes."""
    ref = dr.zeros(mi.Interaction3f)
    ref[on_medium] = dr.detach(mei)
    ref[on_surface] = dr.detach(si)
    return ref


def segment_start(scene, ray, max_dist, travelled, si_s, needs_intersection, events,
                  active, medium):
    """The top of one iteration of a shadow or emission ray's loop (both trace the same
    segment walk): the ray's remaining length as its ``maxt``, the event cap
    :data:`MAX_EVENTS`, the next surface into ``si_s`` where the previous step asked for
    it.  Returns (remaining, active, events, needs_intersection, lanes in a medium,
    lanes on a surface)."""
    remaining = max_dist - travelled
    ray.maxt = dr.detach(remaining)
    active = active & (remaining > 0.0) & (events < MAX_EVENTS)
    events = events + 1
    needs = needs_intersection & active
    si_s[needs] = scene.ray_intersect(ray, needs)
    in_medium = active & (medium != None)  # noqa: E711 (a MediumPtr array)
    return remaining, active, events, needs & False, in_medium, active & ~in_medium
