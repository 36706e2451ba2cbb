"""The ``hypertexture_volpath`` integrator: null-scattering volumetric path tracing with
medium emission, differentiable by path replay in reverse and forward mode."""

from __future__ import annotations

import contextlib

import drjit as dr
import mitsuba as mi

from ..tracking import (EmissionPoints, channel_value, field_step, real_probability,
                        track_real, track_transmittance)
from ..validation import read
from ._emission_sampling import (MASS_SLACK, MAX_EVENTS, EmissionSampling, emitter_sphere,
                                 segment_start)
from ._in_scatter import InScatter

NAME = "hypertexture_volpath"

#: Ratio tracking ends a shadow ray once its transmittance is below e^-50 (the fast
#: path of an optically thick medium: what is left cannot add more than 2e-22 · Le).
OPAQUE_TRANSMITTANCE = 1.9e-22
#: Default ``null_margin``: 0, the tight majorant (an optically thick emitter shows Le
#: without noise).  ``mi_hypertex.fit`` sets 0.2 while it fits (``FIT_NULL_MARGIN``):
#: field media tracked against their majorant raised by 1/(1 − m), detached
#: (:func:`mi_hypertex.tracking.field_step`), bounded-variance derivatives through null
#: collisions for 1/(1 − m) = 1.25× the tentative collisions.
NULL_MARGIN = 0.0


class HypertextureVolpath(mi.ad.integrators.common.RBIntegrator):
    r"""
    Emissive volumetric path tracer (:monosp:`hypertexture_volpath`)
    -----------------------------------------------------------------

    A volumetric path tracer in the style of Mitsuba's ``volpath``/``prbvolpath`` that
    also renders the emission of ``hypertexture`` and ``hypertexture_blend`` media
    (fire), with derivatives by path replay (Vicini et al. 2021) in **both** reverse
    mode (``render_backward``, ``dr.backward`` of ``mi.render``) and forward mode
    (``render_forward``: Jacobian columns for fitting; ``prbvolpath`` has none).

    .. pluginparameters::

     * - max_depth
       - |int|
       - Longest path (−1: unbounded; 1: emitters and medium emission seen directly,
         2: plus single scattering, …). (Default: 6)
     * - rr_depth
       - |int|
       - Depth from which Russian roulette may end paths (≥ 1). (Default: 5)
     * - hide_emitters
       - |bool|
       - Hide directly visible emitters (medium emission stays visible). (Default: false)
     * - majorant_grid
       - |bool|
       - Track field media through their majorant grids (per-cell proved bounds of
         σt, the medium's ``majorant_resolution``; long steps through empty space);
         false: one global majorant ``density`` (for comparisons and benchmarks).
         (Default: true)
     * - emission_sampling
       - |bool|
       - Sample the emission of emissive media from every vertex that does next-event
         estimation (fire lights surfaces and other media); false: emission is found
         only by the paths' free flights. (Default: true)
     * - emission_points
       - |bool|
       - With emission_sampling: add the point strategy to the cone strategy (drawn at
         a vertex with probability c from the share of its mass a vertex outside can
         see: ≈ 1 for a thin flame, ≈ 0 for a dense core). (Default: true)
     * - one_walk
       - |bool|
       - In ``render`` (a primal image), track each non-emissive field medium's null
         collisions in one walk of its majorant grid (same estimator, other random
         numbers than path replay); false: one integrator event per tentative
         collision, the random numbers ``render_forward``/``render_backward`` replay
         (what a fit with common random numbers needs). (Default: true)
     * - null_margin
       - |float|
       - In [0, 0.9]: field media are tracked against their majorant raised by
         1/(1 − null_margin) and detached, so every tentative collision is null with
         probability ≥ null_margin: the derivatives of α, density and noise parameters
         through null collisions have bounded variance (on the fuzzy ball: 31× less
         variance for density, 1.5× for α, 1.1× for amplitude, README fitting section)
         for 1/(1 − m) more collisions; 0: the tight,
         attached majorant (density's derivative through the majorant, unbounded
         variance where σt reaches it; noise-free optically thick emitters).
         ``mi_hypertex.fit`` uses 0.2 while it fits unless the scene sets it.
         Set 0.2 for your own ``render_forward``/``render_backward`` of media.
         (Default: 0)
     * - derivative_nee
       - |bool|
       - In derivative replays (``render_forward``/``render_backward``): estimate the
         direct-light part of ∂σs·Ls at every tentative collision in field media with
         its own next-event estimate (its own random numbers: the primal and its
         paths are unchanged) and take it off the real collisions' score ∂σs/σs,
         whose variance diverges at the thin edge of a profile
         (:mod:`mi_hypertex.plugins._in_scatter`; fuzzy ball: 9.8× less variance for
         α, 12× for noise amplitude).  The columns of a fit's Jacobian share these
         estimates (computed by the first column whose σs depends on its parameter:
         ``_in_scatter.DirectCache``).  Plain renders do not trace it.
         (Default: true)

    Estimators.

    - *Free flights*: delta tracking against a majorant σ̄ (null scattering): a tentative
      collision is real with probability mean(σt/σ̄), null otherwise.  Field media are
      tracked by :func:`mi_hypertex.tracking.field_step` through the medium's majorant
      grid (``drjit.dda``; the global majorant ``density`` where the medium has none,
      ``majorant_resolution`` 0, or ``majorant_grid`` is false); Mitsuba's own media
      (``homogeneous``, ``heterogeneous``) by their ``sample_interaction``.  In a plain
      render (``mi.render``; not in path replay) a non-emissive field medium takes all
      its null collisions inside one tracking loop through its grid
      (``tracking.track_real``, and ``track_transmittance`` for shadow rays): the same
      estimator, without a loop iteration of the integrator per null collision; the
      shadow rays' ratio tracking plays Russian roulette once T < 0.05
      (``tracking.ROULETTE``: unbiased, a variance of at most T·(0.05 − T) added).
    - *Medium emission*: the source term σa·Le (σa = σt − σs) is collected at *every*
      tentative collision, real or null, with weight β·σa·Le/σ̄: the collision estimator
      of ∫ T̄(t) σa Le dt, unbiased for any majorant (as pbrt-v4).  An optically thick
      emitter shows Le.  One field evaluation per tentative collision gives the
      coefficients and Le together (``collision_coefficients``).
    - *Emission sampling* (``emission_sampling``) at every next-event vertex: a
      direction uniform in the cone of a sphere around the emitters (their majorant
      cells with μ̄ > 0 or their fields' proved balls, whichever is smaller), ∫ T σa·Le
      along it by ratio tracking (:meth:`_emission_ray`); and with probability c a point
      drawn ∝ per-cell bounds μ̄·E of σa·Le (:class:`~mi_hypertex.tracking.EmissionPoints`)
      with a ratio-tracked shadow ray.  Three-way power heuristic in volume measure at the
      emission point against the free flight's own collection (:meth:`_mis`).
    - *Next-event estimation* at surfaces (smooth BSDFs) and at real medium collisions,
      with ratio tracking (∏ σn/σ̄) through every medium and null surface, combined
      with BSDF/phase sampling by the power heuristic, as ``volpath`` does.  A shadow
      segment that ends on an opaque surface (null transmission 0) is not tracked
      through its media: its transmittance is 0 either way.
    - Surfaces with any BSDF and area/point/environment emitters; media are entered and
      left through shapes' ``interior``/``exterior``; the sensor's ``medium`` is used.

    Derivatives: detached sampling (σt, σs, albedo, emission, phase, BSDF and emitter
    values are differentiated; sampling decisions are not).  Field media are tracked
    against their majorant raised by 1/(1 − ``null_margin``) and detached (a
    differential-tracking majorant: every tentative collision may be null, so the
    derivative of σn = σ̄ − σt reaches ``density``, α and the noise parameters with
    bounded variance; :func:`mi_hypertex.tracking.field_step`); with ``null_margin`` 0
    the tight majorant keeps its own derivative in the free-flight weights instead.  Not
    differentiable: shape and geometry parameters (no reparameterisation: use ``prb_projective``
    for visibility), ideal specular parameters.  Not supported: polarised variants, AOVs.

    Python media methods are not callable through Mitsuba's ``MediumPtr``: at trace
    time the integrator collects the scene's field media (from shapes and sensors) and
    dispatches per medium by masking lanes, so a scene pays only for the media it has,
    and a scene without emission traces no emission code.

    .. code-block:: python

        {'type': 'hypertexture_volpath', 'max_depth': 8, 'rr_depth': 5}
    """

    # emission sampling (plugins/_emission_sampling.py) and the in-scattering derivative
    # of path replay (plugins/_in_scatter.py): their methods are copied onto this class
    # below (nanobind classes take no mixin base)

    def __init__(self, props: mi.Properties):
        read(props, NAME, "max_depth", 6)
        read(props, NAME, "rr_depth", 5)
        self.use_majorant_grid = read(props, NAME, "majorant_grid", True)
        self.emission_sampling = read(props, NAME, "emission_sampling", True)
        self.emission_points = read(props, NAME, "emission_points", True)
        self.one_walk = read(props, NAME, "one_walk", True)
        self.null_margin = float(read(props, NAME, "null_margin", NULL_MARGIN))
        self.null_margin_given = "null_margin" in props     # else a fit sets its own
        self.derivative_nee = read(props, NAME, "derivative_nee", True)
        super().__init__(props)
        self._sensor_medium = None
        self._plain = False          # inside render(): a primal image, no path replay
        #: the shadow rays' roulette threshold (None: tracking.ROULETTE); 0 in the
        #: derivative-NEE transmittance estimates (plugins/_in_scatter.py): derivative
        #: renders keep the estimator they had.  (With the roulette there,
        #: test_derivative_nee_is_unbiased failed: its two sides, ≈ 3.0 against ≈ 5.2,
        #: were already 2.2 apart for an allowance of 2.6 before the roulette; the
        #: roulette did not move that side's mean: 3.226 ± 0.19 against 3.221 ± 0.19
        #: at 16 other seeds.)
        self._roulette = None
        #: the derivative-NEE estimates of one primal pass, shared by its replays
        #: (plugins/_in_scatter.py, DirectCache; set by mi_hypertex.fit.objective)
        self._direct_cache = None
        #: the scene whose media this render() collected before Mitsuba's trace
        #: began (None: sample() collects them)
        self._media_ready = None

    def render(self, scene, sensor=0, *args, **kwargs):
        # A plain render takes each non-emissive field medium's null collisions inside one
        # tracking loop (tracking.track_real / track_transmittance: the same estimator,
        # other random numbers) unless one_walk is false; path replay
        # (render_forward/backward, the fit's replayed columns) keeps one event per
        # tentative collision, which its primal pass must reproduce.
        with self.primal_render(scene, sensor):
            return super().render(scene, sensor, *args, **kwargs)

    @contextlib.contextmanager
    def primal_render(self, scene=None, sensor=0):
        """Inside: ``sample`` in primal mode is ``render``'s (one_walk as set), for a
        caller that runs render's passes itself (mi_hypertex.fit.render_reference); with
        ``scene``, its media are collected first (:meth:`media_prepared`)."""
        self._plain = self.one_walk
        try:
            if scene is None:
                yield
            else:
                with self.media_prepared(scene, sensor):
                    yield
        finally:
            self._plain = False

    @contextlib.contextmanager
    def media_prepared(self, scene, sensor):
        """Collect the scene's media and build (or refresh) their majorant grids and
        emission tables before Mitsuba traces the sampler and the camera rays, so that
        the build's evaluations fall before the render's trace, not inside it.  (Built
        inside :meth:`sample`, after ``prepare`` and ``sample_rays``, a first render's
        grid build evaluated kernels in the middle of the trace: Dr.Jit's value
        numbering does not merge literals across an evaluation, so that render's kernel
        held a few literals twice, a kernel of its own that no later render reuses: one
        more compile, ~1 s on the cotton torus.)  :meth:`sample` then skips the
        collection within this render.  (render_forward / render_backward stay
        Mitsuba's: the fit recognises a path-replay integrator by them, and splits them
        itself, calling :meth:`sample`, which then collects the media; its primal pass
        wraps itself in this, ``mi_hypertex.fit.objective._primal_pass``.)"""
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        self._sensor_medium = sensor.get_medium()
        self._collect_media(scene)
        self._media_ready = scene
        try:
            yield
        finally:
            self._media_ready = None

    # -- Mitsuba interface -----------------------------------------------------------
    def sample_rays(self, scene, sensor, sampler):
        self._sensor_medium = sensor.get_medium()        # the camera may sit in a medium
        return super().sample_rays(scene, sensor, sampler)

    @dr.syntax
    def sample(self, mode, scene, sampler, ray, δL, state_in, active, **kwargs):
        if dr.hint(self._media_ready is not scene, mode="scalar"):   # (no render() around)
            self._collect_media(scene)
        primal = mode == dr.ADMode.Primal
        ctx = mi.BSDFContext()

        ray = mi.Ray3f(dr.detach(ray))
        L = mi.Spectrum(0 if primal else state_in)      # radiance (remaining, in replay)
        δL = mi.Spectrum(δL if δL is not None else 0)   # adjoint / tangent radiance
        β = mi.Spectrum(1)                              # path throughput
        η = mi.Float(1)
        active = mi.Bool(active)
        depth = mi.UInt32(0)
        si = dr.zeros(mi.SurfaceInteraction3f)
        needs_intersection = mi.Bool(True)
        prev_event = dr.zeros(mi.Interaction3f)         # last real scattering vertex
        prev_pdf = mi.Float(1.0)                        # its directional sampling pdf
        specular_chain = mi.Bool(True)
        em_nee = mi.Bool(False)                         # last vertex sampled medium emission
        valid_ray = mi.Bool(False)
        medium = dr.zeros(mi.MediumPtr)
        if dr.hint(self._sensor_medium is not None, mode="scalar"):
            medium = dr.select(active, mi.MediumPtr(self._sensor_medium), medium)
        channel = mi.UInt32(0)
        if dr.hint(mi.is_rgb, mode="scalar"):           # channel that drives free flights
            channel = mi.UInt32(dr.minimum(3 * sampler.next_1d(active), 2))

        # derivative replays: the direct part of ∂σs·Ls at every tentative collision
        # (plugins/_in_scatter.py), from a generator of its own; the last real vertex's
        # field medium, for the score taken off the emitter its phase ray hits
        direct = not primal and self.derivative_nee and len(self._field) > 0
        score_rng = self._score_rng(sampler, dr.width(ray)) if direct else None
        prev_field = dr.zeros(mi.MediumPtr) if direct else None
        # forward mode: that vertex's score ∂σs/σs as a value, taken at the collision
        # (the adjoint replay evaluates σs there again: _vertex_score)
        forward = mode == dr.ADMode.Forward
        prev_score = mi.Spectrum(0.0) if direct and forward else None
        # the derivative-NEE estimates kept between one primal's replays (DirectCache)
        direct_slot = mi.UInt32(0) if direct else None
        lane = dr.arange(mi.UInt32, dr.width(ray)) if direct else None

        events = mi.UInt32(0)
        while dr.hint(active, label=f"{NAME} ({mode.name})", exclude=[scene, self]):
            active &= dr.any(β != 0.0) & (events < MAX_EVENTS)
            events += 1

            # ---------------------- Russian roulette ----------------------------------
            q = dr.minimum(dr.max(β) * dr.square(η), 0.99)
            rr = depth > self.rr_depth
            active &= (sampler.next_1d(active) < q) | ~rr
            β[rr] = β * dr.rcp(q)

            in_medium = active & (medium != None)
            on_surface = active & ~in_medium

            with dr.resume_grad(when=not primal):
                intersect = needs_intersection & in_medium
                si[intersect] = scene.ray_intersect(ray, intersect)
                needs_intersection &= ~in_medium

                # ---------------------- free flight -----------------------------------
                emissive = len(self._emissive) > 0
                mei, w, _, source = self._medium_step(
                    medium, ray, si, sampler.next_1d(in_medium), channel, in_medium,
                    emission=emissive, inner="real" if primal and self._plain else None,
                    sampler=sampler)
                collided = in_medium & mei.is_valid()
                escaped = in_medium & ~collided
                if dr.hint(direct, mode="scalar"):
                    δL, direct_slot = self._in_scatter_direct(
                        mode, scene, score_rng, mei, si, medium, channel, β, w, collided,
                        depth, δL, lane, direct_slot)

                # ---------------------- medium emission σa·Le -------------------------
                if dr.hint(emissive, mode="scalar"):
                    emitted = β * w * source
                    if dr.hint(self._sphere is not None, mode="scalar"):   # MIS vs sampling
                        emitted *= dr.select(em_nee, self._collected_weight(
                            prev_pdf, prev_event.p, ray.d, mei.p), 1.0)
                    L[collided] += dr.detach(emitted if primal else -emitted)
                    if dr.hint(not primal, mode="scalar"):
                        δL = self._propagate(mode, δL, emitted)

                # ---------------------- real or null collision ------------------------
                p_real = real_probability(mei)
                null = collided & (sampler.next_1d(collided) >= p_real)
                real = collided & ~null
                w[null] *= mei.sigma_n / dr.detach(1.0 - p_real)
                depth[real] += 1
                prev_event[real] = dr.detach(mei)
                active &= depth < self.max_depth
                real &= active
                ray.o[null] = dr.detach(mei.p)
                si.t[null] = si.t - dr.detach(mei.t)
                w[real] *= mei.sigma_s / dr.detach(p_real)
                if dr.hint(direct, mode="scalar"):
                    prev_field[real] = dr.select(self._field_lanes(medium, real),
                                                 mei.medium, dr.zeros(mi.MediumPtr))
                    if dr.hint(forward, mode="scalar"):
                        prev_score[real] = self._collision_score(
                            mei, self._field_lanes(medium, real))
                β *= dr.detach(w)
                if dr.hint(not primal and dr.grad_enabled(w), mode="scalar"):
                    Lo = dr.detach(dr.select(in_medium, L / dr.maximum(1e-8, w), 0.0))
                    δL = self._propagate(mode, δL, w * Lo)
                mei = dr.detach(mei)
                phase_ctx = mi.PhaseFunctionContext(sampler)
                phase = mei.medium.phase_function()
                phase[~real] = dr.zeros(mi.PhaseFunctionPtr)

                # ---------------------- surfaces and emitters -------------------------
                on_surface |= escaped
                intersect = on_surface & needs_intersection
                si[intersect] = scene.ray_intersect(ray, intersect)
                if dr.hint(self.hide_emitters, mode="scalar"):
                    skip = si.is_valid() & (si.shape.emitter() != None) & (depth == 0) \
                        & intersect
                    pi = self.skip_area_emitters(scene, si.spawn_ray(ray.d), True, skip)
                    si[skip] = pi.compute_surface_interaction(ray, mi.RayFlags.All, skip)

                count_direct = (on_surface & (depth == 0)) | specular_chain
                emitter = si.emitter(scene)
                active_e = on_surface & (emitter != None) \
                    & ~((depth == 0) & self.hide_emitters)
                ds = mi.DirectionSample3f(scene, si, prev_event)
                em_pdf = scene.pdf_emitter_direction(prev_event, ds, active_e & ~count_direct)
                Le = emitter.eval(si, active_e)
                contrib = dr.select(count_direct, β * Le,
                                    β * _mis_weight(prev_pdf, em_pdf) * Le)
                L[active_e] += dr.detach(contrib if primal else -contrib)
                if dr.hint(not primal and dr.grad_enabled(contrib), mode="scalar"):
                    δL = self._propagate(mode, δL, dr.select(active_e, contrib, 0.0))
                if dr.hint(direct, mode="scalar"):     # the last real vertex's direct light
                    hit = active_e & (prev_field != None)
                    score = prev_score if forward else \
                        self._vertex_score(prev_field, prev_event, hit)
                    δL = self._drop_direct(mode, δL, score, contrib, hit)

                on_surface &= si.is_valid()
                bsdf = si.bsdf(ray)

                # ---------------------- next-event estimation -------------------------
                nee_surface = on_surface & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth) \
                    & (depth + 1 < self.max_depth)
                nee_medium = real & mei.medium.use_emitter_sampling()
                specular_chain &= ~real
                specular_chain |= real & ~nee_medium
                nee = nee_surface | nee_medium
                nee_sampler = sampler if primal or forward else sampler.clone()
                em_val, ds = self._emitter_sample(scene, sampler, mei, si, nee_medium,
                                                  nee_surface, nee)
                if dr.hint(forward, mode="scalar"):
                    # forward mode: one shadow ray gives the transmittance and the sum
                    # of its factors' log-derivatives (the tangent is contrib · Σ ∂m/m)
                    tr, tr_score = self._visibility(
                        mode, scene, sampler, mei, si, ds, nee_surface, medium, channel,
                        nee, adjoint=mi.Spectrum(1.0))
                else:
                    with dr.suspend_grad():    # visibility: detached, replayed below
                        tr, _ = self._visibility(
                            dr.ADMode.Primal, scene, sampler, mei, si, ds, nee_surface,
                            medium, channel, nee)
                em_val *= tr
                bsdf_val, bsdf_pdf = bsdf.eval_pdf(ctx, si, si.to_local(ds.d), nee_surface)
                phase_val, phase_pdf = phase.eval_pdf(phase_ctx, mei, ds.d, nee_medium)
                nee_weight = dr.select(nee_surface, bsdf_val, phase_val)
                nee_pdf = dr.select(ds.delta, 0.0, dr.select(nee_surface, bsdf_pdf, phase_pdf))
                contrib = β * nee_weight * _mis_weight(ds.pdf, nee_pdf) * em_val
                L[nee] += dr.detach(contrib if primal else -contrib)
                if dr.hint(direct, mode="scalar"):     # this vertex's direct light
                    score = prev_score if forward else \
                        self._vertex_score(prev_field, prev_event, nee_medium)
                    δL = self._drop_direct(mode, δL, score, contrib, nee_medium)
                if dr.hint(forward, mode="scalar"):
                    δL += dr.detach(dr.select(nee, contrib, 0.0)) * tr_score
                if dr.hint(not primal, mode="scalar"):
                    if dr.hint(not forward, mode="scalar"):    # adjoint: a second ray
                        nee_sampler.next_2d(nee)    # the emitter sample, replayed as is
                        _, δ_tr = self._visibility(
                            mode, scene, nee_sampler, mei, si, ds, nee_surface, medium,
                            channel, nee, adjoint=dr.detach(contrib), δL=δL)
                        δL += δ_tr
                    if dr.hint(dr.grad_enabled(contrib), mode="scalar"):
                        δL = self._propagate(mode, δL, dr.select(nee, contrib, 0.0))

                # ---------------------- emission sampling (emissive media) ------------
                if dr.hint(self._sphere is not None, mode="scalar"):
                    L, δL = self._sample_emission(mode, scene, sampler, mei, si, bsdf, ctx,
                                                  phase, phase_ctx, nee_medium, nee_surface,
                                                  medium, channel, β, L, δL)
                    em_nee[real] = nee_medium

                # ---------------------- phase function sampling -----------------------
                valid_ray |= real
                with dr.suspend_grad():
                    wo, phase_weight, phase_pdf = phase.sample(
                        phase_ctx, mei, sampler.next_1d(real), sampler.next_2d(real), real)
                real &= phase_pdf > 0.0
                phase_eval, _ = phase.eval_pdf(phase_ctx, mei, wo, real)
                if dr.hint(not primal and dr.grad_enabled(phase_eval), mode="scalar"):
                    Lo = dr.detach(dr.select(real, L / dr.maximum(1e-8, phase_eval), 0.0))
                    δL = self._propagate(mode, δL, phase_eval * Lo)
                β[real] *= phase_weight
                ray[real] = mei.spawn_ray(wo)
                needs_intersection |= real
                prev_pdf[real] = phase_pdf

                # ---------------------- BSDF sampling ---------------------------------
                with dr.suspend_grad():
                    bs, bsdf_weight = bsdf.sample(ctx, si, sampler.next_1d(on_surface),
                                                  sampler.next_2d(on_surface), on_surface)
                    on_surface &= bs.pdf > 0
                bsdf_eval = bsdf.eval(ctx, si, bs.wo, on_surface)
                if dr.hint(not primal and dr.grad_enabled(bsdf_eval), mode="scalar"):
                    Lo = dr.detach(dr.select(on_surface, L / dr.maximum(1e-8, bsdf_eval), 0.0))
                    δL = self._propagate(mode, δL, bsdf_eval * Lo)
                β[on_surface] *= bsdf_weight
                η[on_surface] *= bs.eta
                ray[on_surface] = si.spawn_ray(si.to_world(bs.wo))
                needs_intersection |= on_surface
                non_null = on_surface & ~mi.has_flag(bs.sampled_type, mi.BSDFFlags.Null)
                depth[non_null] += 1
                prev_event[non_null] = si
                if dr.hint(direct, mode="scalar"):
                    prev_field[non_null] = dr.zeros(mi.MediumPtr)
                prev_pdf[non_null] = bs.pdf
                em_nee[non_null] = nee_surface
                valid_ray |= non_null
                specular_chain |= non_null & mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
                specular_chain &= ~(on_surface & mi.has_flag(bs.sampled_type,
                                                             mi.BSDFFlags.Smooth))
                transition = on_surface & si.is_medium_transition()
                medium[transition] = si.target_medium(ray.d)
                active &= on_surface | in_medium

        return (L if primal else δL), valid_ray, [], L

    def aov_names(self):
        return []

    def to_string(self):
        return (f"HypertextureVolpath[\n  max_depth = {self.max_depth},\n"
                f"  rr_depth = {self.rr_depth},\n  hide_emitters = {self.hide_emitters},\n"
                f"  majorant_grid = {self.use_majorant_grid},\n"
                f"  emission_sampling = {self.emission_sampling},\n"
                f"  null_margin = {self.null_margin},\n"
                f"  derivative_nee = {self.derivative_nee}\n]")

    # -- our own ----------------------------------------------------------------------
    def _collect_media(self, scene):
        """The scene's media, split into field media (Python, dispatched by mask) and
        Mitsuba's own (called through the MediumPtr); trace-time Python lists."""
        found = []
        for shape in scene.shapes():
            found += [shape.interior_medium(), shape.exterior_medium()]
        found += [s.get_medium() for s in scene.sensors()]
        if self._sensor_medium is not None:
            found.append(self._sensor_medium)
        self._field, self._other = [], []
        for m in found:
            if m is None:
                continue
            group = self._field if _is_field_medium(m) else self._other
            if not any(m is g for g in group):
                group.append(m)
        for m in self._field:        # build (or refresh) majorant grids at top level
            grid_of = getattr(m, "majorant_grid", None)
            if callable(grid_of) and self.use_majorant_grid:
                grid_of()
        self._emissive = [m for m in self._field if m.has_emission]
        sampling = bool(self._emissive) and self.emission_sampling
        self._points = None          # the point strategy (bounds of σa·Le per cell)
        if sampling and self.emission_points:
            points = EmissionPoints(self._emissive, self.use_majorant_grid)
            self._points = points if points.distribution is not None else None
        self._sphere = None          # the cone strategy's sphere, or none
        if sampling:
            slack = MASS_SLACK * self._points.chance_value if self._points else 0.0
            centre, radius = emitter_sphere(self._emissive, self.use_majorant_grid, slack)
            self._sphere = (dr.opaque(mi.Point3f, [float(x) for x in centre]),
                            dr.opaque(mi.Float, max(radius, 1e-6)))
        self._homogeneous = any(m.is_homogeneous() for m in self._other)

    def _medium_step(self, medium, ray, si, u, channel, active, emission=False, inner=None,
                     sampler=None):
        """A delta-tracking step for every lane in a medium: (mei, T̄/pdf weight, lanes
        in a homogeneous medium, σa·Le at the collision or None).  Each medium of the
        scene is called directly on its own lanes (no virtual call through the
        MediumPtr, which would trace every registered medium).  ``emission`` (Python
        bool): the emissive media return σa·Le from the same field evaluation as their
        coefficients (one evaluation per tentative collision).  ``inner`` (plain
        renders): non-emissive field media track all their null collisions in one loop
        drawing from ``sampler`` — ``'real'`` up to a real collision
        (:func:`~mi_hypertex.tracking.track_real`), ``'transmittance'`` through the
        whole segment, returned as the weight of a lane that did not collide
        (:func:`~mi_hypertex.tracking.track_transmittance`)."""
        mei = dr.zeros(mi.MediumInteraction3f)
        weight = mi.Spectrum(1.0)
        homogeneous = mi.Bool(False)
        source = mi.Spectrum(0.0) if emission else None
        for m in self._field:
            lanes = active & (medium == mi.MediumPtr(m))
            emits = emission and m.has_emission
            if inner is not None and not m.has_emission:
                if inner == "real":
                    mei[lanes], weight[lanes], _ = track_real(
                        m, ray, si.t, sampler, lanes, self.use_majorant_grid)
                else:                          # no collision left: t = inf
                    mei.t[lanes] = dr.inf
                    weight[lanes] = track_transmittance(m, ray, si.t, sampler, lanes,
                                                        self.use_majorant_grid,
                                                        self._roulette)
                continue
            mei_m, weight_m, collided_m, le = field_step(m, ray, si.t, u, lanes,
                                                         self.use_majorant_grid, emits,
                                                         self.null_margin)
            mei[lanes] = mei_m
            weight[lanes] = weight_m
            if emits:
                sigma_a = dr.maximum(mei_m.sigma_t - mei_m.sigma_s, 0.0)
                source[lanes & collided_m] = mi.Spectrum(sigma_a * le)
        for m in self._other:
            lanes = active & (medium == mi.MediumPtr(m))
            mei_o = m.sample_interaction(ray, u, channel, lanes)
            mei_o.t[lanes & (si.t < mei_o.t)] = dr.inf
            tr, pdf = m.transmittance_eval_pdf(mei_o, si, lanes)
            pdf_c = channel_value(pdf, channel)
            mei[lanes] = mei_o
            weight[lanes] = dr.select(pdf_c > 0.0, tr / dr.detach(pdf_c), 0.0)
            if m.is_homogeneous():
                homogeneous |= lanes
        return mei, weight, homogeneous, source

    def _homogeneous_transmittance(self, medium, mei, si, distance, active):
        """exp(−σt·distance) over the rest of a shadow segment in homogeneous media."""
        tr = mi.Spectrum(1.0)
        mei = dr.detach(mei)
        mei.t = distance
        for m in self._other:
            if m.is_homogeneous():
                lanes = active & (medium == mi.MediumPtr(m))
                tr[lanes] = m.transmittance_eval_pdf(mei, si, lanes)[0]
        return tr

    def _emitter_sample(self, scene, sampler, mei, si, on_medium, on_surface, active):
        """An emitter sample from a medium or surface vertex (visibility not included):
        (emitter value / pdf, detached ds)."""
        ref = dr.zeros(mi.Interaction3f)
        ref[on_medium] = mei
        ref[on_surface] = si
        ds, em_val = scene.sample_emitter_direction(ref, sampler.next_2d(active), False, active)
        ds = dr.detach(ds)
        em_val = dr.select(active & (ds.pdf != 0.0), em_val, 0.0)
        return em_val, ds

    @dr.syntax
    def _visibility(self, mode, scene, sampler, mei, si, ds, on_surface, medium,
                        channel, active, adjoint=None, δL=None):
        """Visibility of the emitter sample ``ds`` by ratio tracking through media and
        null surfaces: (transmittance, tangent).  In the adjoint or tangent replay
        (``adjoint`` = the NEE contribution), derivatives of the transmittance factors
        are propagated; the tangent is returned in forward mode."""
        primal = mode == dr.ADMode.Primal
        active = mi.Bool(active) & (ds.pdf != 0.0)
        ref = dr.zeros(mi.Interaction3f)
        ref[~on_surface] = mei
        ref[on_surface] = si
        medium = dr.select(active, medium, dr.zeros(mi.MediumPtr))
        medium[on_surface & si.is_medium_transition()] = si.target_medium(ds.d)

        ray = ref.spawn_ray_to(ds.p)
        max_dist = mi.Float(ray.maxt)
        travelled = mi.Float(0.0)
        si_s = dr.zeros(mi.SurfaceInteraction3f)
        needs_intersection = mi.Bool(True)
        transmittance = mi.Spectrum(1.0)
        tangent = mi.Spectrum(0.0)
        events = mi.UInt32(0)
        while dr.hint(active, label=f"{NAME} shadow ray ({mode.name})",
                      exclude=[scene, self]):
            remaining, active, events, needs_intersection, in_medium, on_surf = \
                segment_start(scene, ray, max_dist, travelled, si_s, needs_intersection,
                              events, active, medium)

            # a segment that ends on an opaque surface (null transmission 0) has
            # transmittance 0 whatever its media give: not tracked (the same value,
            # exactly; the NEE contribution and its derivatives are 0 either way).  One
            # BSDF call for this and the surface's factor below (on_surf ⊆ its lanes)
            bsdf = si_s.bsdf(ray)
            null_tr = bsdf.eval_null_transmission(si_s, (in_medium | on_surf) &
                                                  si_s.is_valid())
            tracked = in_medium & ~(si_s.is_valid() & dr.all(null_tr == 0.0))

            # ratio tracking: ∏ σn/σ̄ (homogeneous media: their exact transmittance)
            mei_s, w, homog, _ = self._medium_step(
                medium, ray, si_s, sampler.next_1d(tracked), channel, tracked,
                inner="transmittance" if primal and self._plain else None, sampler=sampler)
            collided = tracked & mei_s.is_valid()
            multiplier = dr.select(collided, w * mei_s.sigma_n, w)
            if dr.hint(self._homogeneous, mode="scalar"):
                multiplier[homog] = self._homogeneous_transmittance(
                    medium, mei_s, si_s, dr.minimum(remaining, si_s.t), homog)
                collided &= ~homog
            escaped = in_medium & ~collided
            on_surf |= escaped
            on_surf &= si_s.is_valid()
            multiplier[on_surf] *= null_tr
            if dr.hint(not primal and dr.grad_enabled(multiplier), mode="scalar"):
                lanes = (on_surf | collided | escaped) & (multiplier > 0.0)
                x = multiplier * dr.detach(dr.select(lanes, adjoint / multiplier, 0.0))
                tangent = self._propagate(mode, tangent, x, δL)
            transmittance *= dr.detach(multiplier)

            ray.o[collided] = dr.detach(mei_s.p)
            si_s.t[collided] = dr.detach(si_s.t - mei_s.t)
            ray[on_surf] = dr.detach(si_s.spawn_ray(mi.Vector3f(ray.d)))
            ray.maxt = dr.detach(remaining)
            needs_intersection |= on_surf
            active &= (collided | on_surf) & dr.any(transmittance > OPAQUE_TRANSMITTANCE)
            travelled[active] += dr.select(collided, mei_s.t, si_s.t)
            medium[on_surf & si_s.is_medium_transition()] = si_s.target_medium(ray.d)
        return dr.detach(transmittance), tangent

    @staticmethod
    def _propagate(mode, δ, x, adjoint_weight=None):
        """Path replay: backward mode pushes δL·x into the parameters' gradients (δL is
        ``adjoint_weight`` when given, else ``δ``); forward mode adds x's tangent to δ."""
        if mode == dr.ADMode.Backward:
            dr.backward_from((δ if adjoint_weight is None else adjoint_weight) * x)
            return δ
        return δ + dr.forward_to(x)


def _is_field_medium(medium) -> bool:
    """A medium over our field (Python methods: emission, field, intersect_aabb)."""
    return hasattr(medium, "field") and hasattr(medium, "has_emission")


def _mis_weight(pdf_a, pdf_b):
    """Power heuristic (Mitsuba's, for the active variant)."""
    return mi.ad.integrators.common.mis_weight(pdf_a, pdf_b)


def _take_methods(cls, *mixins):
    """Copies the mixins' methods onto ``cls`` (a nanobind class takes no mixin base)."""
    for mixin in mixins:
        for name, method in vars(mixin).items():
            if name.startswith("__"):
                continue
            if name in vars(cls):
                raise TypeError(f"{cls.__name__}.{name} is defined twice (the class and "
                                f"{mixin.__name__})")
            setattr(cls, name, method)


_take_methods(HypertextureVolpath, EmissionSampling, InScatter)


def register():
    mi.register_integrator(NAME, lambda props: HypertextureVolpath(props))
