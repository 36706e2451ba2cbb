"""Texel skins (paper §2.2, Fig. 4–5): H itself as the projection primitive.

Every vertex i of the mesh H gets the unit, **angle-weighted** mean nᵢ of the normals of
the faces around it (each face weighs its corner angle at i: a property of the surface,
independent of how the faces are split).  On a triangle (a, b, c) with barycentric
(u, v) the point and the *linearly interpolated* (not renormalised) normal are

    A(u, v) = a + u·(b − a) + v·(c − a),   N(u, v) = nₐ + u·(n_b − nₐ) + v·(n_c − nₐ),

and X(u, v, h) = A + h·N sweeps the texel prism between the triangle (h = 0, on H) and
its offset (h = span, on H′).  Neighbouring prisms share their ruled side faces (the
normals are per vertex), so the prisms tile the skin without cracks.

For a point P the local solve finds (u, v, h) with X(u, v, h) = P: P lies in the plane of
the offset triangle T(h) iff f(h) = det(e₁ + h·d₁, e₂ + h·d₂, P − a − h·nₐ) = 0, a cubic in
h (eᵢ the edges, dᵢ the normal differences); it is solved by a bracketed Newton–bisection
(branch-free, fixed iteration count) on the heights the prism can give P: along the face
normal h = k₀·(P − a)/k₀·N(u, v), and k₀·N is a barycentric mean of the kᵢ = k₀·nᵢ, so h
lies between k₀·(P − a)/k_max and k₀·(P − a)/k_min (:func:`_bracket`), a bracket as narrow
as the normals vary over the face.  Then (u, v) are P's barycentric coordinates in T(h).
A root is accepted only as a *verified* preimage: P within :data:`RESIDUAL` of T(h)'s
plane, and h ∈ [0, h_top]; so an accepted W is right (to that residual) and lies in
[1 − σ_max/σ, 1] ⊂ [−1, 1] whatever the solve did, and an unconverged solve is a miss
(W_MISS), never a wrong value (issue 15: on a cube at span 30 the regula falsi start of
[0, h_top] sat on the cubic's local maximum near h = 0, and the final Newton step from
there gave W = −347.8).  G = A(u, v) and R = G + span·N(u, v), so GP = h·|N| and GR = span·|N|:
W = 1 − h/(σ·span) whatever the length of N.

Containment: X is, for fixed (u, v), linear in h and, for fixed h, affine in (u, v), so
X(u, v, h) for h ∈ [h₀, h₁] is a convex combination of the six corners at h₀ and h₁: the
prism (or a height slab of it) lies in their convex hull.  That proves the bounds of
:meth:`Skin.bbox` and the grid's bins.

Folds (the paper's "impossible objects"): the map X is injective on a prism iff its
Jacobian det(∂X/∂u, ∂X/∂v, ∂X/∂h) = N(u, v)·(e₁(h) × e₂(h)) stays positive; being linear
in (u, v) it does iff nᵢ·(e₁(h) × e₂(h)) > 0 for the three vertex normals, a quadratic in
h each, whose first positive root is where the offset triangle flips (:func:`fold_heights`).
Distant parts of the skin colliding (a torus' hole) are found by querying the prisms at
points of each prism's axis (:meth:`Skin.overlaps`).  That check is sampled, but soundness
does not rest on it: where two prisms overlap a point takes the one it lies deepest in,
W is still a verified value of that prism, and the majorant grid bounds h over *every*
candidate prism of a cell (:mod:`...field.majorant._skin`).
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..numerics import owned, safe_div
from .skin_grid import PrismGrid, morton_codes

#: A point counts as inside a prism down to this (negative) smallest barycentric
#: coordinate: float32 rounding on shared edges, never a visible extension.
BARY_TOL = 1e-4

#: Newton–bisection iterations of the cubic; the start is the regula falsi point of
#: the bracket of :func:`_bracket`, which is as narrow as the normals vary over the
#: face, so the cubic is nearly linear there and one Newton step from it reaches
#: float32 precision: over 2²⁰ points uniform in the skin's box of a 1280-triangle
#: icosphere, a 102400-triangle torus, scenes/meshes/torus.ply (span 0.2) and
#: ground.ply (span 0.1), α 1, W with 1 step differs from W with 3 by at most
#: 1.2·10⁻⁷ and no point changes between found and missed; the residual check
#: (:data:`RESIDUAL`) still makes an unconverged solve a miss.  (3 steps cost 5 %
#: more of the cotton torus' render, 20 % more per sample on a 1k-triangle mesh.)
ITERATIONS = 1

#: A point whose smallest barycentric coordinate in a prism exceeds this lies "well
#: inside" it: the overlap check refuses a skin where such a point is in another prism
#: (the query stops earlier, :data:`STOP`).
DEEP = 1e-3

#: The scan stops at the first prism holding its point deeper than this (smallest
#: barycentric coordinate).  Prisms meet only along their shared sides, so a point
#: inside one by more than float rounding lies in no other: W is that of the prism it
#: lies deepest in, to rounding, on a skin without overlaps (where prisms overlap by
#: less than the overlap check's :data:`DEEP` a point takes the first prism it lies in
#: deeper than this, a verified value of that prism).  It was DEEP (1e-3): the points
#: within 1e-3 of an edge (0.6 % of the points in a skin, so a few % of 16-lane
#: packets) scanned their whole bucket; 1e-5: torus, 2²⁰ points in the prisms, CPU ns
#: per sample, one process, toggled, medians of 9: 1k 30.5 → 23.1 random order, 9k
#: 45.8 → 38.5, 100k 106 → 99 (Z-order 61 → 54); W bitwise identical at all of them
#: (issue 17 §1, eighth round).
STOP = 1e-5

#: A root is accepted only if P lies within this fraction of √|e1(h) × e2(h)| (about
#: an edge of the offset triangle T(h)) of T(h)'s plane: an unconverged solve is a miss,
#: never a wrong height.
RESIDUAL = 1e-3


#: After the hinted candidate the scan tries the face across the edge of the hinted
#: prism its point lies beyond (the most negative barycentric coordinate at the solved
#: height), then the bucket's others (the neighbour may be visited twice: only order
#: changes, and a neighbour outside the bucket cannot hold the point).  Torus, 2²⁰
#: points in the prisms, CPU ns per sample, one process, toggled (issue 17 §1, seventh
#: round): 1k triangles 38 → 31 random order, 30.5 → 30.5 Z-order; 9k 71 → 66, 40 → 36;
#: 100k 141 → 131, 79 → 67 (two steps: no better); points outside the prisms in
#: occupied cells pay the extra visit (box points +4–17 %); the cotton torus' and moss
#: ground's renders unchanged (±5 %).  The number of walk visits (0: none).
WALK = 1

#: For the benchmarks: a dict that receives each query's visit count (``"visits"``,
#: per lane) from :meth:`Skin._scan`, and where it holds ``"count"`` (a 1-wide
#: mi.UInt32) adds the number of active lanes of every query to it; None: nothing kept
#: (the kernels are traced without either).
STATS = None


class SkinFoldError(ValueError):
    """A span too large for the mesh's curvature: the skin self-intersects."""


@dataclass
class SkinLocation:
    """Where points lie in the skin, per lane."""

    found: object   # mi.Bool: inside some prism, 0 ≤ h ≤ h_top
    face: object    # mi.UInt32
    u: object       # mi.Float, barycentric (b)
    v: object       # mi.Float, barycentric (c)
    h: object       # mi.Float, height along N (h ≥ 0 where found)
    g: object       # mi.Point3f, G = A(u, v) on H
    n: object       # mi.Vector3f, N(u, v), |N| ≤ 1


class Skin:
    """The texel skin of a triangle mesh: prisms of heights [0, ``h_top``] in a grid.

    ``vertices`` (N, 3) and ``faces`` (M, 3) in world space (numpy); coincident
    vertices are welded first (loaders split them at UV seams, which would crack the
    skin), zero-area faces dropped and the rest sorted along a Z-order curve; messages
    name triangles and vertices by the input's indices (and give positions).  ``h_top`` is the tallest height used:
    span times the largest σ, since W > 0 needs h < σ·span.
    """

    def __init__(self, vertices, faces, h_top: float, owner: str = "hypertexture"):
        self.owner = owner
        self.vertices, welded, source = weld(vertices, faces)      # numpy, float64
        if len(welded) == 0:
            raise ValueError(f"{owner}: the boundary mesh has no faces of non-zero area")
        order = morton_order(self.vertices[welded].mean(axis=1))
        self.faces = welded[order]                                  # welded, Z-ordered
        self._source = (None if source is None else source[order],  # for messages
                        np.asarray(faces))
        self.normals = vertex_normals(self.vertices, self.faces)    # unit, angle-weighted
        v, f, n = self.vertices, self.faces, self.normals
        a, b, c = (v[f[:, k]] for k in range(3))
        na, nb, nc = (n[f[:, k]] for k in range(3))
        self.edge = float(np.mean(np.linalg.norm(np.concatenate([b - a, c - b, a - c]),
                                                 axis=1)))          # mean edge length
        self._face_np = (a, b - a, c - a, na, nb - na, nc - na)
        arrays = [_vec(x) for x in self._face_np]
        arrays[0] = mi.Point3f(arrays[0])
        self.face_arrays = tuple(arrays)                            # Dr.Jit, width M
        self.packed = owned(mi.Float, pack_faces(*self._face_np))  # PACKED floats a face
        # per face the face across the edge opposite each vertex (itself where none)
        self.neighbours = owned(mi.UInt32, face_neighbours(self.vertices, self.faces).ravel())
        self.grid = None
        self.h_top = None
        self.rebuild(h_top)

    @property
    def face_count(self) -> int:
        return len(self.faces)

    def rebuild(self, h_top: float) -> bool:
        """(Re)bin the prisms for heights [0, ``h_top``] (after a new span or α); False
        if they already were."""
        if self.h_top is not None and float(self.h_top[0]) == h_top:
            return False
        lo, hi = self.bbox(h_top)
        pad = 1e-4 * max(float(np.max(hi - lo)), 1e-9)
        top = dr.opaque(mi.Float, h_top)
        self.grid = PrismGrid(self.face_arrays, h_top, lo - pad, hi + pad, self.edge,
                              lambda p, face: self._depth(p, face, top))
        self.box = (lo - pad, hi + pad)     # no point outside it is ever located
        self.h_top = dr.opaque(mi.Float, h_top)                     # JIT variable
        return True

    def bbox(self, h_top: float) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the skin up to ``h_top``: the vertices and their offsets by
        h_top·nᵢ (every prism lies in the hull of its corners)."""
        pts = np.concatenate([self.vertices, self.vertices + h_top * self.normals])
        used = np.zeros(len(self.vertices), dtype=bool)
        used[self.faces.ravel()] = True
        pts = pts[np.concatenate([used, used])]
        return pts.min(axis=0), pts.max(axis=0)

    # -- the projection (Dr.Jit, all lanes at once) --------------------------------
    def locate(self, p, active=True) -> SkinLocation:
        """The prism holding each point and its (u, v, h).  The candidate search runs
        without AD and hands over the best prism's (u, v, h); where ``p`` carries
        gradients one Newton step from the found h then carries the exact derivative
        in ``p`` (that of the implicit function f(h; P) = 0) without changing its value
        (h = h₀ − (f − detach(f))/f′), so h stays the verified root in [0, h_top].
        Without gradients the found values are used as they are (the same numbers:
        the step is exactly 0 there), G and N too, as the scan computed them (no
        second read of the face)."""
        plain = not dr.grad_enabled(p)
        with dr.suspend_grad():
            face, score, h0, u0, v0, *frame = self._scan(dr.detach(p), active,
                                                         frame=plain)
        found = mi.Bool(active) & (score >= -BARY_TOL)
        if plain:                                   # (G, N = 0 where missed, as before)
            g0, n0 = frame
            return SkinLocation(found, face, u0, v0, h0, dr.select(found, g0, 0.0),
                                dr.select(found, n0, 0.0))
        a, k0, _, _, e1, e2, na, d1, d2, pre = _face(self.packed, face, found, pre=True)
        q = p - a
        f, df = _poly(_cubic(q, k0, e1, e2, na, d1, d2, pre), h0)
        h = h0 - safe_div(f - dr.detach(f), dr.detach(df))
        u, v = _barycentric(q, e1, e2, na, d1, d2, h,
                            None if pre is None else (k0, pre[0], pre[1]))[:2]
        g = mi.Point3f(a + e1 * u + e2 * v)
        n = mi.Vector3f(na + d1 * u + d2 * v)
        return SkinLocation(found, face, u, v, h, g, n)

    def _depth(self, p, face, h_top):
        """How deep points ``p`` lie in the prisms of ``face`` (per lane): the smallest
        barycentric coordinate at the height the solve finds, verified or not (it
        orders the grid's buckets; nothing relies on it)."""
        with dr.suspend_grad():
            a, k0, k_lo, k_hi, e1, e2, na, d1, d2, pre = _face(self.packed, face, pre=True)
            q = p - a
            lo, hi = _bracket(dr.dot(k0, q), k_lo, k_hi, h_top)
            h = _root(_cubic(q, k0, e1, e2, na, d1, d2, pre), lo, hi)[0]
            u, v, _ = _barycentric(q, e1, e2, na, d1, d2, h,
                                   None if pre is None else (k0, pre[0], pre[1]))
            s = dr.minimum(dr.minimum(u, v), 1.0 - u - v)
            s = dr.select(dr.isfinite(s), s, -dr.inf)
            dr.eval(s)
        return s

    def _scan(self, p, active, exclude=None, frame=False):
        """Best prism over the candidates of p's cell: the one where p's smallest
        barycentric coordinate is largest (ties on shared edges agree on h), as (face,
        that coordinate, h, u, v).  A lane stops at the first prism that holds p deeper
        than :data:`STOP`: prisms meet only along their shared sides (the overlap check
        refuses overlaps deeper than :data:`DEEP`), so no other prism holds p better
        (beyond rounding); a lane tries first the
        prism its octant of the cell hints at (:class:`.skin_grid.PrismGrid`), then
        the bucket's others in order, so most queries stop at their first candidate (a
        SIMD packet runs as long as its slowest lane).  With :data:`WALK` the next
        visits are the previous candidate's neighbour across the edge its point lies
        beyond (a lane that missed its hint is mostly near that edge), then the whole
        bucket.  Every candidate is still
        visited unless one holds p deeper than :data:`STOP`, so the order changes no W
        (with :data:`.skin_grid.INLINE` the hinted face comes from the cell's slot
        record, not the entries).  With
        ``exclude`` (face ids) count instead the prisms other than it holding p well
        inside (the overlap check), over every candidate.  ``frame``: also the best
        prism's G = A(u, v) and N(u, v), kept as the loop goes (no second read of its
        face after the loop)."""
        if STATS is not None and "count" in STATS:     # (benchmarks: queries made)
            # (a mask as wide as p: with a plain True every operand would be 1 wide and
            # the scatter would run once, not once per lane)
            lanes = mi.Bool(active) & dr.full(mi.Bool, True, dr.width(p))
            dr.scatter_reduce(dr.ReduceOp.Add, STATS["count"], mi.UInt32(1), mi.UInt32(0),
                              lanes)
        start, end, first, *inline = self.grid.cell_query(p, active)
        inline = inline[0] if inline else None
        h_top = self.h_top
        packed, entries = self.packed, self.grid.entries
        pad = 1e-6 * h_top
        steps = WALK if exclude is None else 0
        # with the walk WALK visits more: the hinted candidate, its neighbour across the
        # edge its point lies beyond (and so on), then the bucket's others
        stop = dr.select(end > start, end + steps, start) if steps else end

        def cond(i, best, score, *state):
            if exclude is not None:
                return i < end
            return (i < stop) & (score <= STOP)

        def body(i, best, score, best_h, best_u, best_v, hits, nxt, *kept):
            # the octant's hinted candidate first, then the bucket's others in order
            k = i - start
            if steps:
                walked = (k >= 1) & (k <= steps)
                k = dr.select(k > steps, k - steps, 0)
            at = start + dr.select(k == 0, first, dr.select(k <= first, k - 1, k))
            if inline is None:
                f = dr.gather(mi.UInt32, entries, at)
            else:  # the hinted face from the slot record where it holds it
                given = (k == 0) & (first < self.grid.inline)
                f = dr.select(given, inline, dr.gather(mi.UInt32, entries, at, ~given))
            if steps:
                f = dr.select(walked, nxt, f)
            # the whole face record in one 32-float packet gather (two cache lines,
            # aligned); a point below the face's plane or above its highest offset is
            # no candidate
            a, k0, k_lo, k_hi, e1, e2, na, d1, d2, pre = _face(packed, f, pre=True)
            q = p - a
            d = dr.dot(k0, q)
            plausible = (d >= 0) & (d <= k_hi * (h_top + pad))
            b_lo, b_hi = _bracket(d, k_lo, k_hi, h_top)
            h, ok, res = _root(_cubic(q, k0, e1, e2, na, d1, d2, pre), b_lo, b_hi)
            u, v, n2 = _barycentric(q, e1, e2, na, d1, d2, h,
                                    None if pre is None else (k0, pre[0], pre[1]))
            # accepted only as a verified preimage: P within RESIDUAL·√|n(h)| of the
            # plane of T(h) (|f|/|n| is that distance), so X(u, v, h) = P to that
            ok &= plausible & (res * res <= (RESIDUAL * RESIDUAL) * n2 * dr.sqrt(n2))
            s = dr.select(ok, dr.minimum(dr.minimum(u, v), 1.0 - u - v), -dr.inf)
            if exclude is not None:
                deep = (s > DEEP) & (h > 1e-3 * h_top) & (h < (1.0 - 1e-3) * h_top)
                hits += dr.select(deep & (f != exclude), mi.UInt32(1), mi.UInt32(0))
            if steps:  # the next walk visit: the face across the most negative edge
                w0 = 1.0 - u - v
                j = dr.select((u < v) & (u < w0), mi.UInt32(1),
                              dr.select(v < w0, mi.UInt32(2), mi.UInt32(0)))
                j = dr.select(dr.isfinite(u) & dr.isfinite(v), j, 0)
                at = (i - start) < steps
                nxt = dr.select(at, dr.gather(mi.UInt32, self.neighbours, f * 3 + j, at),
                                nxt)
            better = s > score
            if frame:
                g, n = kept
                kept = (dr.select(better, mi.Point3f(a + e1 * u + e2 * v), g),
                        dr.select(better, mi.Vector3f(na + d1 * u + d2 * v), n))
            return (i + 1, dr.select(better, f, best), dr.select(better, s, score),
                    dr.select(better, h, best_h), dr.select(better, u, best_u),
                    dr.select(better, v, best_v), hits, nxt, *kept)

        zero = mi.Float(0.0)
        state = (mi.UInt32(start), mi.UInt32(0), mi.Float(-dr.inf), zero, zero, zero,
                 mi.UInt32(0), mi.UInt32(0))
        if frame:
            state += (dr.zeros(mi.Point3f), dr.zeros(mi.Vector3f))
        i, best, score, h, u, v, hits, _, *kept = dr.while_loop(state, cond, body,
                                                                label="skin_prisms")
        if STATS is not None:       # (benchmarks: the prisms each lane visited)
            STATS["visits"] = i - start
        if exclude is not None:
            return hits
        return (best, score, h, u, v, *kept)

    # -- load-time checks (numpy + one query) ----------------------------------------
    def check(self, span: float, h_top: float) -> None:
        """Raise :class:`SkinFoldError` if the prisms fold or overlap below ``h_top``,
        naming the largest safe span and where the skin breaks."""
        scale = h_top / span
        heights, vertex = fold_heights(*self._face_np)
        t = int(np.argmin(heights))
        if heights[t] == 0.0:  # no span works: the normals contradict the winding
            name, vi = self._describe(t, vertex[t])
            raise SkinFoldError(
                f"{self.owner}: no span works for this boundary: the vertex normal at "
                f"vertex {vi} (near {np.round(self.vertices[self.faces[t, vertex[t]]], 4).tolist()}) "
                f"points below {name}; the faces are wound inconsistently or the surface "
                "folds back on itself (orient it consistently, e.g. trimesh's fix_normals)")
        if heights[t] <= h_top:
            vi = int(self.faces[t, vertex[t]])
            where = self.vertices[vi] + heights[t] * self.normals[vi]
            raise SkinFoldError(
                f"{self.owner}: 'span' = {span:g} folds the skin (paper §2.2, the skin "
                f"self-intersects): the prism of {self._describe(t)[0]} inverts at height "
                f"{heights[t]:.4g} above its vertex {self._describe(t, vertex[t])[1]} "
                f"(near {np.round(where, 4).tolist()}); "
                f"heights up to {scale:g}·span are used (σ ≤ {scale:g}), so the largest "
                f"safe span is {heights[t] / scale:.4g}")
        overlap = self.overlaps(h_top)
        if overlap is not None:
            t, g, h, where = overlap
            other = f"that of {self._describe(g)[0]}" if g != t else "another prism"
            raise SkinFoldError(
                f"{self.owner}: 'span' = {span:g} makes the skin overlap itself (paper "
                f"§2.2): the prism of {self._describe(t)[0]} runs into {other} at height "
                f"{h:.4g} "
                f"(near {np.round(where, 4).tolist()}); the largest safe span is below "
                f"{h / scale:.4g}")

    def _describe(self, t, corner=0) -> tuple[str, int]:
        """("triangle i", vertex j) of welded face t by the input mesh's indices."""
        source, faces = self._source
        if source is None:  # trimesh changed the face list: welded indices
            return f"triangle {t} of the welded mesh", int(self.faces[t, corner])
        return f"triangle {int(source[t])}", int(faces[source[t], corner])

    def overlaps(self, h_top: float, samples: int = 4):
        """The lowest of ``samples`` points on each prism's axis (the line from its
        centroid along its normal) that lies well inside another prism, as (triangle,
        other triangle, height, position); None if there is none."""
        a, e1, e2, na, d1, d2 = self._face_np
        m = len(a)
        frac = (np.arange(samples) + 1.0) / samples * (1.0 - 2e-3)
        hs = np.repeat(frac * h_top, m)
        centre = np.tile(a + (e1 + e2) / 3.0, (samples, 1))
        normal = np.tile(na + (d1 + d2) / 3.0, (samples, 1))
        pts = centre + hs[:, None] * normal
        own = np.tile(np.arange(m, dtype=np.uint32), samples)
        hits = np.array(self._scan(_vec(pts), True, exclude=mi.UInt32(own)))
        bad = np.nonzero(hits > 0)[0]
        if not len(bad):
            return None
        k = bad[np.argmin(hs[bad])]
        with dr.suspend_grad():  # the prism holding it best (it may be its own)
            other = self._scan(_vec(pts[k:k + 1]), True)[0]
        return int(own[k]), int(np.array(other)[0]), float(hs[k]), pts[k]


def face_neighbours(vertices, faces):
    """(M, 3) uint32: for each face and vertex j the face across the edge opposite j,
    the face itself where there is none (a boundary or non-manifold edge): trimesh's
    face adjacency, each pair's shared edge giving the corner opposite it."""
    import trimesh
    faces = np.asarray(faces)
    mesh = trimesh.Trimesh(vertices, faces, process=False, validate=False)
    pairs, edges = mesh.face_adjacency, mesh.face_adjacency_edges
    out = np.repeat(np.arange(len(faces))[:, None], 3, axis=1)
    for this, other in ((0, 1), (1, 0)):
        f = pairs[:, this]
        opposite = np.argmax((faces[f] != edges[:, :1]) & (faces[f] != edges[:, 1:]),
                             axis=1)
        out[f, opposite] = pairs[:, other]
    return out.astype(np.uint32)


def fold_heights(a, e1, e2, na, d1, d2):
    """Per triangle, the smallest height h > 0 where its prism's Jacobian vanishes at a
    vertex (nᵢ·(e₁(h) × e₂(h)) = 0), inf if never; 0 where a vertex normal already
    points below the face.  Returns (heights (M,), vertex corner 0/1/2 (M,))."""
    k0, k1, k2 = np.cross(e1, e2), np.cross(d1, e2) + np.cross(e1, d2), np.cross(d1, d2)
    normals = (na, na + d1, na + d2)
    out = np.empty((len(a), 3))
    for j, n in enumerate(normals):
        c0, c1, c2 = (np.einsum("ij,ij->i", n, k) for k in (k0, k1, k2))
        out[:, j] = _first_positive_root(c0, c1, c2)
    corner = np.argmin(out, axis=1)
    return out[np.arange(len(a)), corner], corner


def _first_positive_root(c0, c1, c2):
    """Smallest h > 0 with c0 + c1·h + c2·h² = 0 (c0 > 0 expected), inf if none; 0 where
    c0 ≤ 0 (already inverted at h = 0)."""
    scale = np.maximum(np.abs(c0), 1e-300)
    quad = np.abs(c2) > 1e-12 * scale
    disc = c1 * c1 - 4.0 * c0 * c2
    sq = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = np.where(quad, (-c1 - sq) / (2.0 * c2), np.where(c1 < 0, -c0 / c1, np.inf))
        r2 = np.where(quad, (-c1 + sq) / (2.0 * c2), np.inf)
    r1 = np.where(quad & (disc < 0), np.inf, r1)
    r2 = np.where(quad & (disc < 0), np.inf, r2)
    r1 = np.where(r1 > 0, r1, np.inf)
    r2 = np.where(r2 > 0, r2, np.inf)
    return np.where(c0 <= 0, 0.0, np.minimum(r1, r2))


def weld(vertices, faces):
    """Merge coincident vertices and drop zero-area faces (trimesh): (vertices, faces,
    the input index of each face kept, or None if trimesh changed the face list)."""
    import trimesh
    faces = np.asarray(faces, dtype=np.int64)
    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), faces, process=True,
                           validate=False)
    area = mesh.area_faces
    keep = area > 1e-14 * max(float(mesh.scale) ** 2, 1e-30)
    source = np.nonzero(keep)[0] if len(mesh.faces) == len(faces) else None
    return (np.asarray(mesh.vertices, dtype=np.float64),
            np.asarray(mesh.faces[keep], dtype=np.int64), source)


def morton_order(points):
    """Permutation sorting points along a Z-order curve (10 bits per axis), so that
    faces near in space are near in memory (fewer cache misses per query)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    q = ((points - lo) / np.maximum(hi - lo, 1e-30) * 1023).astype(np.uint64)
    return np.argsort(morton_codes(q, 10), kind="stable")


def vertex_normals(v, f):
    """Unit vertex normals, each face's unit normal weighted by its corner angle."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    acc = np.zeros_like(v)
    for k in range(3):  # the three corners of every face at once
        e1 = v[f[:, (k + 1) % 3]] - v[f[:, k]]
        e2 = v[f[:, (k + 2) % 3]] - v[f[:, k]]
        cos = np.einsum("ij,ij->i", e1, e2) / np.maximum(
            np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300)
        np.add.at(acc, f[:, k], n * np.arccos(np.clip(cos, -1.0, 1.0))[:, None])
    return acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-300)


# -- the local solve (Dr.Jit, branch-free) -------------------------------------------
def _cubic(q, k0, e1, e2, na, d1, d2, pre=None):
    """Coefficients of f(h) = det(e1 + h·d1, e2 + h·d2, q − h·na), q = P − a, given
    k0 = e1 × e2 (twice the area times the face's unit normal); ``pre``: (k1, k2,
    k0·na, k1·na, k2·na) of the face record (:func:`pack_faces`), else computed."""
    if pre is None:
        k1 = dr.cross(d1, e2) + dr.cross(e1, d2)
        k2 = dr.cross(d1, d2)
        pre = (k1, k2, dr.dot(k0, na), dr.dot(k1, na), dr.dot(k2, na))
    k1, k2, n0, n1, n2 = pre
    return (dr.dot(k0, q), dr.dot(k1, q) - n0, dr.dot(k2, q) - n1, -n2)


#: Floats per face in :attr:`Skin.packed`: 23 used, padded to 32 (128 bytes: two whole
#: cache lines of the 64-byte aligned buffer), read by the prism scan as one packet
#: gather.  Against three 8-float packets of a 24-float record (the second and third
#: only where the first made the point plausible), random order: 45–47 → 39–42 ns per
#: sample on a 1280-triangle icosphere, 171–176 → 139–142 at 82k and 174–181 → 152–156 on
#: a 100k torus (Z-order: unchanged within the noise); the cotton torus' render 3 % and
#: the moss ground's 8 % faster (same process, toggled, fastest of 5, twice).
PACKED = 32

#: The record's last 9 floats hold k1, k2 and their dot products with nₐ
#: (:func:`pack_faces`), which the scan then reads instead of computing (three cross
#: and three dot products of every candidate, and the cross product of the
#: barycentric solve).
PRECOMPUTED = True


def pack_faces(a, e1, e2, na, d1, d2):
    """The faces as one flat float32 array, :data:`PACKED` floats a face: [a, k0,
    k_lo, k_hi] (the first 8-float packet, all the majorant reads), [e1, e2, na, d1,
    d2], [k1, k2, k0·na, k1·na, k2·na]: k0 = e1 × e2 and [k_lo, k_hi] the range of
    k0·N(u, v) over the face (:func:`_bracket`), widened for the barycentric tolerance
    and rounding; k1 = d1 × e2 + e1 × d2 and k2 = d1 × d2, so that the offset
    triangle's normal is e1(h) × e2(h) = k0 + h·k1 + h²·k2 and the cubic's
    coefficients (:func:`_cubic`) are four dot products.  All computed in float64 and
    rounded once (with :data:`PRECOMPUTED` off the last 9 are zeros and the scan
    computes them in float32, as before)."""
    k0 = np.cross(e1, e2)
    ka = np.einsum("ij,ij->i", k0, na)
    kb, kc = ka + np.einsum("ij,ij->i", k0, d1), ka + np.einsum("ij,ij->i", k0, d2)
    k_min = np.minimum(np.minimum(ka, kb), kc)
    k_max = np.maximum(np.maximum(ka, kb), kc)
    slack = 4.0 * BARY_TOL * (k_max - k_min) + 1e-5 * np.abs(k_max)
    k1 = np.cross(d1, e2) + np.cross(e1, d2)
    k2 = np.cross(d1, d2)
    out = np.zeros((len(a), PACKED))
    out[:, 0:3], out[:, 3:6], out[:, 6], out[:, 7] = a, k0, k_min - slack, k_max + slack
    out[:, 8:11], out[:, 11:14], out[:, 14:17] = e1, e2, na
    out[:, 17:20], out[:, 20:23] = d1, d2
    if PRECOMPUTED:
        out[:, 23:26], out[:, 26:29] = k1, k2
        out[:, 29], out[:, 30], out[:, 31] = (np.einsum("ij,ij->i", k, na)
                                              for k in (k0, k1, k2))
    return np.ascontiguousarray(out.astype(np.float32).ravel())


def _head(x):
    """(a, k0, k_lo, k_hi): the first 8 floats of gathered face records ``x``."""
    return mi.Point3f(x[0], x[1], x[2]), mi.Vector3f(x[3], x[4], x[5]), x[6], x[7]


def _packet0(packed, f, active=True):
    """(a, k0, k_lo, k_hi) of faces ``f``: the record's first 8 floats."""
    return _head(dr.gather(mi.ArrayXf, packed, f * (PACKED // 8), active,
                           shape=(8, dr.width(f))))


def _face(packed, f, active=True, pre=False):
    """(a, k0, k_lo, k_hi, e1, e2, na, d1, d2) of faces ``f``: the whole record, one
    packet gather; with ``pre`` also the record's (k1, k2, k0·na, k1·na, k2·na) for
    :func:`_cubic` (None where :data:`PRECOMPUTED` is off)."""
    x = dr.gather(mi.ArrayXf, packed, f, active, shape=(PACKED, dr.width(f)))
    out = (*_head(x), mi.Vector3f(x[8], x[9], x[10]), mi.Vector3f(x[11], x[12], x[13]),
           mi.Vector3f(x[14], x[15], x[16]), mi.Vector3f(x[17], x[18], x[19]),
           mi.Vector3f(x[20], x[21], x[22]))
    if not pre:
        return out
    return (*out, (mi.Vector3f(x[23], x[24], x[25]), mi.Vector3f(x[26], x[27], x[28]),
                   x[29], x[30], x[31]) if PRECOMPUTED else None)


def _poly(c, h):
    """(f(h), f′(h)) by Horner."""
    c0, c1, c2, c3 = c
    f = dr.fma(dr.fma(dr.fma(c3, h, c2), h, c1), h, c0)
    df = dr.fma(dr.fma(3.0 * c3, h, 2.0 * c2), h, c1)
    return f, df


def _bracket(d, k_lo, k_hi, h_top):
    """Heights [lo, hi] ⊂ [0, h_top] that hold h of every point of the prism at
    d = k0·(P − a).

    Along the face normal k0 = e1 × e2: k0·(X(u, v, h) − a) = h·k0·N(u, v), and
    k0·N(u, v) is the barycentric mean of kᵢ = k0·nᵢ (the fold quadratics' constant
    terms, > 0 on a skin that passed :meth:`Skin.check`), so h = d / k0·N lies in
    [d/k_max, d/k_min]; [k_lo, k_hi] is [k_min, k_max] widened for the barycentric
    tolerance and rounding (:func:`pack_faces`).  Unlike [0, h_top] this bracket stays
    as narrow as the normals vary over the face (a point on a plane of equal normals
    gets it exactly), so the fixed number of Newton steps converges whatever the span
    (issue 15: at span 30 on a cube the regula falsi start of [0, h_top] sat on the
    cubic's local maximum)."""
    pad = 1e-6 * h_top
    lo = dr.clip(safe_div(d, k_hi) - pad, 0.0, h_top)
    hi = dr.select(k_lo > 0, dr.clip(safe_div(d, k_lo) + pad, 0.0, h_top), h_top)
    return lo, dr.maximum(lo, hi)


def _root(c, lo, hi):
    """The root of the cubic in [lo, hi] where f goes from ≥ 0 (P above the triangle)
    to ≤ 0 (below its offset): (h, ok, |f(h)|).  Newton steps that leave the bracket are
    replaced by bisection, so it always converges; no division can blow up.  Near the
    root f's sign is rounding noise, which can send a step out of the bracket: the
    iterate with the smallest |f| is returned (the caller checks that residual)."""
    f_lo, _ = _poly(c, lo)
    f_hi, _ = _poly(c, hi)
    ok = (f_lo >= 0) & (f_hi <= 0)
    a, b = mi.Float(lo), mi.Float(hi)
    h = dr.clip(lo + (hi - lo) * safe_div(f_lo, f_lo - f_hi), lo, hi)
    best, best_f = mi.Float(h), mi.Float(dr.inf)
    for k in range(ITERATIONS + 1):
        f, df = _poly(c, h)
        closer = dr.abs(f) < best_f
        best, best_f = dr.select(closer, h, best), dr.select(closer, dr.abs(f), best_f)
        if k == ITERATIONS:
            break
        above = f >= 0
        a, b = dr.select(above, h, a), dr.select(above, b, h)
        step = h - safe_div(f, df)
        h = dr.select((step >= a) & (step <= b), step, 0.5 * (a + b))
    return best, ok, best_f


def _barycentric(q, e1, e2, na, d1, d2, h, k=None):
    """(u, v, |n|²) of the point q (relative to a) in the offset triangle T(h), n its
    normal e1(h) × e2(h) (= k0 + h·k1 + h²·k2 given ``k`` = (k0, k1, k2))."""
    e1h, e2h, qh = dr.fma(d1, h, e1), dr.fma(d2, h, e2), q - na * h
    if k is None:
        n = dr.cross(e1h, e2h)
    else:
        n = dr.fma(dr.fma(k[2], h, k[1]), h, k[0])
    n2 = dr.squared_norm(n)
    inv = safe_div(1.0, n2)
    return dr.dot(dr.cross(qh, e2h), n) * inv, dr.dot(dr.cross(e1h, qh), n) * inv, n2


def _vec(a):
    a = np.asarray(a, dtype=np.float32)
    return mi.Vector3f(*(np.ascontiguousarray(a[:, k]) for k in range(3)))
