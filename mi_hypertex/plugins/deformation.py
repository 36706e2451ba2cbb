"""The ``particle_deformation`` texture: the paper's animated deformation (§3) as a
nested texture named ``deformation`` inside a ``hypertexture`` medium."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..deform import ParticleDeformation
from ..deform.model import PARAMS
from ..deform.particles import perturbed_support

NAME = "particle_deformation"

#: Discrete options: name -> default.
_OPTIONS = {"mode": "spring", "scheme": "exact", "modulation": "none", "spacing": None,
            "fps": 24.0, "substeps": 1, "max_substeps": 100_000, "wind_seed": 0,
            "lookup": "baked", "bake_pitch": None}


class ParticleDeformationTexture(mi.Texture):
    r"""
    Particle deformation (:monosp:`particle_deformation`)
    ------------------------------------------------------

    Dischler's deformation by smoothed particles (§3, Fig. 9, 11, 12): particles fill H
    (a regular grid inside H by ray parity, plus H's mesh vertices; with α > 0 the grid
    also fills H scaled by 1 + α about the skeleton, where hairs and picks live, for
    the α the scene loads with), each hangs on a
    spring-damper at its rest position xᵢ(0) (``m ẍ = m g − k x − f ẋ + F``, x the
    displacement), is pushed by gravity, a constant force and a noise wind, and is
    stepped in time in Dr.Jit over all particles at once.  The field then evaluates W
    on the original H at the inverse deformation (§3)

    .. math::  \Omega^{-1}(P) = P + s\,\frac{\sum_i K(|P - x_i(t)|)\,(x_i(0) - x_i(t))}
               {\sum_i K(|P - x_i(t)|)},\qquad K(r) = \Big(\frac{(R - r)_+}{R\,r}\Big)^2

    (inverse distance with cutoff radius R, zero displacement blended in smoothly where
    no particle is within reach, see :mod:`mi_hypertex.deform.inverse`), found through a
    uniform voxel grid of the current particles rebuilt at every time change (and, by
    default, sampled onto a lattice that renders interpolate, see ``lookup``).  Nest it
    in a ``hypertexture`` medium as ``<texture type="particle_deformation"
    name="deformation">``; the medium, ``hypertexture_surface`` and
    ``hypertexture_raymarch`` all see the deformed field.

    .. pluginparameters::

     * - mode
       - |string|
       - ``spring``: springs to the rest positions, Ω moves the object and its bounds.
         ``burning`` (Fig. 12 right): no springs, particles pushed away from the
         skeleton by ``burn_strength``; only the point where Φ is evaluated is deformed.
         (Default: ``spring``)
     * - scheme
       - |string|
       - ``exact`` (closed-form step of each linear spring-damper, unconditionally
         stable), ``semi_implicit_euler`` or ``explicit_euler`` (the paper's; refused
         with springs and no friction, where it is unstable at every step size).
         Conditionally stable schemes take sub-steps from their stability limit.
         (Default: ``exact``)
     * - mass
       - |float|
       - Particle mass m (> 0). JIT variable. (Default: 1)
       - |exposed|
     * - stiffness
       - |float|
       - Spring stiffness k (> 0); when modulated, at H's particles farthest from the
         skeleton and beyond (the fur; in a skin: at the tips). JIT variable.
         (Default: 50)
       - |exposed|
     * - stiffness_axis
       - |float|
       - Stiffness on the skeleton (the rigid "deepest interior", > 0; in a skin: on
         H, the roots). JIT variable. (Default: 100 × stiffness)
       - |exposed|
     * - modulation
       - |string|
       - k along u = min(1, distance to the skeleton / largest such distance of a
         particle in H; in a skin u = h/h_top, the height above H): ``none`` (k =
         stiffness), ``linear`` (k_axis + (k − k_axis)·u), ``exponential``
         (k_axis·(k/k_axis)^u). (Default: ``none``)
     * - friction
       - |float|
       - Friction coefficient f (≥ 0), force −f·ẋ. JIT variable. (Default: 1)
       - |exposed|
     * - gravity
       - |vector|
       - Acceleration g. JIT variable. (Default: 0, 0, 0)
       - |exposed|
     * - force
       - |vector|
       - Constant external force F on every particle. JIT variable. (Default: 0, 0, 0)
       - |exposed|
     * - wind_strength
       - |float|
       - Wind force scale (≥ 0); 0 traces no wind code. JIT variable. (Default: 0)
       - |exposed|
     * - wind_frequency
       - |float|
       - Spatial frequency of the wind noise (cells per unit length, > 0). JIT variable.
         (Default: 0.5)
       - |exposed|
     * - wind_rate
       - |float|
       - How fast the gusts change (noise cells per second, ≥ 0). JIT variable.
         (Default: 0.5)
       - |exposed|
     * - wind_direction
       - |vector|
       - Mean wind, relative to the gusts: wind = strength·(direction + N(q)), N three
         decorrelated Perlin fBm channels in [−1, 1]. JIT variable. (Default: 1, 0, 0)
       - |exposed|
     * - wind_seed
       - |int|
       - Seed of the wind noise (channels use seed, seed + 1, seed + 2). (Default: 0)
     * - burn_strength
       - |float|
       - ``burning`` mode: outward force away from the skeleton (in a skin: along the
         interpolated normal; ≥ 0). JIT variable. (Default: 1)
       - |exposed|
     * - spacing
       - |float|
       - Pitch of the particle grid inside H (in a skin also the most distance
         between a vertex column's particles). (Default: longest side of H's box / 12;
         in a skin H's mean edge)
     * - cutoff
       - |float|
       - Kernel radius R (> 0; ≥ √3·spacing keeps constant motions exact inside H).
         JIT variable (a change rebuilds the grid). (Default: 2 × spacing)
       - |exposed|
     * - lookup
       - |string|
       - How samples evaluate Ω⁻¹: ``baked`` (the kernel sum sampled on a lattice after
         each time change, trilinear per sample: 8 gathers, continuous, exact for
         constant motions) or ``particles`` (the kernel sum over the particles of the 27
         voxels around every sample, the paper's way; slower; not in a skin in
         ``spring`` mode, whose fold check is proved on the lattice). (Default:
         ``baked``)
     * - bake_pitch
       - |float|
       - Lattice pitch of ``baked``. (Default: cutoff / 6)
     * - time
       - |float|
       - Simulated time in seconds (≥ 0). Traversed: setting it advances the simulation
         (simulated frames are cached; going back reuses the cache) without recompiling.
         (Default: 0)
       - |exposed|
     * - fps
       - |float|
       - Frames per second of the simulation: one frame step is 1/fps. (Default: 24)
     * - substeps
       - |int|
       - Least sub-steps per frame (forces are sampled once per sub-step). (Default: 1)
     * - max_substeps
       - |int|
       - Most sub-steps per frame a stability limit may ask for; beyond, a clear error.
         (Default: 100000)

    Inside a texel skin (``projection="skin"``: fur on any surface waving in the wind)
    everything is measured from H instead of a skeleton (:mod:`mi_hypertex.deform.skin`):
    the particles are the lattice nodes in the skin's prisms, a column over each vertex
    of H from root to tip, and a halo within the cutoff; u = h/h_top sets the stiffness;
    ``burning`` pushes along the interpolated normal.  Every new time (and span or α)
    checks that the deformation does not fold the skin (a proved lower bound of
    det ∂Ω⁻¹/∂P on the baked lattice wherever Ω⁻¹ may map into the skin); otherwise a
    ``SkinFoldError`` names the forces and the factor on the displacements that keeps
    the skin fold-free.

    Evaluated as a texture it returns the displacement Ω⁻¹(p) − p (``eval_3``) or its
    length (``eval``, ``eval_1``), useful to look at the motion.  Bounds: the medium's
    box grows along each axis by the particles' largest displacement that way (a proved
    bound, see ``ParticleDeformation.deformed_bounds``); the container
    shape must enclose it (``mi_hypertex.check_scene`` warns otherwise).  Parameters are
    not differentiable (the simulation is detached).

    .. code-block:: xml

        <medium type="hypertexture" name="interior">
            <shape type="ply" name="boundary"><string name="filename" value="meshes/pawn.ply"/></shape>
            <string name="skeleton" value="segment 0 0.1 0 0 1.6 0"/>
            <texture type="particle_deformation" name="deformation">
                <float name="stiffness" value="30"/>
                <string name="modulation" value="exponential"/>
                <float name="wind_strength" value="4"/>
                <float name="time" value="1.5"/>
            </texture>
        </medium>
    """

    #: Its parameters' rules in mi_hypertex.validation (used by check_traversed).
    VALIDATION_KIND = "particle_deformation"

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        options = {k: props.get(k, d) if k in props else d for k, d in _OPTIONS.items()}
        values = {k: _value(props.get(k)) for k in PARAMS if k in props}
        self.model = ParticleDeformation(owner=NAME, **options, **values)

    # -- evaluation -------------------------------------------------------------------
    def _displacement(self, si, active=True):
        if not self.model.bound:
            return mi.Vector3f(0.0)
        return self.model.displacement(si.p, active)

    def eval(self, si, active=True):
        return mi.UnpolarizedSpectrum(dr.norm(self._displacement(si, active)))

    def eval_1(self, si, active=True):
        return dr.norm(self._displacement(si, active))

    def eval_3(self, si, active=True):
        return mi.Color3f(self._displacement(si, active))

    def mean(self):
        if not self.model.bound:
            return 0.0
        return float(dr.mean(dr.norm(self.model.u))[0])

    def max(self):
        return self.model.bound_margin() if self.model.bound else 0.0

    def is_spatially_varying(self):
        return True

    # -- parameters -------------------------------------------------------------------
    def traverse(self, cb):
        for name, value in self.model.params.items():
            cb.put(name, value, mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys=[]):
        self.model.refresh()

    def to_string(self):
        return repr(self.model)


def attach(texture, field, owner: str) -> None:
    """Bind a ``deformation`` texture to a medium's field (its H and skeleton)."""
    model = getattr(texture, "model", None)
    if not isinstance(model, ParticleDeformation):
        raise ValueError(f"{owner}: 'deformation' must be a nested '{NAME}' texture, got "
                         f"{type(texture).__name__}")
    if field.skin is not None:          # projection 'skin': measured from H instead
        model.bind_skin(field.skin)
    else:
        model.bind(field.boundary, field.primitives, perturbed_support(field))
    field.deformation = model


def _value(v):
    """A property as a float or a 3-tuple (vectors, points, or 'x, y, z' strings)."""
    if isinstance(v, (bool, int, float, str)) or v is None:
        return v                       # strings 'x, y, z' are parsed by the rules
    try:
        return tuple(float(x) for x in v)
    except TypeError:
        raise ValueError(f"{NAME}: expected a number or a vector, got {v!r}") from None


def register():
    mi.register_texture(NAME, lambda props: ParticleDeformationTexture(props))
