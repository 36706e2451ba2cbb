"""The ``hypertexture`` medium: Dischler's perturbed pseudo-implicit field as a Mitsuba
heterogeneous medium, rendered by ``volpath``, ``volpathmis`` and ``prbvolpath``."""

from __future__ import annotations

import os

import drjit as dr
import mitsuba as mi
import numpy as np

from ..field.majorant import MAX_RESOLUTION, build_w_upper, fingerprint, verify_majorant
from ..field.majorant import MAX_SLACK, box_holds, interval_params, parameter_box, \
    parameter_values
from ..field.profile import PROFILES, density_profile, ramp
from ..field import build as build_field
from ..field.transform import TransformedField
from ..geometry.boundary import Boundary, check_inside, ray_box, ray_box_sphere
from ..geometry.skeleton import parse_skeleton
from ._emission import MediumEmission
from ..validation import check_params, check_texture_values, read, validate
from ._spatial import texture_or_volume
from .deformation import attach as attach_deformation

NAME = "hypertexture"

#: Default ``majorant_resolution`` (cells along the longest axis of the bounds).
MAJORANT_RESOLUTION = 64
#: Debug mode: with this environment variable set (to a positive integer n, samples per
#: cell), every new majorant grid is checked by ``verify_majorant`` and a violation raises.
CHECK_MAJORANT_ENV = "MI_HYPERTEX_CHECK_MAJORANT"

#: Bounded work (issue 15 §4).  Most optical depth density × (diagonal of the bounds):
#: the expected tentative collisions of one ray through the medium against the global
#: majorant (Mitsuba's volpath/prbvolpath), about 40 ms of tracking per ray on one CPU
#: core at the limit.  A medium this thick is opaque within 1e-6 of its size: beyond
#: what any film resolves, so the limit only refuses renders that would never finish.
MAX_OPTICAL_DEPTH = 1e6
#: Most growth of the bounds by a deformation, relative to H's size: beyond it the
#: coordinates lose the float32 resolution tracking needs (a walk that cannot advance).
MAX_BOUNDS_GROWTH = 1e3


class WorkLimitError(ValueError):
    """A parameter value whose render would not finish in bounded time."""


class FieldMedium(mi.Medium):
    """What every medium over a field shares: the profile, density and albedo read from
    the props, the majorant, the bounds and the scattering coefficients.  A subclass sets
    ``self.field`` (an object with ``eval(p, active).w`` and ``bbox()``), then calls
    :meth:`_parse_appearance` and :meth:`_update_bounds`."""

    def _parse_appearance(self, props, owner):
        self._parse_majorant(props, owner)
        self.profile = read(props, owner, "profile", "linear")
        exponent = read(props, owner, "exponent", 2.0)
        density = read(props, owner, "density", 1.0)
        self.exponent = dr.opaque(mi.Float, exponent)                # JIT variable
        self.density = dr.opaque(mi.Float, density)                  # JIT variable

        ramp_keys = [k for k in ("albedo_skeleton", "albedo_boundary") if k in props]
        if ramp_keys and "albedo" in props:
            raise ValueError(f"{owner}: give either 'albedo' or 'albedo_skeleton' + "
                             "'albedo_boundary', not both")
        if ramp_keys and len(ramp_keys) != 2:
            raise ValueError(f"{owner}: an albedo ramp needs both 'albedo_skeleton' and "
                             "'albedo_boundary'")
        if ramp_keys:
            self.albedo = None
            self.albedo_skeleton = texture_or_volume(props, "albedo_skeleton")
            self.albedo_boundary = texture_or_volume(props, "albedo_boundary")
        else:
            self.albedo = texture_or_volume(props, "albedo", 0.75)
            self.albedo_skeleton = self.albedo_boundary = None
        self._check_albedo(owner)
        self.emission_model = MediumEmission(props, owner)              # Le, or none

    def _check_albedo(self, owner, context=""):
        """Constant albedos (and bitmap texels) in [0, 1] and finite: no silent clamp."""
        for name in ("albedo", "albedo_skeleton", "albedo_boundary"):
            tex = getattr(self, name)
            if tex is not None:
                check_texture_values(owner, name, tex, owner, context)

    def _traverse_appearance(self, cb):
        flags = mi.ParamFlags.Differentiable
        cb.put("density", self.density, flags)
        cb.put("exponent", self.exponent, flags)
        for name in ("albedo", "albedo_skeleton", "albedo_boundary"):
            obj = getattr(self, name)
            if obj is not None:
                cb.put(name, obj, flags)
        self.emission_model.traverse(cb)

    def _appearance_changed(self, owner):
        """After mi.traverse wrote new values in place: the load-time rules again."""
        dr.make_opaque(self.density, self.exponent)
        check_params(owner, {"density": self.density, "exponent": self.exponent}, owner)
        self._check_albedo(owner)
        self.emission_model.changed()

    # -- Mitsuba interface -----------------------------------------------------------
    def get_majorant(self, mei, active=True):
        # Every profile is ≤ 1, so the density bounds σt everywhere (and does not depend
        # on the position, which sample_interaction does not set here).
        return mi.UnpolarizedSpectrum(self.density)

    def intersect_aabb(self, ray):
        # the box cut by the field's proved ball where it has one (σt = 0 outside
        # both): fewer null collisions in the box's corners, none around a round core
        if self._support is not None:
            return ray_box_sphere(ray.o, ray.d, *self._aabb, *self._support)
        return ray_box(ray.o, ray.d, *self._aabb)

    def get_scattering_coefficients(self, mei, active=True):
        # σt reads W only where it can be > 0 (every profile is 0 at W ≤ 0), the hard
        # profile with a plain albedo only its sign: the field skips Φ elsewhere
        return self._coefficients(mei, self.field.eval(mei.p, active, need=self._need).w,
                                  active)

    @property
    def _need(self):
        """What of W the scattering coefficients read (:meth:`.Field.eval`'s ``need``)."""
        return "sign" if self.profile == "hard" and self.albedo is not None else "positive"

    def _coefficients(self, mei, w, active):
        """(σs, σn, σt) at ``mei`` from W there."""
        sigma_t = self.density * density_profile(self.profile, w, self.exponent)
        albedo = dr.clip(self._albedo(mei, w, active), 0.0, 1.0)
        sigma_t = mi.UnpolarizedSpectrum(sigma_t)
        sigma_n = mi.UnpolarizedSpectrum(self.density) - sigma_t
        return albedo * sigma_t, sigma_n, sigma_t

    # -- our own ----------------------------------------------------------------------
    @property
    def has_emission(self) -> bool:
        """Whether the medium emits (a Python bool: integrators trace emission code only
        for media that have it)."""
        return self.emission_model.mode is not None

    def emission(self, mei, active=True):
        """Emitted radiance Le at ``mei.p`` (Spectrum, ≥ 0, 0 without emission); the
        source term of the radiative transfer equation is σa·Le, σa = σt − σs."""
        if not self.has_emission:
            return mi.Spectrum(0.0)
        w = self.field.eval(mei.p, active).w if self.emission_model.needs_w else None
        return self.emission_model.eval(mei, w, active)

    def emission_bound(self) -> float:
        """E ≥ (1 − albedo)·Le in every channel, everywhere (0 without emission): times
        the majorant grid's μ̄ ≥ σt it bounds σa·Le per cell (emission sampling).  Top
        level only."""
        return self.emission_model.upper_bound()

    def collision_coefficients(self, mei, active=True):
        """(σs, σn, σt, Le) at ``mei.p`` from ONE field evaluation: what a tentative
        collision of the tracking needs in an emissive medium (Le = 0 without emission;
        :meth:`get_scattering_coefficients` and :meth:`emission` would evaluate W twice).
        Le's ramps read W through clamp(W, 0, 1) and are weighted by σa = 0 where W ≤ 0:
        W exact where it can be > 0 is enough for them too."""
        ramps = self.has_emission and self.emission_model.needs_w
        w = self.field.eval(mei.p, active, need="positive" if ramps else self._need).w
        sigma_s, sigma_n, sigma_t = self._coefficients(mei, w, active)
        if not self.has_emission:
            return sigma_s, sigma_n, sigma_t, mi.Spectrum(0.0)
        le = self.emission_model.eval(mei, w if self.emission_model.needs_w else None, active)
        return sigma_s, sigma_n, sigma_t, le

    def bbox(self) -> mi.ScalarBoundingBox3f:
        """Tight bounds of the region where σt can be > 0."""
        lo, hi = self.bbox_arrays
        return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(*lo), mi.ScalarPoint3f(*hi))

    def _update_bounds(self):
        lo, hi = self.field.bbox()
        self._check_work(lo, hi)
        self.bbox_arrays = (lo, hi)
        # opaque corners: a new alpha moves the box without recompiling
        self._aabb = (dr.opaque(mi.Point3f, [float(x) for x in lo]),
                      dr.opaque(mi.Point3f, [float(x) for x in hi]))
        ball = self.field.support_sphere()
        self.support_arrays = ball                # (centre, radius) numpy, or None
        self._support = None if ball is None else (
            dr.opaque(mi.Point3f, [float(x) for x in ball[0]]), dr.opaque(mi.Float, ball[1]))

    def _check_work(self, lo, hi):
        """Refuse, before any render, a medium whose tracking cannot end in bounded time."""
        owner = getattr(self, "VALIDATION_KIND", "hypertexture")
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        diagonal = float(np.linalg.norm(hi - lo))
        size = self._rest_size()
        if size is not None and np.isfinite(diagonal) and diagonal > MAX_BOUNDS_GROWTH * size:
            raise WorkLimitError(
                f"{owner}: the deformation moves the object {diagonal:.3g} across, more than "
                f"{MAX_BOUNDS_GROWTH:g} × its undeformed size {size:.3g} (the limit; "
                "float32 tracking cannot resolve it): lower the deformation's "
                "'wind_strength', 'force', 'gravity', 'burn_strength' or 'time', or raise "
                "its 'stiffness', 'friction' or 'mass'")
        if not np.isfinite(diagonal):
            raise WorkLimitError(f"{owner}: the medium's bounds are not finite ({lo}, {hi})")
        depth = float(self.density[0]) * diagonal
        if depth > MAX_OPTICAL_DEPTH:
            raise WorkLimitError(
                f"{owner}: 'density' {float(self.density[0]):g} × the bounds' diagonal "
                f"{diagonal:.3g} = optical depth {depth:.3g}, more than {MAX_OPTICAL_DEPTH:g} "
                f"(the limit: tracking would take ~{depth:.2g} collisions per ray, and "
                "the medium is opaque within 1e-6 of its size at the limit): use "
                f"'density' <= {MAX_OPTICAL_DEPTH / diagonal:.3g}")

    def _rest_size(self):
        """H's size (the largest side of its box) when a deformation moves the medium."""
        fields = [self.field] + [m.field for m in getattr(self, "members", {}).values()]
        sizes = []
        for f in fields:
            if f.deformation is not None:         # (a TransformedField's is its inner's)
                b = f.boundary
                scale = f.scale if isinstance(f, TransformedField) else 1.0
                sizes.append(scale * float(np.max(b.bbox_max - b.bbox_min)))
        return max(sizes) if sizes else None

    # -- majorant grid (issue 6 §3) ----------------------------------------------------
    def _parse_majorant(self, props, owner):
        self.majorant_resolution = read(props, owner, "majorant_resolution",
                                        MAJORANT_RESOLUTION)
        self._majorant = None               # (key, MajorantGrid), built lazily
        self._majorant_w = None             # (key, WUpperGrid): W⁺ per cell
        self.majorant_slack = None          # {name: s}: grids proved over a box (fits)
        self.majorant_builds = 0            # W⁺ grids built so far (a fit reports it)

    def majorant_interval_params(self) -> tuple:
        """Names :meth:`set_majorant_slack` accepts for this medium (those whose
        intervals the majorant grid's bounds can be proved over): ``alpha``,
        ``smoothing`` and, for Perlin noise evaluated at P, ``frequency``, ``offset``,
        ``amplitude``; none for blends, skins, deformations and moved (to_world) fields."""
        if getattr(self, "members", None):
            return ()
        return interval_params(self.field, self._noise_of(self.field))

    def set_majorant_slack(self, slack) -> None:
        """Prove the majorant grid over a box of parameter values around the current ones
        and rebuild it only when a value leaves that box (a fit's steps: most stay inside,
        and a rebuild costs several renders).  ``slack``: {name: s} with s in
        (0, ``MAX_SLACK``]: the box is v ± s·max(|v|, floor) per component (floor
        ``SLACK_FLOOR``, both in :mod:`mi_hypertex.field.majorant`), α clipped to [0, 1];
        None or {} restores exact grids.  Names from :meth:`majorant_interval_params`."""
        owner = getattr(self, "VALIDATION_KIND", "hypertexture")
        if not slack:
            self.majorant_slack = None
            return
        allowed = self.majorant_interval_params()
        out = {}
        for name, value in dict(slack).items():
            if name not in allowed:
                raise ValueError(
                    f"{owner}: majorant slack for '{name}': the majorant grid cannot be "
                    "proved over an interval of it for this medium; allowed: "
                    + (", ".join(allowed) if allowed else "none (blend, skin, deformation "
                       "or to_world)"))
            try:
                value = float(value)
            except (TypeError, ValueError):
                value = float("nan")
            if not 0.0 < value <= MAX_SLACK:
                raise ValueError(f"{owner}: majorant slack for '{name}' must be a number in "
                                 f"(0, {MAX_SLACK:g}] (relative half-width of the box), "
                                 f"got {slack[name]!r}")
            out[name] = value
        self.majorant_slack = out

    def majorant_grid(self):
        """The :class:`~mi_hypertex.field.majorant.MajorantGrid` of proved per-cell upper
        bounds of σt (None when ``majorant_resolution`` is 0).  Built on first use; W⁺ is
        rebuilt when the field's parameters changed (alpha, smoothing, pw, the noise's, a
        deformation's time: bounds on boxes shifted by Ω⁻¹'s proved offset range), the
        cheap density·profile(W⁺) step when density or exponent did.  Call it at top
        level, before an integrator's loops."""
        if not self.majorant_resolution:
            return None
        if dr.flag(dr.JitFlag.SymbolicScope):
            # inside an integrator's loop: the grid its top level refreshed
            if self._majorant is None:
                raise RuntimeError(f"{type(self).__name__}.majorant_grid(): build it at "
                                   "top level, before the tracking loop")
            return self._majorant[1]
        slack = self.majorant_slack or {}
        geometry = (self.majorant_resolution,
                    fingerprint(self.field, self._noise_of, skip=tuple(slack)))
        current = (parameter_values(self.field, self._noise_of(self.field), slack)
                   if slack else None)
        cached = self._majorant_w
        if cached is None or cached[0] != geometry or not box_holds(cached[1].ranges, current):
            ranges = parameter_box(current, slack) if slack else None
            self._majorant_w = (geometry, build_w_upper(
                self.field, self.majorant_resolution, self._noise_of, ranges=ranges))
            self.majorant_builds += 1
        w_grid = self._majorant_w[1]
        key = (self.majorant_builds, float(self.density[0]), float(self.exponent[0]))
        if self._majorant is not None and self._majorant[0] == key:
            return self._majorant[1]
        grid = w_grid.majorant(self.density, self.profile, self.exponent)
        samples = int(os.environ.get(CHECK_MAJORANT_ENV, "0") or 0)
        if samples > 0:                  # debug mode: sample σt densely against the grid
            check = verify_majorant(self, grid, n=samples)
            if not check.valid:
                raise RuntimeError(f"{type(self).__name__}: majorant grid below σt "
                                   f"({check.violations} of {check.samples} samples, max "
                                   f"σt/μ̄ = {check.max_ratio:g} at {check.worst_point})")
        self._majorant = (key, grid)
        return grid

    def _noise_of(self, field):
        """The SolidNoise (proved Lipschitz bound) perturbing ``field``, if any."""
        for medium in (self, *getattr(self, "members", {}).values()):
            if medium.field is field:
                return getattr(getattr(medium, "perturbation", None), "noise", None)
        return None

    def _albedo(self, mei, w, active):
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.p = mei.p
        si.wavelengths = mei.wavelengths
        if self.albedo is not None:
            return self.albedo.eval(si, active)
        return ramp(w, self.albedo_boundary.eval(si, active),
                    self.albedo_skeleton.eval(si, active))


class HypertextureMedium(FieldMedium):
    r"""
    Hypertexture medium (:monosp:`hypertexture`)
    --------------------------------------------

    A volume whose density follows the perturbed pseudo-implicit field of Dischler's
    "A General Model of Animated Shape Perturbation" (§2.1, §2.2):

    .. math::  W(P) = 1 - \frac{GP}{\sigma\,GR}, \qquad
               \sigma = 1 - \frac{\alpha}{2}(\Phi - 1), \qquad
               \sigma_t(P) = \text{density}\cdot\text{profile}(W(P))

    G is the projection of P on the skeleton S, R the point where the ray from G through P
    leaves the boundary H, Φ ∈ [−1, 1] the perturbation (e.g. the ``noise`` texture).

    .. pluginparameters::

     * - boundary
       - :paramtype:`shape`
       - H: a closed, orientable surface: any Mitsuba mesh (obj, ply, cube, …) or a
         ``sphere``, with its ``to_world``. Checked when the scene loads. With
         ``projection="skin"``: any triangle mesh, open or closed, or a ``sphere``,
         ``cylinder``, ``disk`` or ``rectangle``, tessellated at load within 10⁻³·span
         of the true surface. (required)
     * - skeleton
       - |string|
       - S, in world space: an OBJ path (``v`` + ``p``/``l``/``f``) resolved like any scene
         file, or inline ``point x y z; segment x0 y0 z0 x1 y1 z1; triangle …``. Every
         primitive must lie strictly inside H. Not with ``skin`` (an error). (required)
     * - projection
       - |string|
       - ``closest`` (§2.1, the closest point of S), ``smooth`` (§2.2, a kernel-weighted
         mean over the primitives, continuous across equidistant regions) or ``skin``
         (§2.2, Fig. 4–6: a texel skin of depth ``span`` over the mesh H, which is the
         projection primitive; W = 1 on H, 0 on its offset H′, W = −1 below H and
         outside the prisms, so a closed H is a hollow shell: see
         :mod:`mi_hypertex.geometry.skin`). (Default: ``closest``)
     * - smoothing
       - |float|
       - Kernel radius of ``smooth`` (a length): primitive i weighs
         w((GᵢP − minⱼ GⱼP)/smoothing), w(x) = (1 − x²)³ on [0, 1). JIT variable.
         (Default: 0.1)
       - |exposed|
     * - span
       - |float|
       - Depth of the skin (a length > 0): H′ = H offset by span along the unit,
         angle-weighted vertex normals, linearly interpolated across each triangle.
         A span that folds or self-overlaps the skin up to height (1 + α)·span is an
         error at load time naming the largest safe span. JIT variable,
         differentiable; a new value rebuilds the prism grid (no recompilation).
         (required by ``skin``)
       - |exposed|, |differentiable|
     * - perturbation
       - |texture|
       - Φ, evaluated at a point; our ``noise`` texture is called directly, any other
         texture through ``eval_1`` at a surface interaction at that point. Clamped to
         [−1, 1]. Without it W is unperturbed and no noise code is traced. (Default: none)
     * - alpha
       - |float|
       - Perturbation depth α ∈ [0, 1]. JIT variable, differentiable. (Default: 0.5)
       - |exposed|, |differentiable|
     * - phi_at
       - |string|
       - ``point`` (Φ(P)) or ``boundary`` (Φ(R): structures projected towards the
         skeleton, the hairs and picks of Fig. 2). (Default: ``point``)
     * - profile
       - |string|
       - W → σt/density: ``hard`` (1 where W > 0, a dense solid), ``linear``
         (clamp(W, 0, 1), fuzzy, 1 on S to 0 on H), ``power`` (clamp(W, 0, 1)^exponent).
         (Default: ``linear``)
     * - exponent
       - |float|
       - Exponent of ``power`` (> 0). JIT variable. (Default: 2.0)
       - |exposed|
     * - density
       - |float|
       - σt scale (per unit length, ≥ 0); also the majorant. JIT variable, differentiable.
         (Default: 1.0)
       - |exposed|, |differentiable|
     * - majorant_resolution
       - |int|
       - Cells along the longest axis of :meth:`bbox` of the majorant grid
         (:meth:`majorant_grid`: proved per-cell upper bounds of σt for our own
         integrator's tracking), in [0, 256]; 0 = none (one global majorant).
         Sound under a ``deformation`` too (rebuilt when its ``time`` changes).
         Debug: environment variable MI_HYPERTEX_CHECK_MAJORANT=n checks each new
         grid with n samples per cell. (Default: 64)
     * - albedo
       - rgb, float or texture
       - Single-scattering albedo, evaluated at the point. Differentiable. (Default: 0.75)
       - |exposed|, |differentiable|
     * - albedo_skeleton, albedo_boundary
       - rgb, float or texture
       - A ramp along W: ``albedo_boundary`` at W ≤ 0, ``albedo_skeleton`` at W ≥ 1.
         (instead of albedo)
     * - deformation
       - |texture|
       - Ω⁻¹ (§3): a ``particle_deformation`` texture (mass-spring particles, wind,
         ``time``); W is evaluated on the original H at Ω⁻¹(P), and the bounds grow by
         the particles' largest displacement. With ``skin`` its particles, stiffness and
         outward push are measured from H, and each time step is checked not to fold
         the skin. Without it no deformation code is traced.
         (Default: none)
     * - emission
       - rgb, float or texture
       - Emitted radiance Le (an emissive texture, like an area light's ``radiance``).
         Differentiable. (Default: none)
       - |exposed|, |differentiable|
     * - emission_skeleton, emission_boundary
       - rgb, float or texture
       - Le as a ramp along W: ``emission_boundary`` at W ≤ 0, ``emission_skeleton`` at
         W ≥ 1 (the paper's fire colours, Fig. 12). Differentiable. (instead of emission)
       - |exposed|, |differentiable|
     * - temperature_skeleton, temperature_boundary
       - |float|
       - Le as a blackbody of temperature (Kelvin, > 0) ramped along W, normalised to
         luminance 1 at every temperature (see :mod:`mi_hypertex.field.emission`; RGB
         variants clip out-of-gamut components to 0). JIT variables, differentiable.
         (instead of emission)
       - |exposed|, |differentiable|
     * - emission_scale
       - |float|
       - Factor on Le (≥ 0; only with an emission). JIT variable, differentiable.
         (Default: 1.0)
       - |exposed|, |differentiable|
     * - to_world
       - |transform|
       - Moves the whole hypertexture (H, S and Φ) by a rotation, uniform scale and
         translation: W(to_world⁻¹·P). Traversed (``interior_medium.to_world``) and
         opaque, so keyframing it (``mi-hypertex animate``) does not recompile. Without
         it no transform is traced. A ``hypertexture_surface`` is extracted with the
         transform but not re-extracted when only ``to_world`` changes;
         ``hypertexture_raymarch`` refuses ``safe`` stepping with it. Differentiable:
         a fit recovers the placement (``….to_world.translate[i]``, ``.scale``,
         ``.rotate_x|y|z``, :mod:`mi_hypertex.fit.params`). (Default: none)
       - |exposed|, |differentiable|
     * - (nested phase)
       - phase
       - Phase function. (Default: isotropic)

    Bounds: :meth:`bbox` is H grown by σ_max = 1 + α about the skeleton (the proved
    support of W > 0; with ``skin``: H's vertices and their offsets by σ_max·span along
    the normals, which hold every prism); ``intersect_aabb`` uses it and the majorant is
    ``density`` (every profile is ≤ 1), a true upper bound. The container shape that holds this medium as
    its ``interior`` must enclose :meth:`bbox`; :func:`mi_hypertex.check_scene` (run by
    ``mi_hypertex.load_file`` and the CLI) warns otherwise.

    Emission follows pbrt-v4's convention: the source term is σa·Le with σa = σt·(1 −
    albedo), so an optically thick emitter shows radiance Le and an albedo-1 medium emits
    nothing. Only the ``hypertexture_volpath`` integrator renders it (through
    :meth:`emission`); Mitsuba's own ``volpath``, ``volpathmis`` and ``prbvolpath``
    ignore emission. At most one of ``emission``, the emission ramp and the temperature
    ramp may be given.

    Not supported here: spectral extinction.
    Hard profiles have zero derivative almost everywhere: fit α with ``linear``/``power``.

    .. code-block:: xml

        <shape type="sphere">
            <float name="radius" value="1.6"/>
            <bsdf type="null"/>
            <medium type="hypertexture" name="interior">
                <shape type="sphere" name="boundary"/>
                <string name="skeleton" value="point 0 0 0"/>
                <texture type="noise" name="perturbation">
                    <string name="fractal" value="turbulence"/>
                    <float name="frequency" value="8"/>
                </texture>
                <float name="alpha" value="0.6"/>
                <string name="phi_at" value="boundary"/>
                <float name="density" value="30"/>
                <rgb name="albedo" value="0.8, 0.6, 0.4"/>
            </medium>
        </shape>

    .. code-block:: python

        {'type': 'hypertexture', 'boundary': {'type': 'sphere'},
         'skeleton': 'point 0 0 0', 'perturbation': {'type': 'noise'}, 'alpha': 0.6}
    """

    #: Its parameters' rules in mi_hypertex.validation (used by check_traversed).
    VALIDATION_KIND = "hypertexture"

    def __init__(self, props: mi.Properties):
        mi.Medium.__init__(self, props)
        self.m_is_homogeneous = False
        self.m_has_spectral_extinction = False

        projection = read(props, NAME, "projection", "closest")
        shape = props.get("boundary", None)
        if shape is None:
            raise ValueError(f"{NAME}: 'boundary' is required: a nested closed shape "
                             "(e.g. <shape type=\"sphere\" name=\"boundary\"/>)")
        self.boundary = Boundary(shape, NAME)                       # H
        skeleton, span = None, None
        if projection == "skin":  # H is the projection primitive: open meshes are fine
            skeleton, span = _skin_props(props)
        elif "span" in props:
            raise ValueError(f"{NAME}: 'span' is only used by projection 'skin', "
                             f"not '{projection}'")
        else:
            self.boundary.check_closed()
            spec = props.get("skeleton", None)
            if spec is None:
                raise ValueError(f"{NAME}: 'skeleton' is required: an OBJ path or inline "
                                 "primitives such as 'point 0 0 0'")
            skeleton = parse_skeleton(_resolve(validate(NAME, "skeleton", spec)))  # S
            check_inside(self.boundary, skeleton, NAME)

        smoothing = read(props, NAME, "smoothing", 0.1)
        alpha = read(props, NAME, "alpha", 0.5)
        self.perturbation = props.get("perturbation", None)        # Φ texture or None
        if self.perturbation is not None and not isinstance(self.perturbation, mi.Texture):
            raise ValueError(f"{NAME}: 'perturbation' must be a nested texture (e.g. "
                             f"type 'noise'), got {type(self.perturbation).__name__}")
        phi_at = read(props, NAME, "phi_at", "point")
        self.deformation = props.get("deformation", None)          # Ω⁻¹ texture (§3)
        to_world = props.get("to_world", None)     # H, S and Φ moved together (§4.1)
        self.field = build_field(
            self.boundary, skeleton, projection=projection, smoothing=smoothing,
            perturbation=_phi_function(self.perturbation), alpha=alpha, phi_at=phi_at,
            span=span, owner=NAME,
            attach=None if self.deformation is None else
            (lambda field: attach_deformation(self.deformation, field, NAME)),
            to_world=None if to_world is None else np.array(to_world.matrix))

        self._parse_appearance(props, NAME)
        self._update_bounds()

    # -- Mitsuba interface -----------------------------------------------------------
    def traverse(self, cb):
        flags = mi.ParamFlags.Differentiable
        cb.put("alpha", self.field.params["alpha"], flags)
        cb.put("smoothing", self.field.params["smoothing"], mi.ParamFlags.NonDifferentiable)
        if "span" in self.field.params:
            cb.put("span", self.field.params["span"], flags)
        self._traverse_appearance(cb)     # density, exponent, albedo(s), emission
        for name in ("perturbation", "deformation"):
            obj = getattr(self, name)
            if obj is not None:
                cb.put(name, obj, flags)
        if isinstance(self.field, TransformedField):
            # differentiable: TransformedField.refresh derives T⁻¹ with its derivatives
            # (fits of the placement, fit.params.Placement)
            cb.put("to_world", self.field.to_world, flags)

    def parameters_changed(self, keys=[]):
        # mi.traverse writes new values in place, as literals: make them opaque again so
        # the next render reuses the compiled kernel.
        dr.make_opaque(*self.field.params.values())
        # the load-time rules of alpha, smoothing and span, then the appearance's
        check_params(NAME, self.field.params, NAME)
        self._appearance_changed(NAME)    # density, exponent, albedo, emission
        self.field.update()   # the skin's prisms follow span and alpha
        if isinstance(self.field, TransformedField):
            self.field.refresh()
        self._update_bounds()

    def to_string(self):
        lo, hi = self.bbox_arrays
        skel = self.field.skeleton
        return (f"HypertextureMedium[\n  boundary = {self.boundary.describe()},\n"
                f"  skeleton = {skel!r},\n  projection = {self.field.projection},\n"
                f"  perturbation = {type(self.perturbation).__name__ if self.perturbation else None},\n"
                f"  phi_at = {self.field.phi_at},\n  profile = {self.profile},\n"
                f"  alpha = {float(self.field.params['alpha'][0])},\n"
                f"  density = {float(self.density[0])},\n"
                f"  bbox = [{lo.tolist()}, {hi.tolist()}]\n]")


def _phi_function(texture):
    """A callable point → Φ for the field, or None without a perturbation."""
    if texture is None:
        return None
    noise = getattr(texture, "noise", None)
    if noise is not None:           # our own solid noise: call it directly
        return noise.eval

    def phi(p):
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.p = p
        return texture.eval_1(si)
    return phi


def _skin_props(props):
    """(skeleton, span) of projection 'skin': no skeleton (H is the primitive), a span."""
    if "skeleton" in props:
        raise ValueError(f"{NAME}: 'skeleton' is not used by projection 'skin' (the "
                         "boundary mesh itself is the projection primitive); remove it")
    if "span" not in props:
        raise ValueError(f"{NAME}: projection 'skin' needs 'span', the depth of the skin "
                         "(a positive length)")
    return None, read(props, NAME, "span", 0.0)


def _resolve(spec: str) -> str:
    """Resolve an OBJ skeleton path like Mitsuba resolves scene files."""
    if not spec.strip().lower().endswith(".obj"):
        return spec
    resolved = str(mi.file_resolver().resolve(spec.strip()))
    return resolved if os.path.isfile(resolved) else spec


def register():
    mi.register_medium(NAME, lambda props: HypertextureMedium(props))
