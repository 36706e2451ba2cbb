r"""Proved upper bounds of W over axis-aligned boxes (the majorant grid's maths).

For a box B with centre c and half-diagonal h, :func:`w_upper` returns W⁺(B) with
W(P) ≤ W⁺(B) for every P ∈ B, from the structure of

    W = 1 − GP / (σ·GR),   σ = 1 + α/2·(1 − Φ),   Φ ∈ [−v, v] (v = min(1, |amplitude|))

(paper §2.1; :mod:`..pseudo_implicit`).  Since GP ≥ 0, GR > 0 and σ ≥ 1,

    W ≤ 1 − GP⁻ / (σ⁺·GR⁺)   whenever  GP ≥ GP⁻ ≥ 0,  σ ≤ σ⁺,  GR ≤ GR⁺   on B.

The three bounds, each proved for every projection and ``phi_at`` the field supports:

GP⁻ (distance to the skeleton).  ``closest``: GP = d_S(P), the distance from P to S.
``smooth``: GP = Σwᵢ·GᵢP/Σwᵢ with wᵢ ≥ 0 is a mean of distances to primitives, each ≥
d_S(P).  So GP ≥ d_S(P) for both.  A skeleton of points gives the exact distance from
the box to the nearest point (|max(lo − G, 0, G − hi)|); otherwise d_S is 1-Lipschitz,
so d_S(P) ≥ d_S(c) − h.

GR⁺ (distance to the boundary).  R lies on H and G on S (``closest``), so GR ≤
max{|r − g| : g ∈ S, r ∈ H}; ``smooth`` averages such distances.  |r − g| is convex in
g and r, so its maximum over S (a union of points, segments, triangles) and over H (in
its convex hull) is reached at vertices: mesh vertices of H, or for a round sphere
(centre C, radius ρ) |C − g| + ρ, or the corners of H's box for other shapes.
For a sphere H and one point skeleton G, |C − G| = e < ρ, R is the exit of the ray from
G along u = (P − G)/GP: GR = g(u) = s + √(s² + ρ² − e²), s = u·(C − G), and along the
unit sphere of directions |∂g/∂u| ≤ T = (ρ + e)e/√(ρ² − e²), |∂R/∂u| ≤ K = √(T² + (ρ + e)²)
(R = G + g(u)·u with u ⊥ ∂u).  Every P ∈ B ⊂ ball(c, h) sees G under a direction within
θ = asin(h/|c − G|) of u_c (θ = π when |c − G| ≤ h), so GR ≤ min(ρ + e, g(u_c) + T·θ).

σ⁺ (perturbation).  σ ≤ 1 + α/2·(1 − Φ⁻) for any lower bound Φ⁻ of Φ on B:
- no perturbation: σ = 1;
- always: Φ ≥ −v (the noise's ``value_bound``; −1 for any other texture, clamped);
- ``phi_at='point'`` with our Perlin noise: Φ ≥ Φ⁻(B), the enclosure of Φ on the box
  (``noise.box_interval``: interval and mean-value forms of the gradient-noise polynomial
  inside each lattice cell the box meets, octave by octave, composed through the fractal,
  the amplitude and the clamp; trivial only for octaves much finer than the box);
- ``phi_at='point'`` with our Worley noise: Φ(P) ≥ Φ(c) − ω(h), ω a proved modulus of
  continuity of Φ (:class:`NoiseSpread`);
- ``phi_at='boundary'``, sphere H and one point skeleton: Φ(R(u)) ≥ Φ(R(u_c)) − ω(K·θ);
- other ``phi_at='boundary'`` cases (R jumps across equidistant regions of S or across a
  non-convex H): only Φ ≥ −v.

ω (:class:`NoiseSpread`) refines the noise's Lipschitz bound (``lipschitz_bound``) per
octave.  Octave o is the normalised basis n (|n| ≤ 1, Lipschitz L_n per noise unit:
Perlin 53/(4√3), Worley 2 or 4) at a rotated, shifted λᵒ·q, q = p ⊙ f + offset, so
|n_o(x) − n_o(y)| ≤ min(2, L_n·λᵒ·f_max·r) for |x − y| ≤ r (and ≤ min(1, …) for |n_o|).
With weights gᵒ/G (G = Σgᵒ): fbm (and none) |ΔF| ≤ Σ gᵒ/G·min(2, L_n λᵒ f r);
turbulence (F = 2t − 1, t = Σgᵒ|n_o|/G) |ΔF| ≤ 2·Σ gᵒ/G·min(1, L_n λᵒ f r);
squared turbulence (F = 2t² − 1, t ∈ [0, 1]) |ΔF| ≤ min(2, 4·Σ gᵒ/G·min(1, L_n λᵒ f r));
Φ = clamp(a·F, ±1) is |a|-Lipschitz in F and its range is 2 wide: ω(r) = min(2, |a|·|ΔF|).
Without the caps this is exactly ``lipschitz_bound``·r; the caps matter at the coarse
octaves' scale, where a Lipschitz bound alone is useless.

Outside H (:mod:`._outside`): on boxes proved to lie outside H at a distance ≥ D⁻,
GR ≤ GP − D, so W ≤ 1 − GP⁺/(σ⁺·(GP⁺ − D⁻)) as well; W⁺ is the smaller of the two.  This
clears the empty space around a non-convex mesh, which the global GR⁺ cannot.  The
shrink certificate (:mod:`._outside`) bounds GR itself: GR ≤ λ·GP wherever the point
G + λ(P − G) is proved outside H (for every P of the box and every primitive that can
be closest there), so W ≤ 1 − 1/(σ⁺·λ), ≤ 0 for λ < 1/σ⁺; it is what proves the
shell empty where the ray from the skeleton leaves H far from P (GR ≪ GP − D).

Deformations (§3, :mod:`...deform`): Ω⁻¹(P) − P ∈ [δ⁻, δ⁺] per axis everywhere
(``inverse_offset_range``).  ``spring`` (W_def(P) = W(Ω⁻¹(P))):
W_def⁺(B) = W⁺(B + [δ⁻, δ⁺]), the undeformed field's bound on the shifted, grown box.  ``burning`` (Φ at Ω⁻¹(q)):
Φ⁻ from the noise at the centre shifted by (δ⁻ + δ⁺)/2 and a radius grown by |δ⁺ − δ⁻|/2
(Perlin: the enclosure on the box [lo + δ⁻, hi + δ⁺], which holds every Ω⁻¹(P), P ∈ B).

Moved fields (``to_world``, :class:`...transform.TransformedField`): W_T(P) = W(T⁻¹P)
with T a similarity, so W_T⁺(B) = W⁺(B'), B' ⊇ T⁻¹(B) the local axis-aligned box of the
moved box (centre T⁻¹c, half-extents |A|·e for T⁻¹ = A·x + b), grown by the rounding of
the float32 map (:class:`MovedBound`); the grid itself stays in world space.

Blends (§2.3): W = Σmᵢ·Wᵢ/Σmᵢ with mᵢ ≥ 0 over the members whose ray hit (W_MISS = −1
elsewhere) is a convex combination, so W ≤ maxᵢ W⁺ᵢ(B).

Texel skins (``projection='skin'``, :mod:`._skin`): W = 1 − h/(σ·span) in a prism,
W_MISS outside every prism, so W⁺ = 1 − h⁻/(σ⁺·span) with h⁻ from the prisms' height
slabs that may meet the cell, and W_MISS on cells that provably meet no prism.

Parameter intervals (:func:`interval_params`, a fit's box around its current values, so
that its steps reuse one grid): with α ∈ [α⁻, α⁺], σ ≤ 1 + α⁺/2·(1 − Φ⁻) since 1 − Φ⁻ ≥ 0,
and {W > 0} lies in the support box at α⁺; the outside bound takes the largest
smoothing; for Perlin noise at P, Φ⁻ is the enclosure over the box and over frequency,
offset and amplitude intervals together (``noise.box_interval(ranges=…)``).  Every
value inside the intervals then has σt ≤ μ̄ on every cell (tests/test_fit_grid.py samples
it densely).

Float32 rounding: W⁺ is raised by :data:`W_MARGIN` and Φ⁻ lowered by :data:`PHI_MARGIN`;
they cover the rounding of GP, GR and σ and a float32 noise lattice of up to ~10³ cells
of coordinate magnitude (the medium evaluates the same code at the same points).
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ...geometry.boundary import box_corners, round_sphere
from ..lipschitz import sphere_constants
from ..transform import TransformedField
from ...noise import NOISE_INTERVAL_PARAMS, PERLIN_LIPSCHITZ, WORLEY_LIPSCHITZ, box_interval
from ...numerics import opaque_point, opaque_vector, safe_div, safe_normalize
from ..pseudo_implicit import W_MISS
from ._outside import (SHRINK_SPACING, SphereShrink, mesh_cell_outside, prefetch_lattice,
                       shrink_grid, sphere_box_outside)
from ._skin import skin_cells

#: Absolute margin added to W⁺ (W ∈ (−∞, 1]; covers float32 rounding of W's terms).
W_MARGIN = 1e-4
#: Absolute margin subtracted from Φ⁻ (rounding of the noise and of R).
PHI_MARGIN = 1e-3


class FieldBound:
    """The scalar constants of the bounds for one :class:`Field`, read from its current
    parameters (opaque JIT scalars, so new values never recompile the build kernel)."""

    def __init__(self, field, noise, ranges=None):
        self.field = field
        # parameter intervals (:func:`interval_params`): the bounds hold over all of them
        ranges = dict(ranges or {})
        self.alpha = (_opaque(float(np.max(ranges.pop("alpha")[1]))) if "alpha" in ranges
                      else None)
        self.smoothing = (_opaque(float(np.max(ranges.pop("smoothing")[1])))
                          if "smoothing" in ranges else None)
        self.noise_ranges = {k: tuple(opaque_vector(np.broadcast_to(np.asarray(x, float),
                                                                      (3,)))
                                      if k != "amplitude" else _opaque(float(np.ravel(x)[0]))
                                      for x in v)
                             for k, v in ranges.items()} or None
        self.skin = field.skin                       # texel skin: bounds of ``._skin``
        skel = field.skeleton
        self.cells = None                  # per-cell data of ``prepare``
        self.shrink = None                 # the shrink certificate's outside test
        if self.skin is not None:
            self.points_only = self.sphere_point = self.smooth = False
            self.sphere = self.outside_mode = None
        else:
            self.points_only = len(skel.points) == skel.count
            self.sphere = round_sphere(field.boundary.shape)          # (C, ρ) or None
            one_point = skel.count == 1 and len(skel.points) == 1
            self.sphere_point = self.sphere is not None and one_point  # GR = g(u) exactly
            if self.sphere_point:
                sp = sphere_constants(*self.sphere, skel.points[0])
                self.geometry = {"G": opaque_point(sp.g),
                                 "CG": opaque_vector(sp.centre - sp.g),
                                 "rho": _opaque(sp.rho), "e": _opaque(sp.e),
                                 "rho2_e2": _opaque(sp.rho2_e2), "T": _opaque(sp.t),
                                 "K": _opaque(sp.k)}
            self.gr_max = _opaque(_gr_max(field.boundary, skel, self.sphere) * (1.0 + 1e-5))
            # the outside bound (``_outside``): exact for a sphere, clusters for a mesh; not
            # needed where GR is already exact (sphere and one point)
            if self.sphere_point:
                self.outside_mode = None
            elif self.sphere is not None:
                self.outside_mode = "sphere"
                self.centre, self.rho = opaque_point(self.sphere[0]), _opaque(self.sphere[1])
            elif field.boundary.mesh_arrays() is not None:
                self.outside_mode = "mesh"
            else:
                self.outside_mode = None
            self.smooth = field.projection == "smooth" and skel.count > 1
            # the shrink certificate (``_outside``): GR ≤ λ·GP where G + λ(P − G) is
            # outside H; a sphere's test is exact, a mesh's grid is built in ``prepare``
            self.shrink = (SphereShrink(self.centre, self.rho)
                           if self.outside_mode == "sphere" else None)
        # a deformation: Ω⁻¹(P) − P ∈ [δ⁻, δ⁺] (opaque: a new time does not recompile)
        deform = field.deformation
        self.shift = self.phi_shift = self.phi_box = None
        if deform is not None:
            d_lo, d_hi = deform.inverse_offset_range()
            if deform.moves_object:          # spring: W at Ω⁻¹(P), P in the box
                self.shift = (opaque_vector(d_lo), opaque_vector(d_hi))
            else:                            # burning: only Φ's argument moves
                self.phi_shift = (opaque_vector(0.5 * (d_lo + d_hi)),
                                  _opaque(0.5 * float(np.linalg.norm(d_hi - d_lo))))
                self.phi_box = (opaque_vector(d_lo), opaque_vector(d_hi))

        # how Φ is bounded (a Python choice: it decides which code is traced)
        if field.perturbation is None:
            self.phi_mode = "none"
        elif noise is None:
            self.phi_mode = "range"                  # a foreign texture: Φ ∈ [−1, 1]
        elif field.phi_at == "point":
            self.phi_mode = "point"
        elif self.sphere_point:
            self.phi_mode = "boundary_sphere"
        else:
            self.phi_mode = "range"
        if self.noise_ranges is not None and (noise is None or not (
                self.phi_mode == "point" and noise.basis == "perlin")):
            self.phi_mode = "range"    # only the Perlin enclosure takes parameter intervals
        v = 1.0 if noise is None else noise.value_bound()
        if noise is not None and "amplitude" in ranges:
            v = min(1.0, float(np.max(np.abs(np.ravel(ranges["amplitude"])))))
        self.phi_floor = _opaque(-v)
        self.spread = NoiseSpread(noise) if noise is not None else None
        self.noise = noise

    def prepare(self, cell_lo, cell_hi, clusters, max_voxels=None):
        """Per-cell work done once before the sub-box kernel (a mesh's outside test, a
        skin's prism test).  ``max_voxels``: the most voxels of a mesh's distance grids
        (default :data:`._outside.MAX_VOXELS`)."""
        if self.shift is not None:
            cell_lo, cell_hi = cell_lo + self.shift[0], cell_hi + self.shift[1]
        if self.skin is not None:
            self.cells = skin_cells(self.skin, cell_lo, cell_hi)
        elif self.outside_mode == "mesh":
            c = 0.5 * (cell_lo + cell_hi)
            half = 0.5 * dr.norm(cell_hi - cell_lo)
            edge = SHRINK_SPACING * float(np.max(np.array(half)))
            # the lattice's distance transform runs beside the shrink grid's
            prefetch_lattice(self.field.boundary, c, half, clusters, max_voxels)
            self.shrink = shrink_grid(self.field.boundary, edge, max_voxels)
            self.field.outside = self.shrink     # the same test at one point (Field.eval)
            self.cells = mesh_cell_outside(self.field.boundary, c, half, clusters,
                                           max_voxels)

    def w_upper(self, lo, hi, cell=None):
        """W⁺ over the boxes [lo, hi] (mi.Point3f per lane), ``cell`` the index of the
        grid cell holding each box (for the per-cell data of :meth:`prepare`)."""
        field = self.field
        if self.shift is not None:           # spring: the preimage box of [lo, hi]
            lo, hi = lo + self.shift[0], hi + self.shift[1]
        c = 0.5 * (lo + hi)
        h = 0.5 * dr.norm(hi - lo)
        mid, grow = self.phi_shift if self.phi_shift is not None else (0.0, 0.0)
        gp_lo = self._gp_lower(c, lo, hi, h) if self.skin is None else None
        gr_hi = mi.Float(self.gr_max) if self.skin is None else None
        theta = None
        if self.sphere_point:
            geo = self.geometry
            to_c = c - geo["G"]
            dist = dr.norm(to_c)
            u = safe_normalize(to_c, mi.Vector3f(0.0, 0.0, 1.0))
            theta = dr.select(dist > h, dr.asin(dr.minimum(safe_div(h, dist), 1.0)), dr.pi)
            s = dr.dot(u, geo["CG"])
            g = s + dr.safe_sqrt(s * s + geo["rho2_e2"])
            gr_hi = dr.minimum(geo["rho"] + geo["e"], g + geo["T"] * theta)
        sigma_hi = mi.Float(1.0)
        if self.phi_mode != "none":
            phi_lo = mi.Float(self.phi_floor)
            if self.phi_mode == "point" and self.noise.basis == "perlin":
                # the noise's enclosure on the box (burning: grown by Ω⁻¹'s offset range)
                box = (lo, hi) if self.phi_box is None else (lo + self.phi_box[0],
                                                             hi + self.phi_box[1])
                phi_lo = dr.maximum(phi_lo, box_interval(self.noise, *box,
                                                         ranges=self.noise_ranges)[0]
                                    - PHI_MARGIN)
            elif self.phi_mode == "point":
                phi = dr.clip(field.perturbation(c + mid), -1.0, 1.0)
                phi_lo = dr.maximum(phi_lo, phi - self.spread(h + grow) - PHI_MARGIN)
            elif self.phi_mode == "boundary_sphere":
                r = geo["G"] + u * g + mid
                phi = dr.clip(field.perturbation(r), -1.0, 1.0)
                phi_lo = dr.maximum(phi_lo, phi - self.spread(geo["K"] * theta + grow)
                                    - PHI_MARGIN)
            alpha = field.params["alpha"] if self.alpha is None else self.alpha
            sigma_hi = 1.0 + 0.5 * alpha * (1.0 - phi_lo)
        if self.skin is not None:       # W = 1 − h/(σ·span) in a prism, W_MISS outside
            meets = dr.gather(mi.Bool, self.cells[0], cell)
            h_lo = dr.gather(mi.Float, self.cells[1], cell)
            w = dr.select(meets, 1.0 - h_lo / (sigma_hi * field.params["span"]), W_MISS)
            return dr.minimum(w + W_MARGIN, 1.0 + W_MARGIN)
        w = 1.0 - safe_div(gp_lo, sigma_hi * gr_hi)
        if self.outside_mode is not None:
            w = dr.minimum(w, self._w_outside(c, lo, hi, h, sigma_hi, cell))
        if self.shrink is not None:
            w = dr.minimum(w, self._w_shrink(c, h, sigma_hi))
        return dr.minimum(w + W_MARGIN, 1.0 + W_MARGIN)

    #: λ-ladder of the shrink certificate: λⱼ = σ⁺^(−eⱼ) (e = 1: W⁺ ≤ 0, the rest graded)
    SHRINK_EXPONENTS = (1.0, 2.0 / 3.0, 1.0 / 3.0)

    def _w_shrink(self, c, h, sigma_hi):
        """1 − 1/(σ⁺·λ) with the smallest λ of the ladder whose shrunk balls
        ball(πᵢ(c) + λ(c − πᵢ(c)), h) are outside H for every primitive i that can be
        closest in the box (:mod:`._outside`, the shrink certificate); +inf if none."""
        _, d_min = self.field.primitives.closest(c)
        reach = d_min + 2.0 * h
        if self.smooth:      # a longer reach is safer: the interval's top smoothing
            reach = reach + (self.field.params["smoothing"] if self.smoothing is None
                             else self.smoothing)
        reach = reach * (1.0 + 1e-5) + 1e-6            # rounding of the distances
        radius = h * (1.0 + 1e-4) + 1e-6
        # λ₀ a hair below 1/σ⁺, so that W⁺ + W_MARGIN stays ≤ 0 for the hard profile
        lams = [dr.exp(-e * dr.log(sigma_hi)) * (1.0 - 1e-3 if e == 1.0 else 1.0)
                for e in self.SHRINK_EXPONENTS]

        def body(state, g):
            near = dr.norm(c - g) <= reach
            return tuple(ok & (~near | self.shrink.ball_outside(dr.fma(lam, c - g, g), radius))
                         for ok, lam in zip(state, lams))

        oks = self.field.primitives.fold(c, tuple(mi.Bool(True) for _ in lams), body)
        w = mi.Float(dr.inf)
        for ok, lam in reversed(list(zip(oks, lams))):
            w = dr.select(ok, 1.0 - 1.0 / (sigma_hi * lam), w)
        return w

    def _w_outside(self, c, lo, hi, h, sigma_hi, cell):
        """1 − GP⁺/(σ⁺·(GP⁺ − D⁻)) on boxes outside H, +inf (no bound) elsewhere."""
        if self.outside_mode == "sphere":
            outside, d_lo = sphere_box_outside(self.centre, self.rho, lo, hi)
        else:
            outside = dr.gather(mi.Bool, self.cells[0], cell)
            d_lo = dr.gather(mi.Float, self.cells[1], cell)
        _, gp_hi = self.field.primitives.closest(c)
        gp_hi = gp_hi + h
        if self.smooth:      # W⁺ rises with GP⁺ (D⁻ > 0): the largest smoothing
            gp_hi = gp_hi + (self.field.params["smoothing"] if self.smoothing is None
                             else self.smoothing)
        # GP ≥ GR + D > D⁻ on the box; the max only guards the rounding
        w = 1.0 - safe_div(gp_hi, sigma_hi * dr.maximum(gp_hi - d_lo, 1e-12))
        return dr.select(outside, w, dr.inf)

    def _gp_lower(self, c, lo, hi, h):
        prims = self.field.primitives
        if self.points_only:
            # exact distance from the box to the nearest skeleton point
            def body(state, g):
                (best,) = state
                gap = dr.maximum(dr.maximum(lo - g, g - hi), 0.0)
                return (dr.minimum(best, dr.squared_norm(gap)),)
            (d2,) = prims.fold(c, (mi.Float(dr.inf),), body)
            return dr.safe_sqrt(d2)
        _, d = prims.closest(c)             # d_S is 1-Lipschitz
        return dr.maximum(d - h, 0.0)


class NoiseSpread:
    """ω(r) ≥ |Φ(x) − Φ(y)| for all |x − y| ≤ r (module docstring): the noise's
    Lipschitz bound split per octave, each octave capped by its range."""

    def __init__(self, noise):
        floats = lambda key: [float(x) for x in np.ravel(np.array(noise.params[key]))]
        f_max = max(abs(x) for x in floats("frequency"))
        lacunarity, gain = floats("lacunarity")[0], floats("gain")[0]
        l_n = (PERLIN_LIPSCHITZ if noise.basis == "perlin"
               else WORLEY_LIPSCHITZ[noise.worley_feature])
        count = 1 if noise.fractal == "none" else noise.octaves
        total = sum(gain ** o for o in range(count))
        self.fractal = noise.fractal
        self.cap = 1.0 if noise.fractal in ("turbulence", "squared_turbulence") else 2.0
        self.terms = [(_opaque(gain ** o / total), _opaque(l_n * lacunarity ** o * f_max))
                      for o in range(count)]               # (weight, rate) per octave
        self.amplitude = _opaque(abs(floats("amplitude")[0]))

    def __call__(self, r):
        s = mi.Float(0.0)
        for weight, rate in self.terms:
            s += weight * dr.minimum(self.cap, rate * r)
        if self.fractal == "turbulence":
            s = 2.0 * s
        elif self.fractal == "squared_turbulence":
            s = dr.minimum(2.0, 4.0 * s)
        return dr.minimum(2.0, self.amplitude * s)


class MovedBound:
    """The bound of a :class:`TransformedField` (module docstring): world boxes are
    mapped to local boxes holding their preimages, then bounded by the inner field's
    :class:`FieldBound` (W is unchanged by a similarity)."""

    def __init__(self, field, noise):
        self.inner = FieldBound(field.inner, noise)
        self.outside_mode = self.inner.outside_mode
        self.skin = self.inner.skin          # a moved skin: its cells mapped like the rest
        self.to_local = field.to_local       # opaque: a new to_world does not recompile

    def local_box(self, lo, hi):
        """An axis-aligned local box ⊇ T⁻¹([lo, hi]) (float32 rounding of T⁻¹ included)."""
        m = self.to_local.matrix
        c, e = 0.5 * (lo + hi), 0.5 * (hi - lo)
        cl = self.to_local @ mi.Point3f(c)
        rows = [(dr.abs(m[i][0]), dr.abs(m[i][1]), dr.abs(m[i][2])) for i in range(3)]
        el = mi.Vector3f(*[a * e.x + b * e.y + d * e.z for a, b, d in rows])
        mag = mi.Vector3f(*[a * dr.abs(c.x) + b * dr.abs(c.y) + d * dr.abs(c.z)
                            + dr.abs(m[i][3]) for i, (a, b, d) in enumerate(rows)])
        pad = 1e-5 * el + 1e-6 * mag         # ≫ the few ulps a 3×3 map and a shift round
        return cl - el - pad, cl + el + pad

    def prepare(self, cell_lo, cell_hi, clusters, max_voxels=None):
        self.inner.prepare(*self.local_box(cell_lo, cell_hi), clusters, max_voxels)

    def w_upper(self, lo, hi, cell=None):
        return self.inner.w_upper(*self.local_box(lo, hi), cell)


def _bound(field, noise, ranges=None):
    if isinstance(field, TransformedField):
        if ranges:
            raise ValueError("majorant grid: parameter intervals are not supported for a "
                             "moved field (to_world)")
        return MovedBound(field, noise)
    return FieldBound(field, noise, ranges)


def bounds_for(field, noise_of, ranges=None) -> list:
    """:class:`FieldBound` (:class:`MovedBound` for a moved field) of every object whose
    W bounds ``field`` (a Field, or the members of a blend); ``noise_of(member) ->
    SolidNoise | None``.  ``ranges`` ({name: (low, high)}, names from
    :func:`interval_params`): bounds that hold for every parameter value in them."""
    members = field.members
    if ranges and members is not None:
        raise ValueError("majorant grid: parameter intervals are not supported for a blend")
    return [_bound(f, noise_of(f), ranges) for f in
            (members if members is not None else [field])]


#: Field parameters a majorant grid can be proved over an interval of: W⁺ rises with
#: both (σ⁺ = 1 + α⁺/2·(1 − Φ⁻) with 1 − Φ⁻ ≥ 0; the outside bound's GP⁺ + smoothing,
#: where 1 − GP⁺/(σ⁺·(GP⁺ − D⁻)) rises with GP⁺), so the interval's top is used, and
#: {W > 0} grows with α (:meth:`bbox` at its top holds every smaller α's support).
FIELD_INTERVAL_PARAMS = ("alpha", "smoothing")


def interval_params(field, noise) -> tuple:
    """Names whose intervals :func:`bounds_for` can prove a grid over for ``field``
    (``noise`` its perturbation's SolidNoise or None): α and smoothing of a plain
    pseudo-implicit field (no skin, deformation, blend or to_world), and for Perlin
    noise at P its frequency, offset and amplitude (:func:`~mi_hypertex.noise.box_interval`;
    other noise modes fall back to Φ ≥ −max|a|, which is sound but loose, so they are not
    offered)."""
    if field.members is not None or isinstance(field, TransformedField) or \
            field.skin is not None or field.deformation is not None:
        return ()
    names = FIELD_INTERVAL_PARAMS
    if noise is not None and field.perturbation is not None and field.phi_at == "point" \
            and noise.basis == "perlin":
        names += NOISE_INTERVAL_PARAMS
    return names


def w_upper(bounds: list, lo, hi, cell=None):
    """W⁺ of a field (one bound) or of a blend (the max over its members)."""
    w = bounds[0].w_upper(lo, hi, cell)
    for b in bounds[1:]:
        w = dr.maximum(w, b.w_upper(lo, hi, cell))
    return w


def fingerprint(field, noise_of, skip=()) -> tuple:
    """Every continuous parameter W depends on, as Python floats: a changed value means
    a stale grid (whether it was changed through ``mi.traverse`` or directly).  ``skip``:
    names left out (those a grid proved over their intervals covers)."""
    out = list(_values(field.params, skip))
    for f in field.members or [field]:
        if f is not field:
            out += _values(f.params)
        noise = noise_of(f)
        if noise is not None:
            out += _values(noise.params, skip) + [int(noise.seed[0])]
        deform = f.deformation
        if deform is not None:               # a new time moves the particles
            out += [float(getattr(deform, "time", 0.0)), *np.concatenate(deform.inverse_offset_range())]
        if isinstance(f, TransformedField):  # a new to_world moves the bounds
            out += [float(x) for x in np.ravel(f.matrix)]
    return tuple(out)


#: Largest relative half-width of a majorant grid's parameter box
#: (``FieldMedium.set_majorant_slack``).
MAX_SLACK = 1.0
#: Smallest half-width scale per parameter (a box around 0 is not empty).
SLACK_FLOOR = {"alpha": 0.05, "smoothing": 0.01, "frequency": 0.05, "offset": 1.0,
               "amplitude": 0.05}


def parameter_box(values, slack) -> dict:
    """{name: (low, high)}: v ± s·max(|v|, floor), rounded outwards to float32 (the
    medium's values are float32), α kept in [0, 1] and the non-negative ones ≥ 0."""
    out = {}
    for name, v in values.items():
        half = slack[name] * np.maximum(np.abs(v), SLACK_FLOOR.get(name, 0.0))
        lo, hi = v - half, v + half
        if name in ("alpha", "smoothing", "frequency"):
            lo = np.maximum(lo, 0.0)
        if name == "alpha":
            hi = np.minimum(hi, 1.0)
        lo = np.nextafter(lo.astype(np.float32), np.float32(-np.inf)).astype(np.float64)
        hi = np.nextafter(hi.astype(np.float32), np.float32(np.inf)).astype(np.float64)
        out[name] = (np.minimum(lo, v), np.maximum(hi, v))
    return out


def box_holds(ranges, values) -> bool:
    """Whether a grid proved over ``ranges`` (None: at exact values) holds for the
    parameter ``values`` (None: exact values, whose fingerprint the caller compares)."""
    if values is None:
        return ranges is None
    if ranges is None or set(ranges) != set(values):
        return False
    return all(np.all((ranges[k][0] <= v) & (v <= ranges[k][1])) for k, v in values.items())


# -- helpers -----------------------------------------------------------------------------
def _values(params, skip=()) -> list:
    out = []
    for key in sorted(params):
        if key not in skip:
            out += [float(x) for x in np.ravel(np.array(params[key]))]
    return out


def parameter_values(field, noise, names) -> dict:
    """{name: numpy array} of the ``names`` (from :func:`interval_params`) at the field's
    and its noise's current values."""
    out = {}
    for name in names:
        src = field.params if name in FIELD_INTERVAL_PARAMS else noise.params
        out[name] = np.ravel(np.array(src[name], dtype=np.float64))
    return out


def _opaque(x: float):
    return dr.opaque(mi.Float, float(x))


def _gr_max(boundary, skeleton, sphere) -> float:
    """max |r − g| over r ∈ H, g ∈ S, reached at vertices (convexity)."""
    verts = skeleton.vertices()
    if sphere is not None:
        c, rho = sphere
        return float(np.max(np.linalg.norm(verts - c, axis=1)) + rho)
    arrays = boundary.mesh_arrays()
    if arrays is not None:
        h = arrays[0]
    else:
        h = box_corners(boundary.bbox_min, boundary.bbox_max)
    best = 0.0
    step = max(1, (1 << 20) // max(len(verts), 1))  # bounded memory for large meshes
    for start in range(0, len(h), step):
        chunk = h[start:start + step]
        d2 = np.max(np.sum((chunk[:, None, :] - verts[None, :, :]) ** 2, axis=-1))
        best = max(best, float(d2))
    return math.sqrt(best)
