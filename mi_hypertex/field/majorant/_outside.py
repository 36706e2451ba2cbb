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
  :data:`MAX_CLUSTERS`; otherwise a lattice of points on every triangle (each cut into
  m² sub-triangles of longest edge ≤ ε; a triangle's diameter is its longest edge, so
  every point of H lies within ε of a lattice point), voxels of edge s marked where a
  lattice point falls and their Euclidean distance transform (scipy.ndimage: the
  distance from each voxel centre c_v to the nearest marked voxel's centre); a point
  of H lies within ε of a lattice point, itself within (√3/2)·s of its voxel's centre,
  so D(P) ≥ EDT(c_v) − |P − c_v| − (√3/2)·s − ε for P in voxel v; the same steps the
  other way bound it from below by D(P) − (2√3 + 1)·s (s a third of the cell's
  half-diagonal, ε = s/2: within 1.5 half-diagonals of the true distance).  (It replaced the bounding boxes of 1024 clusters of triangles, only as
  good as the clusters are small: on the 52 k-triangle teapot they left 12 k of its
  19.5 k non-empty 64³ cells empty in fact but unproved; the lattice leaves 6.5 k.)  D is
  1-Lipschitz, so D⁻ = that at the cell centre minus the half-diagonal.  When D⁻ > 0 the cell does not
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

#: Most triangles whose exact distances each cell computes (cost per cell: one each);
#: larger meshes are bounded through a lattice of points.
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
    if kind == "triangles":               # exact distance to every triangle
        n = dr.width(arrays[0])

        def cond(i, best):
            return i < n

        def body(i, best):
            a, b, c = (dr.gather(mi.Point3f, x, i) for x in arrays[:3])
            g = closest_on_triangle(centres, a, b, c)
            return i + 1, dr.minimum(best, dr.squared_norm(centres - g))

        _, d2 = dr.while_loop((mi.UInt32(0), mi.Float(dr.inf)), cond, body,
                              label="majorant_mesh_distance")
        d = dr.safe_sqrt(d2) * (1 - 1e-5) - arrays[-1]
    else:                                 # the lattice's bound (module docstring)
        d = _lattice_distance(boundary, centres, half_diagonal)
    d_lo = dr.maximum(d - half_diagonal, 0.0)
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


#: Voxel edge of the distance grid relative to the queried boxes' half-diagonal, and
#: most voxels (coarser voxels beyond).
VOXEL_SPACING = 1.0 / 3.0
MAX_VOXELS = 1 << 24

_DISTANCE_GRIDS = weakref.WeakKeyDictionary()   # Boundary -> (edge, box, grid, …)


def _lattice_distance(boundary, centres, half_diagonal):
    """A lower bound of the distance from ``centres`` (mi.Point3f) to the mesh H (module
    docstring): EDT(c_v) − |P − c_v| − (√3/2)·s − ε in the voxel v of P, the distance to
    H's padded box outside the grid; minus float32 slack."""
    h = float(np.max(np.array(half_diagonal)))
    p = np.array(centres, dtype=np.float64).reshape(3, -1).T
    s, origin, edt, eps, slack = _distance_grid(boundary, VOXEL_SPACING * h,
                                                p.min(axis=0), p.max(axis=0))
    rel = (p - origin) / s
    idx = np.floor(rel).astype(np.int64)
    shape = np.array(edt.shape)
    inside = np.all((idx >= 0) & (idx < shape), axis=1)
    d = np.empty(len(p))
    i = idx[inside]
    to_centre = np.linalg.norm((rel[inside] - i - 0.5) * s, axis=1)
    d[inside] = edt[i[:, 0], i[:, 1], i[:, 2]] - to_centre - 0.5 * np.sqrt(3.0) * s - eps
    box_lo, box_hi = origin, origin + shape * s
    gap = np.maximum(np.maximum(box_lo - p[~inside], p[~inside] - box_hi), 0.0)
    d[~inside] = np.linalg.norm(gap, axis=1)
    return mi.Float(np.asarray(d * (1 - 1e-6) - slack, dtype=np.float32))


def _distance_grid(boundary, edge, q_lo, q_hi):
    """(voxel edge s, origin, EDT, ε, slack): voxels of edge ≈ ``edge`` over H's box and
    the queried points' box [q_lo, q_hi] (padded by two voxels), marked where a lattice point of H falls (every point of H within
    ε = s/2 of one); EDT = the distance from each voxel centre to the nearest marked
    voxel's centre (scipy.ndimage), so D(c_v) ≥ EDT(c_v) − (√3/2)·s − ε."""
    from scipy.ndimage import distance_transform_edt
    cached = _DISTANCE_GRIDS.get(boundary)
    if cached is not None and cached[0] <= edge and np.all(cached[1] <= q_lo) \
            and np.all(cached[2] >= q_hi):
        return cached[3:]
    v, f = boundary.mesh_arrays()
    lo = np.minimum(v.min(axis=0), q_lo)
    hi = np.maximum(v.max(axis=0), q_hi)
    s = edge
    while np.prod(np.ceil((hi - lo) / s) + 4) > MAX_VOXELS:
        s *= 1.25
    origin = lo - 2 * s
    shape = (np.ceil((hi - lo) / s) + 4).astype(np.int64)
    tri = v[f]                                              # (T, 3, 3)
    edges = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2]], 1)
    longest = np.linalg.norm(edges, axis=-1).max(axis=1)
    m = np.maximum(1, np.ceil(longest / (0.5 * s))).astype(np.int64)
    marked = np.zeros(shape, dtype=bool)
    for mm in np.unique(m):
        sel = tri[m == mm]
        i, j = np.meshgrid(np.arange(mm + 1), np.arange(mm + 1), indexing="ij")
        keep = i + j <= mm
        b1, b2 = i[keep] / mm, j[keep] / mm                 # barycentric lattice
        b0 = 1.0 - b1 - b2
        for start in range(0, len(sel), 1 << 14):           # bounded memory
            t = sel[start:start + (1 << 14)]
            q = (b0[None, :, None] * t[:, None, 0] + b1[None, :, None] * t[:, None, 1]
                 + b2[None, :, None] * t[:, None, 2]).reshape(-1, 3)
            k = np.clip(np.floor((q - origin) / s).astype(np.int64), 0, shape - 1)
            marked[k[:, 0], k[:, 1], k[:, 2]] = True
    # sub-triangles of longest edge longest/m ≤ s/2: every point of H within ε of the lattice
    eps = float(np.max(longest / m))
    edt = distance_transform_edt(~marked, sampling=s)
    size = float(np.max(v.max(axis=0) - v.min(axis=0)))
    slack = 1e-6 * (size + float(np.max(np.abs(v)))) + 1e-6 * s
    _DISTANCE_GRIDS[boundary] = (edge, lo, hi, s, origin, edt, eps, slack)
    return s, origin, edt, eps, slack


def _clusters(boundary, count):
    """('triangles', (a, b, c, slack), outward) for at most ``count`` triangles (slack
    covers float32 rounding of the geometry), else ('lattice', None, outward)."""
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
        value = ("lattice", None, outward)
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
