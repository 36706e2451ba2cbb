r"""Boxes outside the boundary H, and how far outside: the "outside" bound of W.

If P lies outside H, the segment from G (inside H, as S is) to P crosses H, so its first
hit R lies on it and |P − R| ≥ D(P), the distance from P to H: GR ≤ GP − D(P) (for
``smooth`` every GᵢRᵢ ≤ GᵢP − D, hence their weighted means too).  Then

    W = 1 − GP/(σ·GR) ≤ 1 − GP/(σ·(GP − D)) ≤ 1 − GP⁺/(σ⁺·(GP⁺ − D⁻)),

the last step because GP/(GP − D) decreases in GP and increases in D; GP⁺ ≥ GP on the box
(``closest``: d_S(c) + h; ``smooth``: d_S(c) + h + smoothing, since primitives farther than
the kernel radius beyond the closest one have weight 0).  W ≤ 0, i.e. nothing for any
profile, once D⁻ ≥ (1 − 1/σ⁺)·GP⁺: the empty space around a non-convex H that the
structural bound of :mod:`._bounds` alone cannot see (its GR⁺ is global).

D⁻ and "outside" per box:
- round sphere (centre C, radius ρ): exact, D = |P − C| − ρ > 0 outside, so
  D⁻ = dist(C, box) − ρ;
- mesh: the exact distance to every triangle when there are at most
  :data:`MAX_CLUSTERS`; otherwise the triangles are grouped in spatial clusters (Morton
  order of their centroids), each inside the bounding box Bⱼ of its vertices (a triangle
  is the convex hull of its vertices), so D(P) ≥ minⱼ dist(P, Bⱼ).  D is 1-Lipschitz, so
  D⁻ = that at the cell centre minus the half-diagonal.  When D⁻ > 0 the cell does not
  meet H and lies on one side of it: the side of its centre, from the orientation of the first surface hit along
  three skew rays, by majority (H is closed and consistently wound, checked at load; the
  outward sense of its normals is read from rays entering it from outside its box).
"""

from __future__ import annotations

import weakref

import drjit as dr
import mitsuba as mi
import numpy as np

from ...geometry.closest import closest_on_triangle

#: Most triangle clusters a mesh is reduced to (cost per cell: one distance each).
MAX_CLUSTERS = 1024

_DIRECTIONS = ((0.5774, 0.5771, 0.5777), (-0.3, 0.9, -0.31622777), (0.8, -0.36, 0.48))

_CLUSTERS = weakref.WeakKeyDictionary()      # Boundary -> (centres, radii, outward sign)


def sphere_box_outside(centre, rho, lo, hi):
    """(outside, D⁻) of boxes [lo, hi] against a round sphere: exact."""
    nearest = dr.norm(dr.maximum(dr.maximum(lo - centre, centre - hi), 0.0))
    d = nearest - rho
    return d > 0, dr.maximum(d, 0.0)


def mesh_cell_outside(boundary, centres, half_diagonal, count):
    """(outside, D⁻) per cell of a mesh boundary; ``centres`` mi.Point3f per cell,
    ``half_diagonal`` an mi.Float; top level (evaluates)."""
    kind, arrays, outward = _clusters(boundary, count)
    n = dr.width(arrays[0])

    def cond(i, best):
        return i < n

    def body(i, best):
        a, b = (dr.gather(mi.Point3f, x, i) for x in arrays[:2])
        if kind == "triangles":           # exact distance to the triangle
            g = closest_on_triangle(centres, a, b, dr.gather(mi.Point3f, arrays[2], i))
            d2 = dr.squared_norm(centres - g)
        else:                             # distance to the box of a cluster's vertices
            d2 = dr.squared_norm(dr.maximum(dr.maximum(a - centres, centres - b), 0.0))
        return i + 1, dr.minimum(best, d2)

    _, d2 = dr.while_loop((mi.UInt32(0), mi.Float(dr.inf)), cond, body,
                          label="majorant_mesh_distance")
    d_lo = dr.maximum(dr.safe_sqrt(d2) * (1 - 1e-5) - arrays[-1] - half_diagonal, 0.0)
    votes = mi.UInt32(0)
    for direction in _DIRECTIONS:
        v = mi.Vector3f(*(float(x / np.linalg.norm(direction)) for x in direction))
        si = boundary.scene.ray_intersect(mi.Ray3f(centres, v), d_lo > 0)
        # leaving through an outward face means the centre is inside
        leaving = si.is_valid() & (outward * dr.dot(si.n, v) > 0)
        votes += dr.select(leaving, 0, 1)
    outside = (d_lo > 0) & (votes >= 2)
    dr.eval(outside, d_lo)
    return outside, d_lo


def _clusters(boundary, count):
    """('triangles', (a, b, c, slack), outward) for at most ``count`` triangles, else
    ('boxes', (lo, hi, slack), outward): the bounding boxes of ``count`` clusters of
    triangles consecutive in the Morton order of their centroids; slack covers float32
    rounding of the geometry."""
    cached = _CLUSTERS.get(boundary)
    if cached is not None and cached[0] == count:
        return cached[1]
    v, f = boundary.mesh_arrays()
    tri = v[f]                                              # (T, 3, 3)
    size = float(np.max(v.max(axis=0) - v.min(axis=0)))
    slack = 1e-6 * (size + float(np.max(np.abs(v))))
    outward = _outward_sign(boundary, v)
    if len(tri) <= count:
        value = ("triangles", tuple(_points(tri[:, k]) for k in range(3)) + (slack,), outward)
    else:
        centroid = tri.mean(axis=1)
        lo, hi = centroid.min(axis=0), centroid.max(axis=0)
        q = np.clip((centroid - lo) / np.maximum(hi - lo, 1e-12) * 1023, 0, 1023)
        order = np.argsort(_morton(q.astype(np.uint64)), kind="stable")
        groups = np.array_split(order, count)
        box_lo = np.array([tri[g].reshape(-1, 3).min(axis=0) for g in groups])
        box_hi = np.array([tri[g].reshape(-1, 3).max(axis=0) for g in groups])
        value = ("boxes", (_points(box_lo), _points(box_hi), slack), outward)
    _CLUSTERS[boundary] = (count, value)
    return value


def _outward_sign(boundary, v):
    """+1 if the shape's normals ``si.n`` point out of H, −1 if in (e.g. a mesh loaded
    with ``flip_normals``): rays from outside H's box towards it enter H at their first
    hit, so dot(n, d) < 0 there for outward normals; majority over 26 rays."""
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre, size = 0.5 * (lo + hi), float(np.max(hi - lo)) + 1e-6
    dirs = np.array([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)
                     if (x, y, z) != (0, 0, 0)], dtype=np.float64)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = centre + 2.0 * size * dirs
    si = boundary.scene.ray_intersect(mi.Ray3f(_points(origins), mi.Vector3f(_points(-dirs))))
    n = np.array(si.n, dtype=np.float64).reshape(3, -1).T
    hit = np.array(si.is_valid())
    entering = np.einsum("ij,ij->i", n, -dirs)[hit]
    return 1.0 if np.sum(entering < 0) >= np.sum(entering > 0) else -1.0


def _points(a):
    a = np.asarray(a, dtype=np.float32)
    return mi.Point3f(*(mi.Float(np.ascontiguousarray(a[:, k])) for k in range(3)))


def _morton(q):
    def spread(x):
        x = x & 0x3FF
        x = (x | (x << 16)) & 0x030000FF
        x = (x | (x << 8)) & 0x0300F00F
        x = (x | (x << 4)) & 0x030C30C3
        return (x | (x << 2)) & 0x09249249
    return spread(q[:, 0]) | (spread(q[:, 1]) << 1) | (spread(q[:, 2]) << 2)
