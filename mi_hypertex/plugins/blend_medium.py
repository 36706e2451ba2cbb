"""The ``hypertexture_blend`` medium: several ``hypertexture`` objects blended into one
(paper §2.3)."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..field.blend import BlendField
from ..validation import check_params, read
from .medium import FieldMedium, HypertextureMedium

NAME = "hypertexture_blend"


class HypertextureBlendMedium(FieldMedium):
    r"""
    Blended hypertextures (:monosp:`hypertexture_blend`)
    ----------------------------------------------------

    Several perturbed objects merged into one (Dischler §2.3, Fig. 7):

    .. math::  W = \frac{\sum_i m_i W_i}{\sum_i m_i}, \qquad
               m_i = \left(\frac{\sigma_i G_iR_i}{G_iP}\right)^{1/pw}, \qquad
               \sigma_t = \text{density}\cdot\text{profile}(W)

    Each member is a nested ``hypertexture`` medium (any names), with its own boundary,
    skeleton, projection, perturbation, α and phi_at.  Only the members' *fields* are
    used: their density, albedo, profile and phase are ignored; the blend's own
    ``profile``, ``exponent``, ``density``, ``albedo`` (or ``albedo_skeleton`` +
    ``albedo_boundary``, a ramp along the blended W) and nested phase apply, with the
    meanings and defaults of ``hypertexture``.

    .. pluginparameters::

     * - (nested media)
       - ``hypertexture``
       - The objects to blend. (at least 2)
     * - pw
       - |float|
       - Blending exponent (> 0). pw → 0 tends to the unblended union (W → maxᵢ Wᵢ);
         larger pw blends more smoothly and shrinks the objects. JIT variable,
         differentiable. (Default: 0.5)
       - |exposed|, |differentiable|
     * - profile, exponent, density, albedo, albedo_skeleton, albedo_boundary, phase,
         majorant_resolution
       -
       - As in ``hypertexture``.
     * - emission, emission_skeleton, emission_boundary, temperature_skeleton,
         temperature_boundary, emission_scale
       -
       - As in ``hypertexture`` (ramps along the blended W); rendered by
         ``hypertexture_volpath`` only. (Default: none)
     * - (members' emission)
       -
       - Instead of the blend's own emission, members may emit: Le = Σᵢ (mᵢ/Σⱼmⱼ)·Leᵢ,
         each member's Leᵢ as in ``hypertexture`` along its own Wᵢ (its
         ``emission_scale`` and temperatures traversed under its name). A flame member
         blended with a smoke member that does not emit: the smoke pours out of the
         flame, glowing where the flame's weight is. Either the blend or its members
         emit, not both.

    The weights use σᵢGᵢRᵢ (the perturbed radius; the paper's GᵢRᵢ where σ = 1), so mᵢ
    increases with Wᵢ.  Bounds are the union of the members' bounds (W is a convex
    combination of the Wᵢ).  ``mi.traverse`` lists ``pw``, ``density``, ``exponent``,
    the albedo, and each member under its name (``<name>.alpha``,
    ``<name>.perturbation.offset``, …).  The ``hypertexture_surface`` shape accepts a
    blend as its ``field``; ``hypertexture_raymarch`` too, but not in ``safe`` mode.

    .. code-block:: xml

        <medium type="hypertexture_blend" name="interior">
            <float name="pw" value="0.5"/>
            <float name="density" value="20"/>
            <medium type="hypertexture" name="a">
                <shape type="sphere" name="boundary"/>
                <string name="skeleton" value="point 0 0 0"/>
            </medium>
            <medium type="hypertexture" name="b">
                <shape type="sphere" name="boundary">
                    <point name="center" x="1" y="0" z="0"/>
                </shape>
                <string name="skeleton" value="point 1 0 0"/>
            </medium>
        </medium>
    """

    #: Its parameters' rules in mi_hypertex.validation (used by check_traversed).
    VALIDATION_KIND = "hypertexture_blend"

    def __init__(self, props: mi.Properties):
        mi.Medium.__init__(self, props)
        self.m_is_homogeneous = False
        self.m_has_spectral_extinction = False
        self.members = {}                               # name -> HypertextureMedium
        for key in props.keys():
            value = props.get(key)
            if isinstance(value, HypertextureMedium):
                self.members[key] = value
            elif isinstance(value, mi.Medium):
                raise ValueError(f"{NAME}: nested medium '{key}' must be of type "
                                 f"'hypertexture', got {type(value).__name__}")
        if len(self.members) < 2:
            raise ValueError(f"{NAME}: needs at least 2 nested 'hypertexture' media to "
                             f"blend, got {len(self.members)}")
        pw = read(props, NAME, "pw", 0.5)
        self.field = BlendField([m.field for m in self.members.values()], pw, NAME)
        self._parse_appearance(props, NAME)
        #: the members whose emission the blend weighs (empty: the blend's own, or none)
        self.emitting = [m for m in self.members.values() if m.has_emission]
        if self.emitting and self.emission_model.mode is not None:
            names = [n for n, m in self.members.items() if m.has_emission]
            raise ValueError(f"{NAME}: give the emission either on the blend or on its "
                             f"members, not both (the blend has "
                             f"{self.emission_model.describe()}; members {names} emit)")
        self._update_bounds()

    # -- emission of the members ----------------------------------------------------
    @property
    def has_emission(self) -> bool:
        return self.emission_model.mode is not None or bool(self.emitting)

    def _members_le(self, mei, sample, active):
        """Σᵢ weightᵢ·Leᵢ(Wᵢ) over the emitting members (weights from the blend's own
        evaluation ``sample``, which sum to 1 where some member's ray hit its H)."""
        le = mi.Spectrum(0.0)
        for member, s, weight in zip(self.members.values(), sample.members,
                                     sample.weights):
            if member.has_emission:
                model = member.emission_model
                le += weight * model.eval(mei, s.w if model.needs_w else None, active)
        return le

    def emission(self, mei, active=True):
        if not self.emitting:
            return super().emission(mei, active)
        return self._members_le(mei, self.field.eval(mei.p, active), active)

    def emission_bound(self) -> float:
        # a convex combination of the members' Le is bounded by the largest of their bounds
        if not self.emitting:
            return super().emission_bound()
        return max(m.emission_bound() for m in self.emitting)

    def collision_coefficients(self, mei, active=True):
        if not self.emitting:
            return super().collision_coefficients(mei, active)
        sample = self.field.eval(mei.p, active)
        sigma_s, sigma_n, sigma_t = self._coefficients(mei, sample.w, active)
        return sigma_s, sigma_n, sigma_t, self._members_le(mei, sample, active)

    def traverse(self, cb):
        flags = mi.ParamFlags.Differentiable
        cb.put("pw", self.field.params["pw"], flags)
        self._traverse_appearance(cb)
        for name, member in self.members.items():
            cb.put(name, member, flags)

    def parameters_changed(self, keys=[]):
        dr.make_opaque(self.field.params["pw"])
        check_params(NAME, self.field.params, NAME)      # the load-time rule of pw
        self._appearance_changed(NAME)
        self._update_bounds()           # a member's alpha may have moved its bounds

    def to_string(self):
        lo, hi = self.bbox_arrays
        return (f"HypertextureBlendMedium[\n  members = {list(self.members)},\n"
                f"  pw = {float(self.field.params['pw'][0])},\n  profile = {self.profile},\n"
                f"  density = {float(self.density[0])},\n"
                f"  emission = {self._describe_emission()},\n"
                f"  bbox = [{lo.tolist()}, {hi.tolist()}]\n]")

    def _describe_emission(self):
        if not self.emitting:
            return self.emission_model.describe()
        return "; ".join(f"{n}: {m.emission_model.describe()}"
                         for n, m in self.members.items() if m.has_emission)


def register():
    mi.register_medium(NAME, lambda props: HypertextureBlendMedium(props))
