"""The ``hypertexture_raymarch`` integrator: the paper's own renderer of hard
hypertextures (§2.1, "Rendering is performed as follows…"), the exact W = 0 surface as
a reference for the ``hypertexture_surface`` mesh."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..field.lipschitz import NoLipschitzBound
from ..field.lipschitz import lipschitz_bound as field_lipschitz_bound
from ..geometry.boundary import ray_box
from ..numerics import opaque_point, safe_normalize
from ..validation import read

NAME = "hypertexture_raymarch"


class HypertextureRaymarch(mi.SamplingIntegrator):
    r"""
    Hypertexture ray-marcher (:monosp:`hypertexture_raymarch`)
    ----------------------------------------------------------

    Renders the hard hypertexture W = 0 of a ``hypertexture`` field as the paper does
    (§2.1): every ray is clipped to the field's bounds (slab test on :meth:`Field.bbox`),
    marched with regular steps until W first changes sign from ≤ 0 to > 0, and the
    crossing is refined by bisection.  The hit is shaded with the normal −∇W/|∇W|
    (reverse-mode AD through the field, :meth:`Field.grad`, exact, not finite
    differences) and the nested BSDF, with next-event estimation and BSDF sampling
    combined by MIS, like Mitsuba's ``path``.  The scene's own shapes (ground, area
    lights) are intersected too and the nearer hit is kept; shadow rays march the field,
    so the hypertexture casts shadows.

    .. pluginparameters::

     * - field
       - |medium|
       - A ``hypertexture`` medium; only its field is used. (required)
     * - (nested bsdf)
       - |bsdf|
       - BSDF of the implicit surface. (Default: diffuse 0.5)
     * - step
       - |float|
       - Regular march step (a length, > 0). Features thinner than it may be missed.
         (Default: bbox diagonal / 256)
     * - safe
       - |bool|
       - Step by |W|/L instead, L a proved Lipschitz bound of W (see
         :func:`lipschitz_bound`): no feature is skipped unless it lies within
         ``tolerance`` of a march point. Sphere boundary and one point skeleton only.
         (Default: false)
     * - tolerance
       - |float|
       - Smallest step of ``safe`` (> 0); bounds its step count by length/tolerance.
         (Default: bbox diagonal / 2048)
     * - bisection
       - |int|
       - Bisection steps refining a crossing, in [0, 64]. (Default: 12)
     * - max_depth
       - |int|
       - Longest path (1: emitters only, 2: direct lighting), in [1, 16]. Bounces are
         unrolled in Python: ∇W is taken at top level after each march. (Default: 3)
     * - hide_emitters
       - |bool|
       - Hide directly visible emitters. (Default: false)

    Not supported: media, differentiation (use the mesh with ``prb`` for gradients),
    AOVs, a field that the camera starts inside of (its first surface is the first
    entry into W > 0 along the ray).

    .. code-block:: python

        {'type': 'hypertexture_raymarch', 'max_depth': 3, 'safe': True,
         'field': {'type': 'hypertexture', 'boundary': {'type': 'sphere'},
                   'skeleton': 'point 0 0 0', 'perturbation': {'type': 'noise'},
                   'alpha': 0.4},
         'bsdf': {'type': 'diffuse'}}
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        medium = props.get("field") if "field" in props else None
        if medium is None or not hasattr(medium, "field"):
            got = "nothing" if medium is None else type(medium).__name__
            raise ValueError(f"{NAME}: 'field' must be a nested or referenced "
                             f"'hypertexture' or 'hypertexture_blend' medium, got {got}")
        self.field_medium = medium                       # the hypertexture medium
        self.field = medium.field                        # W (Field)
        self.bsdf = _nested_bsdf(props)                  # BSDF of W = 0
        lo, hi = self.field.bbox()
        diagonal = float(np.linalg.norm(hi - lo))
        self.step = read(props, NAME, "step", diagonal / 256)
        self.tolerance = read(props, NAME, "tolerance", diagonal / 2048)
        self.bisection = read(props, NAME, "bisection", 12)
        self.max_depth = read(props, NAME, "max_depth", 3)
        self.hide_emitters = read(props, NAME, "hide_emitters", False)
        self.safe = read(props, NAME, "safe", False)
        if self.safe:
            lipschitz_bound(medium)                      # fail now, not at render

    # -- Mitsuba interface -----------------------------------------------------------
    def sample(self, scene, sampler, ray, medium=None, active=True):
        mis_weight = mi.ad.integrators.common.mis_weight      # power heuristic, 0 if undefined
        ray = mi.Ray3f(ray)
        active = mi.Bool(active)
        box = self._box()
        L = mi.Spectrum(0.0)
        beta = mi.Spectrum(1.0)
        prev_si = dr.zeros(mi.SurfaceInteraction3f)
        prev_pdf = mi.Float(1.0)
        prev_delta = mi.Bool(True)
        valid = mi.Bool(False)

        for depth in range(self.max_depth):
            si, on_field = self._intersect(scene, ray, active, box)
            if depth == 0:
                valid = si.is_valid()

            # -- emission at the hit (MIS against the previous BSDF sample) ---------------
            emitter = si.emitter(scene)
            ds = mi.DirectionSample3f(scene, si=si, ref=prev_si)
            em_pdf = dr.select(prev_delta, 0.0,
                               scene.pdf_emitter_direction(prev_si, ds, ~prev_delta))
            mis = dr.select(prev_delta, 1.0, mis_weight(prev_pdf, em_pdf))
            seen = active if depth > 0 or not self.hide_emitters else mi.Bool(False)
            L += dr.select(seen & (emitter != None), beta * mis * emitter.eval(si, seen), 0.0)

            active &= si.is_valid()
            if depth + 1 >= self.max_depth:
                break
            bsdf = dr.select(on_field, mi.BSDFPtr(self.bsdf), si.bsdf(ray))
            ctx = mi.BSDFContext()

            # -- next-event estimation; the shadow ray also marches the field -------------
            active_em = active & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
            ds, em_weight = scene.sample_emitter_direction(si, sampler.next_2d(), False,
                                                           active_em)
            active_em &= ds.pdf != 0.0
            shadow = si.spawn_ray_to(ds.p)
            blocked = scene.ray_test(shadow, active_em)
            blocked |= self._march(shadow, shadow.maxt, active_em & ~blocked, box)[1]
            active_em &= ~blocked
            wo = si.to_local(ds.d)
            bsdf_val, bsdf_pdf = bsdf.eval_pdf(ctx, si, wo, active_em)
            mis_em = dr.select(ds.delta, 1.0, mis_weight(ds.pdf, bsdf_pdf))
            L += dr.select(active_em, beta * mis_em * bsdf_val * em_weight, 0.0)

            # -- continue the path by BSDF sampling ---------------------------------------
            bs, bsdf_weight = bsdf.sample(ctx, si, sampler.next_1d(), sampler.next_2d(),
                                          active)
            beta *= bsdf_weight
            active &= (bs.pdf > 0.0) & dr.any(beta != 0.0)
            ray = si.spawn_ray(si.to_world(bs.wo))
            prev_si = si
            prev_pdf = bs.pdf
            prev_delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
        return L, valid, []

    def aov_names(self):
        return []

    def traverse(self, cb):
        cb.put("bsdf", self.bsdf, mi.ParamFlags.NonDifferentiable)

    def to_string(self):
        return (f"HypertextureRaymarch[\n  field = {self.field_medium.id() or 'hypertexture'},"
                f"\n  step = {self.step},\n  safe = {self.safe},\n  tolerance = "
                f"{self.tolerance},\n  bisection = {self.bisection},\n  max_depth = "
                f"{self.max_depth},\n  hide_emitters = {self.hide_emitters}\n]")

    # -- our own ----------------------------------------------------------------------
    def first_hit(self, o, d):
        """(t, hit) of the first W = 0 crossing along rays (o, unit d), top level; the
        distance along the ray, ``inf`` where there is none in the field's bounds."""
        ray = mi.Ray3f(mi.Point3f(o), mi.Vector3f(d))
        t, hit = self._march(ray, mi.Float(dr.inf), mi.Bool(True), self._box())
        t = dr.select(hit, t, dr.inf)
        dr.eval(t, hit)
        return t, hit

    def _box(self):
        """(lo, hi, inverse Lipschitz bound or 0): read per render, since alpha may have
        changed through mi.traverse."""
        lo, hi = self.field.bbox()
        inv_l = 1.0 / lipschitz_bound(self.field_medium) if self.safe else 0.0
        return (opaque_point(lo),
                opaque_point(hi), dr.opaque(mi.Float, inv_l))

    def _intersect(self, scene, ray, active, box):
        """The nearer of the scene's own hit and the field's W = 0 crossing, as one
        SurfaceInteraction3f (the field's: normal −∇W/|∇W|, no shape); and the mask of
        lanes on the field."""
        si = scene.ray_intersect(ray, active)
        t, on_field = self._march(ray, dr.select(si.is_valid(), si.t, dr.inf), active, box)
        # ∇W at top level: exact reverse-mode AD through the field, all lanes at once
        p = ray(dr.select(on_field, t, 0.0))
        with dr.resume_grad():          # mi.render runs integrators with AD suspended
            _, grad = self.field.grad(p)
        n = safe_normalize(-grad, -ray.d)
        si.t = dr.select(on_field, t, si.t)
        si.p = dr.select(on_field, p, si.p)
        si.n = dr.select(on_field, n, si.n)
        si.sh_frame = dr.select(on_field, mi.Frame3f(n), si.sh_frame)
        si.wi = dr.select(on_field, si.sh_frame.to_local(-ray.d), si.wi)
        si.shape = dr.select(on_field, mi.ShapePtr(None), si.shape)
        si.wavelengths = ray.wavelengths
        si.time = ray.time
        return si, on_field

    @dr.syntax
    def _march(self, ray, t_limit, active, box):
        """First crossing of W from ≤ 0 to > 0 along ``ray`` within the field's bounds and
        before ``t_limit``: (t, found).  Regular steps, or |W|/L steps in safe mode, then
        bisection on the bracketing interval."""
        lo, hi, inv_l = box
        field = self.field
        safe = self.safe
        step, tol = mi.Float(self.step), mi.Float(self.tolerance)
        in_box, t0, t1 = ray_box(ray.o, ray.d, lo, hi)
        t0 = dr.maximum(t0, 0.0)
        t1 = dr.minimum(dr.minimum(t1, t_limit), ray.maxt)
        marching = mi.Bool(active) & in_box & (t1 > t0)
        t_a = mi.Float(t0)                                       # last point, W ≤ 0 or not
        w_a = field.eval(ray(t_a), marching).w
        t_b = mi.Float(t0)
        found = mi.Bool(False)
        # §2.1: march until the first sign change of W from ≤ 0 to > 0
        while dr.hint(marching, label="hypertexture_march"):
            if safe:
                dt = dr.maximum(dr.abs(w_a) * inv_l, tol)
            else:
                dt = step
            t_b = dr.minimum(t_a + dt, t1)
            w_b = field.eval(ray(t_b), marching).w
            found = (w_a <= 0.0) & (w_b > 0.0)
            marching &= ~found & (t_b < t1)
            if marching:
                t_a = t_b
                w_a = w_b
        # refine the bracket [t_a, t_b] by bisection
        i = mi.UInt32(0)
        refining = found & (i < self.bisection)
        while dr.hint(refining, label="hypertexture_bisection", exclude=[self]):
            t_m = 0.5 * (t_a + t_b)
            w_m = field.eval(ray(t_m), refining).w
            if w_m > 0.0:
                t_b = t_m
            else:
                t_a = t_m
            i += 1
            refining &= i < self.bisection
        return t_b, found


def lipschitz_bound(medium) -> float:
    """The proved Lipschitz bound of the medium's W
    (:func:`mi_hypertex.field.lipschitz.lipschitz_bound`) for ``safe`` stepping; a field
    it has no proof for is an error naming ``safe``."""
    noise = getattr(getattr(medium, "perturbation", None), "noise", None)
    try:
        return field_lipschitz_bound(medium.field, noise, what="'safe'")
    except NoLipschitzBound as e:
        raise ValueError(f"{NAME}: {e}; use safe=false") from None


def _nested_bsdf(props):
    bsdfs = [(k, v) for k in props.keys() for v in [props.get(k)] if isinstance(v, mi.BSDF)]
    if len(bsdfs) > 1:
        raise ValueError(f"{NAME}: at most one nested 'bsdf', got "
                         f"{', '.join(k for k, _ in bsdfs)}")
    if bsdfs:
        return bsdfs[0][1]
    return mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.5}})


def register():
    mi.register_integrator(NAME, lambda props: HypertextureRaymarch(props))
