"""The perturbed pseudo-implicit field W of the paper (§2.1, §2.2).

    W(P) = 1 − GP / (σ·GR),   σ = 1 − α/2·(Φ − 1)

W = 1 on the skeleton, 0 on H (unperturbed), negative outside.  Φ ∈ [−1, 1] is evaluated
at P or at R (``phi_at``), so σ ∈ [1, 1 + α] and the perturbed object never leaves H
scaled by 1 + α about the skeleton.  This module is the one place W is computed: the
medium, the surface mesher, the ray-marcher and the bounds all call :meth:`Field.eval`.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..numerics import safe_div, safe_normalize
from ..validation import validate
from .base import FieldBase, spatial_gradient  # noqa: F401  (spatial_gradient: its old home)
from .projection import (_FALLBACK, PROJECTIONS, Primitives, project_closest, project_skin,
                         project_smooth)

PHI_AT = ("point", "boundary")

#: What of W a caller of :meth:`Field.eval` reads (see there).
NEEDS = ("value", "positive", "sign")

#: W on lanes where the ray from G missed H (G outside H, or a leaking mesh): outside.
W_MISS = -1.0


@dataclass
class FieldSample:
    """W and the quantities it is built from, per lane."""

    w: object       # mi.Float, the perturbed field
    gp: object      # mi.Float, GP
    gr: object      # mi.Float, GR (inf where H was not hit)
    sigma: object   # mi.Float, the perturbing factor σ ∈ [1, 1 + α]
    r: object       # mi.Point3f, R


class Field(FieldBase):
    """W for one object: boundary H, skeleton S, projection scheme and perturbation Φ.

    Continuous parameters (``alpha``, ``smoothing``) are opaque Dr.Jit variables in
    :attr:`params`; the projection kind, ``phi_at`` and whether there is a perturbation
    at all are Python choices that decide which code is traced.

    ``perturbation`` is a callable point → Φ (e.g. :meth:`SolidNoise.eval`) or None.

    With ``projection='skin'`` there is no skeleton (pass None): H, a triangle mesh, is
    the projection primitive, offset by ``span`` (an opaque JIT variable) along its
    vertex normals (:class:`~..geometry.skin.Skin`).
    """

    def __init__(self, boundary, skeleton, projection="closest", smoothing=0.1,
                 perturbation=None, alpha=0.0, phi_at="point", owner="hypertexture",
                 span=None):
        validate("hypertexture", "projection", projection, owner)
        validate("hypertexture", "phi_at", phi_at, owner)
        validate("hypertexture", "alpha", alpha, owner)
        if projection == "smooth":
            validate("hypertexture", "smoothing", smoothing, owner)
        self.owner = owner
        self.boundary = boundary                      # geometry.boundary.Boundary
        self.projection = projection                  # 'closest' | 'smooth' | 'skin'
        self.phi_at = phi_at                          # 'point' | 'boundary'
        self.perturbation = perturbation              # callable or None
        self.params = {"alpha": dr.opaque(mi.Float, alpha),
                       "smoothing": dr.opaque(mi.Float, smoothing)}
        # Ω⁻¹ (§3), set by the medium: an object with inverse(p), moves_object (apply to
        # P before projecting, or only where Φ is evaluated) and deformed_bounds(lo, hi)
        self.deformation = None
        # a proved outside-H test (ball_outside(q, r)) that the majorant grid's shrink
        # certificate sets for a mesh H: lets eval skip R's ray cast where W ≤ 0 anyway
        self.outside = None

        self.primitives = self.skin = None
        if projection == "skin":
            validate("hypertexture", "span", span, owner)
            self.params["span"] = dr.opaque(mi.Float, span)
            self.skin = _make_skin(boundary, span, span * self.sigma_max(), owner)
        else:
            self.primitives = Primitives(skeleton)    # S in Dr.Jit arrays

    @property
    def skeleton(self):
        return None if self.primitives is None else self.primitives.skeleton

    def update(self):
        """Re-derive what depends on parameter values after a change: the skin's prisms
        (their height span·σ_max) and its fold check.  Nothing to do for a skeleton."""
        if self.skin is not None:
            span = float(self.params["span"][0])
            validate("hypertexture", "span", span, self.owner)
            h_top = span * self.sigma_max()
            if self.skin.rebuild(h_top):   # only a new height can fold the skin
                self.skin.check(span, h_top)
                if self.deformation is not None:   # the deformed skin, taller prisms
                    self.deformation.check_folds()

    def eval(self, p, active=True, spatial_grad=False, need="value") -> FieldSample:
        """W at points ``p`` (mi.Point3f), all lanes at once.

        With ``spatial_grad`` GR is measured so that AD through W in P is exact (see
        :meth:`Boundary.exit_distance_differentiable`); renders leave it off (derivatives
        in the parameters do not need it).

        ``need`` says what of W the caller reads (:data:`NEEDS`), so that Φ, the costly
        part, is skipped where it cannot matter.  σ ∈ [1, σ_max], so GP ≥ σ_max·GR gives
        W ≤ 0 and GP < GR gives W > 0 for every Φ:

        * ``value``: W exact everywhere (the default);
        * ``positive``: W exact where it can be > 0; elsewhere some value ≤ 0 (what a
          profile reads: every profile is 0 at W ≤ 0);
        * ``sign``: only the sign of W exact (the hard profile with a plain albedo).

        Inside a symbolic loop the skip is a ``dr.if_stmt``, which the LLVM backend
        branches per SIMD packet; at top level Φ is evaluated everywhere."""
        exit_distance = (self.boundary.exit_distance_differentiable if spatial_grad
                         else self.boundary.exit_distance)
        if self.deformation is not None and self.deformation.moves_object:
            p = self.deformation.inverse(p, active)     # §3: W on the original H at Ω⁻¹(P)
        if need not in NEEDS:
            raise ValueError(f"Field.eval: 'need' must be one of {NEEDS}, got {need!r}")
        if (self.outside is not None and need != "value" and not spatial_grad
                and self.projection == "closest" and self.phi_at == "point"):
            if need == "positive" and self.perturbation is not None:
                return self._eval_sigma_first(p, active)
            exit_distance = self._outside_exit(p, exit_distance)
        if self.projection == "skin":
            proj = project_skin(self.skin, p, self.params["span"], active)
        elif self.projection == "smooth" and self.primitives.skeleton.count > 1:
            proj = project_smooth(self.primitives, self.boundary, p,
                                  self.params["smoothing"], active, exit_distance)
        else:  # with one primitive the smooth mean *is* the closest projection
            proj = project_closest(self.primitives, self.boundary, p, active, exit_distance)
        hit = dr.isfinite(proj.gr)
        needed = None
        if need != "value" and self._phi_skippable(p, proj.r):
            s_max = 1.0 + self.params["alpha"]
            needed = mi.Bool(active) & hit & (proj.gp < s_max * proj.gr)
            if need == "sign":
                needed &= proj.gp >= proj.gr
        sigma = self.sigma(p, proj.r, needed)
        return self._sample(proj.gp, proj.gr, sigma, proj.r)

    def _sample(self, gp, gr, sigma, r):
        hit = dr.isfinite(gr)
        w = 1.0 - safe_div(gp, sigma * dr.select(hit, gr, 1.0))
        sample = FieldSample(dr.select(hit, w, W_MISS), gp, gr, sigma, r)
        if not dr.flag(dr.JitFlag.SymbolicScope):
            # Pending kernels hold raw pointers to the boundary's private scene: evaluate
            # now, so a caller that drops this Field before reading W cannot crash.
            dr.eval(sample.w, sample.gp, sample.gr, sample.sigma, sample.r)
        return sample

    def _eval_sigma_first(self, p, active):
        """:meth:`eval` with ``need='positive'`` (closest projection, Φ at P, a proved
        outside test): σ before GR, so that the ray cast is skipped wherever W ≤ 0 is
        proved at this point's own σ.  GR ≤ GP/σ makes W ≤ 0, and it holds wherever
        Q = G + (P − G)/σ is proved outside H: G is inside H, so the segment G→Q leaves
        H before Q and the ray's first exit R has GR ≤ |GQ| = GP/σ (the shrink
        certificate of :mod:`.majorant._outside` at one point, with σ(P) ≤ σ_max in
        place of σ_max).  Φ is skipped (a ``dr.if_stmt`` inside symbolic loops) only
        where Q at σ_max is already outside (W ≤ 0 for every Φ), the ray cast wherever Q
        at σ(P) is.  On those lanes GR is reported as GP/σ_q·(1 − 10⁻⁵) (σ_q the σ of
        the proof): W < 0, which is all ``'positive'`` promises where W ≤ 0.  Elsewhere
        the same ray cast, σ and W as :meth:`eval` (``'value'``) bit for bit.  On the
        teapot's render-weighted points (issue 17 §4) the σ_max test skipped 5 % of the
        ray casts, this one 42 %."""
        s_max = 1.0 + self.params["alpha"]
        outside, tiny = self.outside, mi.Float(1e-5)
        g, gp = self.primitives.closest(p)
        to_p = p - g
        direction = safe_normalize(to_p, mi.Vector3f(*_FALLBACK))
        off = gp > 0
        any_phi = off & outside.ball_outside(dr.fma(to_p, dr.rcp(s_max), g), tiny)
        needed = mi.Bool(active) & ~any_phi if self._phi_skippable(p, p) else None
        sigma = self.sigma(p, p, needed)        # 1 on the lanes it skipped
        this_phi = ~any_phi & off & outside.ball_outside(dr.fma(to_p, dr.rcp(sigma), g),
                                                         tiny)
        proved = any_phi | this_phi
        gr = self.boundary.exit_distance(g, direction, mi.Bool(active) & ~proved)
        sigma_q = dr.select(any_phi, s_max, sigma)
        gr = dr.select(proved, gp / sigma_q * (1.0 - 1e-5), gr)
        r = dr.fma(direction, dr.select(dr.isfinite(gr), gr, 0.0), g)
        return self._sample(gp, gr, sigma, r)

    def _outside_exit(self, p, exit_distance):
        """``exit_distance`` that skips the ray cast where Q = G + (P − G)/σ_max is
        proved outside H: then Q ∉ [G, R) (inside H), so GR ≤ GP/σ_max and W ≤ 0 for
        every Φ (the shrink certificate of :mod:`.majorant._outside`, at one point).
        There GR is reported as GP/σ_max·(1 − 10⁻⁵): W < 0 and Φ is skipped, which is
        all that ``need='positive'``/``'sign'`` promise where W ≤ 0; R is not used
        (``phi_at='point'``)."""
        s_max = 1.0 + self.params["alpha"]
        outside = self.outside

        def shortcut(g, direction, active=True):
            to_p = p - g
            gp = dr.norm(to_p)
            skip = outside.ball_outside(dr.fma(to_p, 1.0 / s_max, g), mi.Float(1e-5))
            skip &= gp > 0
            gr = exit_distance(g, direction, mi.Bool(active) & ~skip)
            return dr.select(skip, gp / s_max * (1.0 - 1e-5), gr)
        return shortcut

    def _phi_skippable(self, p, r) -> bool:
        """Whether Φ may be evaluated under a ``dr.if_stmt``: inside a symbolic loop,
        with our own solid noise (its parameters known) and nothing that Φ reads
        attached to the AD graph (Dr.Jit 1.5 aborts — "unhandled node kind call_input"
        — differentiating such a branch inside a medium's virtual call in prbvolpath)."""
        if self.perturbation is None or not dr.flag(dr.JitFlag.SymbolicScope):
            return False
        noise = getattr(self.perturbation, "__self__", None)
        params = getattr(noise, "params", None)
        if not isinstance(params, dict):
            return False
        if self.deformation is not None and not self.deformation.moves_object:
            return False                     # burning: Ω⁻¹ (particles) is inside Φ
        return not dr.grad_enabled(p, r, self.params["alpha"], *params.values())

    def sigma(self, p, r, needed=None):
        """σ = 1 − α/2·(Φ − 1) with Φ at P or R; exactly 1 without a perturbation.
        With a mask ``needed`` (inside a symbolic loop) Φ is evaluated on those lanes
        only, and σ is 1 on the others."""
        if self.perturbation is None:
            return mi.Float(1.0)
        q = r if self.phi_at == "boundary" else p

        def with_phi(q, alpha):
            if self.deformation is not None and not self.deformation.moves_object:
                q = self.deformation.inverse(q)             # burning: only Φ is deformed
            phi = dr.clip(self.perturbation(q), -1.0, 1.0)
            return 1.0 - 0.5 * alpha * (phi - 1.0)

        if needed is None:
            return with_phi(q, self.params["alpha"])
        return dr.if_stmt(args=(mi.Point3f(q), self.params["alpha"]), cond=needed,
                          true_fn=with_phi, false_fn=lambda q, alpha: mi.Float(1.0),
                          label="hypertexture_phi")

    # -- bounds ---------------------------------------------------------------------
    def sigma_max(self, alpha=None) -> float:
        """Largest σ over space: 1 + α (Φ ≥ −1), or 1 without a perturbation (``alpha``:
        at that value instead of the current one)."""
        if self.perturbation is None:
            return 1.0
        return 1.0 + (float(self.params["alpha"][0]) if alpha is None else float(alpha))

    def bbox(self, alpha=None) -> tuple[np.ndarray, np.ndarray]:
        """Tight bounds of {W > 0}: H scaled by s = σ_max about the skeleton.

        W > 0 needs GP < σ·GR ≤ s·GR, i.e. P = G + t·(R − G) with t < s, G ∈ S, R ∈ H.
        For t ≤ 1 that is inside H's box; for t ∈ [1, s] P = tR − (t − 1)G lies in the
        Minkowski box t·box(H) − (t − 1)·box(S), largest at t = s.  For the skin:
        h < s·span, and each prism up to that height lies in the hull of its corners;
        the box of the skin's prism grid (that box grown by a rounding pad) holds every
        point it locates, those a barycentric tolerance beside an open rim included.
        A deformation (either kind of field) maps that box through ``deformed_bounds``.
        ``alpha``: the box at that α (it grows with α: the box at the top of an
        interval holds every smaller α's).
        """
        s = self.sigma_max(alpha)
        if self.skin is not None:  # W > 0 needs h < σ·span: the prisms up to s·span
            lo, hi = (np.array(x) for x in self.skin.box)
            if self.deformation is not None:   # §3: the box of Ω(skin), proved
                lo, hi = self.deformation.deformed_bounds(lo, hi)
            return lo, hi
        h_min, h_max = self.boundary.bbox_min, self.boundary.bbox_max
        s_min, s_max = self.skeleton.bbox()
        lo = np.minimum(h_min, s * h_min - (s - 1.0) * s_max)
        hi = np.maximum(h_max, s * h_max - (s - 1.0) * s_min)
        if self.deformation is not None:   # §3: the box of Ω(support), proved
            lo, hi = self.deformation.deformed_bounds(lo, hi)
        return lo, hi


    def support_sphere(self):
        """A proved ball of {W > 0} (the box's companion: it cuts the box's corners off a
        round H), or None with a skin or a deformation.

        With c the centre of H's box, r_H ≥ |X − c| over H (a sphere's radius, else the
        farthest mesh vertex or box corner: H lies in their hull) and ρ_S ≥ |G − c| over
        the skeleton: W > 0 needs P = G + t·(R − G) with t < σ ≤ s = σ_max (R on H, G a
        point of S or, for ``smooth``, a mean of such points).  For t ≤ 1, P is a convex
        combination of G and R: |P − c| ≤ r_H; for t ∈ [1, s],
        |P − c| = |t(R − c) − (t − 1)(G − c)| ≤ s·r_H + (s − 1)·ρ_S."""
        if self.skin is not None or self.deformation is not None:
            return None
        b = self.boundary
        centre = 0.5 * (np.asarray(b.bbox_min, np.float64) + np.asarray(b.bbox_max, np.float64))
        if b.sphere is not None:
            r_h = 0.5 * float(np.mean(np.asarray(b.bbox_max) - np.asarray(b.bbox_min)))
        else:
            arrays = b.mesh_arrays()
            pts = np.asarray(arrays[0], np.float64) if arrays is not None else \
                np.array([[x, y, z] for x in (b.bbox_min[0], b.bbox_max[0])
                          for y in (b.bbox_min[1], b.bbox_max[1])
                          for z in (b.bbox_min[2], b.bbox_max[2])], np.float64)
            r_h = float(np.max(np.linalg.norm(pts - centre, axis=1)))
        rho_s = float(np.max(np.linalg.norm(self.skeleton.vertices() - centre, axis=1)))
        s = self.sigma_max()
        radius = s * r_h + (s - 1.0) * max(rho_s, 0.0)
        return centre, radius * (1.0 + 1e-5) + 1e-6 * max(r_h, 1e-30)

#: A skin over an analytic boundary (sphere, cylinder, disk, rectangle) is built on a
#: tessellation within this fraction of the span of the true surface (issue 17 §2).
SKIN_TESSELLATION = 1e-3


def _make_skin(boundary, span, h_top, owner):
    from ..geometry.skin import Skin
    from ..geometry.tessellate import ANALYTIC, tessellate
    arrays = boundary.mesh_arrays()
    if arrays is None:
        mesh = tessellate(boundary.shape, SKIN_TESSELLATION * span, owner)
        if mesh is None:
            raise ValueError(f"{owner}: projection 'skin' needs a triangle mesh (obj, ply, "
                             f"cube, …) or one of {', '.join(a.lower() for a in ANALYTIC)} "
                             f"as 'boundary', got {boundary.describe()}")
        arrays = mesh[:2]
    skin = Skin(*arrays, h_top, owner)
    skin.check(span, h_top)
    return skin
