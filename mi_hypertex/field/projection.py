"""Projection schemes (paper §2.1 and §2.2): from a point P to G on the skeleton and R on H.

* ``closest`` (§2.1): G is the closest point of S; R is where the ray G→P leaves H.
* ``smooth`` (§2.2): every primitive Sᵢ contributes its own Gᵢ and Rᵢ, weighted by a
  smooth kernel wᵢ of GᵢP, which removes the jump of W on equidistant regions (Fig. 3).
* ``skin`` (§2.2, Fig. 4–5): H itself is the projection primitive; G is the point of H
  whose interpolated normal line passes through P, R that line's point on the offset H′
  (:mod:`..geometry.skin`).

The skeleton's primitives live in Dr.Jit arrays; with more than one primitive of a kind
they are visited by a symbolic loop (kernel size independent of their number), a single
primitive is projected directly, and kinds that are absent trace no code at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..geometry.boundary import to_points
from ..geometry.closest import closest_on_segment, closest_on_triangle
from ..geometry.skeleton import Skeleton
from ..numerics import opaque_point, safe_div, safe_norm, safe_normalize

PROJECTIONS = ("closest", "smooth", "skin")

#: Primitives of one kind up to which the projection loop is unrolled into the kernel.
UNROLL = 48

#: Direction used where P sits on its projection G (GP = 0, the direction is undefined:
#: W = 1 there whatever R is).
_FALLBACK = (0.0, 0.0, 1.0)


def _project_point(p, a):
    return a


_PROJECT = {"point": _project_point, "segment": closest_on_segment,
            "triangle": closest_on_triangle}


@dataclass
class Projection:
    """What a projection scheme returns for each lane: the (weighted) distances GP and GR,
    and the point R at which Φ is evaluated when ``phi_at='boundary'``."""

    gp: object      # mi.Float, (weighted mean) GP
    gr: object      # mi.Float, (weighted mean) GR; inf where H was not hit
    r: object       # mi.Point3f, (weighted mean) R


class Primitives:
    """The skeleton S uploaded to Dr.Jit, with a fold over its primitives."""

    def __init__(self, skeleton: Skeleton):
        self.skeleton = skeleton
        arrays = {"point": skeleton.points[:, None, :], "segment": skeleton.segments,
                  "triangle": skeleton.triangles}
        self.counts = {kind: len(a) for kind, a in arrays.items() if len(a)}
        # Up to UNROLL primitives of a kind: one tuple of opaque width-1 vertices per
        # primitive, unrolled into the kernel; beyond: wide arrays for a symbolic loop.
        self.unrolled = {}  # kind -> [tuple of mi.Point3f (width 1)]
        self.verts = {}     # kind -> tuple of mi.Point3f (width = count), one per vertex
        for kind, n in self.counts.items():
            a = arrays[kind]
            if n <= UNROLL:
                self.unrolled[kind] = [
                    tuple(opaque_point(v) for v in prim)
                    for prim in a]
            else:
                self.verts[kind] = tuple(to_points(a[:, k]) for k in range(a.shape[1]))
        self.clusters = _clusters(arrays, self.counts) if not self.verts else None

    def fold(self, p, state: tuple, body) -> tuple:
        """state ← body(state, Gᵢ) for every primitive i, with Gᵢ the projection of p.

        Up to :data:`UNROLL` primitives of a kind are unrolled into the kernel (each one
        read from opaque width-1 variables, so moving the skeleton does not recompile);
        beyond that a symbolic loop gathers them, and the kernel stays small.
        """
        for kind, n in self.counts.items():
            project = _PROJECT[kind]
            if kind in self.unrolled:
                for prim in self.unrolled[kind]:
                    state = tuple(body(state, project(p, *prim)))
                continue

            def cond(i, *s):
                return i < n

            def step(i, *s, verts=self.verts[kind], project=project):
                g = project(p, *(dr.gather(mi.Point3f, v, i) for v in verts))
                return (i + 1, *body(s, g))

            # max_iterations: the trip count is known, which reverse-mode AD (∇W) needs
            _, *state = dr.while_loop((mi.UInt32(0), *state), cond, step,
                                      label=f"hypertexture_{kind}s", max_iterations=n)
            state = tuple(state)
        return state

    def closest(self, p):
        """(G, GP): the closest point of the whole skeleton and its distance.

        Inside a symbolic loop (and off the AD graph) the unrolled primitives are
        visited in clusters (:func:`_clusters`), each behind a ``dr.if_stmt`` that the
        LLVM backend branches per SIMD packet: a cluster is skipped where every point
        of its bounding ball is farther from P than an upper bound of GP (the distance
        to a vertex of S, or the closest point found so far), so it holds no closest
        point.  The visit order and the arithmetic of the visited primitives are those
        of the plain fold, so G and GP are the same bit for bit (the fold keeps the
        first primitive at the smallest distance; a skipped one is strictly farther)."""
        def body(s, g):
            best_d2, best_g = s
            d2 = dr.squared_norm(p - g)
            closer = d2 < best_d2
            return dr.select(closer, d2, best_d2), dr.select(closer, g, best_g)

        start = (mi.Float(dr.inf), mi.Point3f(p))
        if (self.clusters is None or len(self.clusters) < 2
                or not dr.flag(dr.JitFlag.SymbolicScope) or dr.grad_enabled(p)):
            d2, g = self.fold(p, start, body)
            return g, dr.safe_sqrt(d2)
        # an upper bound of GP²: the nearest of the clusters' first vertices (on S)
        u2 = mi.Float(dr.inf)
        for cluster in self.clusters:
            u2 = dr.minimum(u2, dr.squared_norm(p - cluster.vertex))
        u = dr.sqrt(u2)
        state = start
        for i, cluster in enumerate(self.clusters):
            def visit(best_d2, best_g, prims=cluster.prims):
                s = (best_d2, best_g)
                for kind, prim in prims:
                    s = tuple(body(s, _PROJECT[kind](p, *prim)))
                return s
            if i == 0:                   # nothing found yet: always visited
                state = visit(*state)
                continue
            # farther than GP's bound everywhere on the ball (margins above rounding)
            bound = dr.minimum(u, dr.sqrt(state[0]))
            reach = dr.fma(bound, 1.0 + 1e-4, cluster.radius + 1e-6)
            needed = dr.squared_norm(p - cluster.centre) <= reach * reach
            state = dr.if_stmt(args=state, cond=needed, true_fn=visit,
                               false_fn=lambda d2, g: (d2, g),
                               label="hypertexture_closest_cluster")
        d2, g = state
        return g, dr.safe_sqrt(d2)


def project_closest(prims: Primitives, boundary, p, active=True, exit_distance=None) -> Projection:
    """§2.1: G = closest point of S, R = first hit of H on the ray from G through P.

    ``exit_distance`` (default ``boundary.exit_distance``) measures GR."""
    g, gp = prims.closest(p)
    direction = safe_normalize(p - g, mi.Vector3f(*_FALLBACK))
    gr = (exit_distance or boundary.exit_distance)(g, direction, active)
    return Projection(gp, gr, dr.fma(direction, dr.select(dr.isfinite(gr), gr, 0.0), g))


#: Consecutive unrolled primitives per cluster of :meth:`Primitives.closest`.
CLUSTER = 6


class _Cluster:
    """Consecutive primitives of the fold and a ball holding them all (opaque)."""

    def __init__(self, prims, vertices):
        # the float32 vertices the primitives use, and the float32 centre the test
        # uses; the radius grown by the rounding of coordinates of that magnitude
        vertices = np.asarray(vertices, np.float32).astype(np.float64)
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        centre = (0.5 * (lo + hi)).astype(np.float32).astype(np.float64)
        radius = float(np.max(np.linalg.norm(vertices - centre, axis=1)))
        scale = 1.0 + float(np.max(np.abs(vertices)))
        self.prims = prims                      # [(kind, tuple of opaque vertices)]
        self.centre = opaque_point(centre)
        self.radius = dr.opaque(mi.Float, radius * (1 + 1e-6) + 1e-6 * scale)
        self.vertex = opaque_point(vertices[0])   # a point of S


def _clusters(arrays, counts):
    """The unrolled primitives in the fold's order (kinds in ``counts`` order), cut
    into runs of :data:`CLUSTER`; a primitive lies in the convex hull of its vertices,
    so the ball around a run's vertices holds the run."""
    flat = [(kind, prim) for kind in counts for prim in arrays[kind]]
    out = []
    for i in range(0, len(flat), CLUSTER):
        run = flat[i:i + CLUSTER]
        verts = np.concatenate([np.asarray(prim, np.float64).reshape(-1, 3)
                                for _, prim in run])
        out.append(_Cluster([(kind, tuple(opaque_point(v) for v in prim))
                             for kind, prim in run], verts))
    return out


def smoothing_kernel(x):
    """w(x) = (1 − x²)³ on [0, 1), 0 beyond: C² and compactly supported."""
    t = dr.maximum(1.0 - x * x, 0.0)
    return t * t * t


def project_smooth(prims: Primitives, boundary, p, radius, active=True,
                   exit_distance=None) -> Projection:
    """§2.2: W = 1 − Σwᵢ·GᵢP / (σ·Σwᵢ·GᵢR), wᵢ = w((GᵢP − min_j GⱼP) / radius).

    Measuring each kernel from the *closest* distance keeps the closest primitive at
    weight 1 everywhere (so the sums never vanish) and makes the weights continuous,
    since both GᵢP and minⱼ GⱼP are; as radius → 0 the scheme tends to ``closest``.
    The weighted mean of the Rᵢ serves as R for Φ(R).
    """
    _, gp_min = prims.closest(p)
    fallback = mi.Vector3f(*_FALLBACK)
    exit_distance = exit_distance or boundary.exit_distance

    def body(s, g):
        sw, swp, swr, sr = s
        gp = safe_norm(p - g)
        w = smoothing_kernel(safe_div(gp - gp_min, radius))
        direction = safe_normalize(p - g, fallback)
        gr = exit_distance(g, direction, active & (w > 0))
        w = dr.select(dr.isfinite(gr) & (w > 0), w, 0.0)
        gr = dr.select(w > 0, gr, 0.0)
        return (sw + w, dr.fma(w, gp, swp), dr.fma(w, gr, swr),
                sr + (g + direction * gr) * w)

    zero = mi.Float(0.0)
    sw, swp, swr, sr = prims.fold(p, (zero, zero, zero, mi.Point3f(0.0)), body)
    hit = sw > 0
    gp = safe_div(swp, sw)
    gr = dr.select(hit, safe_div(swr, sw), dr.inf)
    return Projection(gp, gr, sr * safe_div(1.0, sw))


def project_skin(skin, p, span, active=True) -> Projection:
    """§2.2 texel skin: P = G + h·N(u, v) in the prism of a triangle of H, R = G + span·N,
    so GP = h·|N| and GR = span·|N| (W = 1 − h/(σ·span)).  Points in no prism (below H,
    above the tallest offset, beside an open mesh's rim) get GR = inf: W = W_MISS."""
    loc = skin.locate(p, active)
    length = safe_norm(loc.n)
    gr = dr.select(loc.found, span * length, dr.inf)
    return Projection(loc.h * length, gr, dr.fma(loc.n, span, loc.g))
