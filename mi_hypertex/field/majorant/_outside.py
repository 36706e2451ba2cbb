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
from ...numerics import owned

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


def mesh_cell_outside(boundary, centres, half_diagonal, count, max_voxels=None):
    """(outside, D⁻) per cell of a mesh boundary; ``centres`` mi.Point3f per cell,
    ``half_diagonal`` an mi.Float; ``max_voxels`` caps the lattice's distance grid
    (default :data:`MAX_VOXELS`); top level (evaluates)."""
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
        d = _lattice_distance(boundary, centres, half_diagonal, max_voxels)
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


def _lattice_distance(boundary, centres, half_diagonal, max_voxels=None):
    """A lower bound of the distance from ``centres`` (mi.Point3f) to the mesh H (module
    docstring): EDT(c_v) − |P − c_v| − (√3/2)·s − ε in the voxel v of P, the distance to
    H's padded box outside the grid; minus float32 slack."""
    p, edge, q_lo, q_hi = _lattice_query(centres, half_diagonal)
    s, origin, edt, eps, slack = _distance_grid(boundary, edge, q_lo, q_hi, max_voxels)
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
    return owned(mi.Float, np.asarray(d * (1 - 1e-6) - slack, dtype=np.float32))


def _lattice_query(centres, half_diagonal):
    """(points (N, 3), voxel edge, box) of :func:`_lattice_distance`'s distance grid: the
    points' box grown by 2h (finer queries about the same boxes, the children of the
    majorant's refinement, find it cached)."""
    h = float(np.max(np.array(half_diagonal)))
    p = np.array(centres, dtype=np.float64).reshape(3, -1).T
    return p, VOXEL_SPACING * h, p.min(axis=0) - 2 * h, p.max(axis=0) + 2 * h


_PENDING = weakref.WeakKeyDictionary()   # Boundary -> (edge, q_lo, q_hi, max_voxels, Future)
_EXECUTOR = []


def prefetch_lattice(boundary, centres, half_diagonal, count, max_voxels=None):
    """Start, in a worker thread, the distance grid that
    ``mesh_cell_outside(boundary, centres, half_diagonal, count, max_voxels)`` will ask
    for, unless the exact distances or a cached grid serve it: numpy's and scipy's
    distance transform release the GIL, so it overlaps the caller's next top-level work
    (the majorant build's shrink grid, a transform of the same size).  The same
    function, the same arrays; :func:`_distance_grid` takes the result.  Top level."""
    if _clusters(boundary, count)[0] != "lattice":
        return
    _, edge, q_lo, q_hi = _lattice_query(centres, half_diagonal)
    if _cached_grid(boundary, edge, q_lo, q_hi, max_voxels) is not None:
        return
    if not _EXECUTOR:
        from concurrent.futures import ThreadPoolExecutor
        _EXECUTOR.append(ThreadPoolExecutor(max_workers=1,
                                            thread_name_prefix="mi_hypertex_edt"))
    v, f = boundary.mesh_arrays()
    _PENDING[boundary] = (edge, q_lo, q_hi, max_voxels, _EXECUTOR[0].submit(
        _distance_arrays, v, f, edge, q_lo, q_hi, max_voxels))


def _cached_grid(boundary, edge, q_lo, q_hi, max_voxels=None):
    """The cached distance grid's (s, origin, EDT, ε, slack) if it serves the query."""
    cached = _DISTANCE_GRIDS.get(boundary)
    if cached is not None and np.all(cached[1] <= q_lo) and np.all(cached[2] >= q_hi):
        v, _ = boundary.mesh_arrays()
        lo = np.minimum(v.min(axis=0), q_lo)
        hi = np.maximum(v.max(axis=0), q_hi)
        if _serves(cached[0], cached[3], _voxel_edge(edge, lo, hi, max_voxels)):
            return cached[3:]
    return None


def _distance_grid(boundary, edge, q_lo, q_hi, max_voxels=None):
    """(voxel edge s, origin, EDT, ε, slack) of :func:`_build_distance_grid` over H's box
    and [q_lo, q_hi], cached per boundary (reused by any query it serves:
    :func:`_serves`, over a box inside the cached one)."""
    pending = _PENDING.pop(boundary, None)
    if pending is not None:                  # cached like a grid built here: it serves
        out = pending[-1].result()           # this query if it covers it (_cached_grid)
        _DISTANCE_GRIDS[boundary] = (pending[0], np.array(pending[1]),
                                     np.array(pending[2])) + out
    cached = _cached_grid(boundary, edge, q_lo, q_hi, max_voxels)
    if cached is not None:
        return cached
    out = _build_distance_grid(boundary, edge, q_lo, q_hi, max_voxels)
    _DISTANCE_GRIDS[boundary] = (edge, np.array(q_lo), np.array(q_hi)) + out
    return out


def _voxel_edge(edge, lo, hi, max_voxels=None):
    """The voxel edge a grid over [lo, hi] asked at ``edge`` gets: coarser by steps of
    1.25 until it has at most ``max_voxels`` (default :data:`MAX_VOXELS`, a box padded by
    two voxels each side)."""
    cap = MAX_VOXELS if max_voxels is None else max_voxels
    s = edge
    while np.prod(np.ceil((hi - lo) / s) + 4) > cap:
        s *= 1.25
    return s


def _serves(asked, s, wanted):
    """Whether a cached grid asked for voxels of edge ``asked`` (and given ``s``) serves a
    query whose own grid would get edge ``wanted`` (:func:`_voxel_edge`): no coarser
    than one capping step above it, s ≤ 1.25·wanted (the bounds hold at any edge; a
    finer grid is only tighter, and one step is what a capped query over a slightly
    smaller box would gain)."""
    return s <= 1.25 * wanted * (1 + 1e-9) or asked <= wanted


def _build_distance_grid(boundary, edge, q_lo, q_hi, max_voxels=None):
    """(voxel edge s, origin, EDT, ε, slack): voxels of edge ≈ ``edge`` (coarser where
    :data:`MAX_VOXELS` asks) over H's box and the queried points' box [q_lo, q_hi] (padded by two voxels), marked where a lattice point of H falls (every point of H within
    ε = s/2 of one); EDT = the distance from each voxel centre to the nearest marked
    voxel's centre (scipy.ndimage), so D(c_v) ≥ EDT(c_v) − (√3/2)·s − ε."""
    v, f = boundary.mesh_arrays()
    return _distance_arrays(v, f, edge, q_lo, q_hi, max_voxels)


def _distance_arrays(v, f, edge, q_lo, q_hi, max_voxels=None):
    """:func:`_build_distance_grid` on the mesh arrays: numpy and scipy only (no Dr.Jit),
    so that it can run in a worker thread (:func:`prefetch_lattice`)."""
    from scipy.ndimage import distance_transform_edt
    lo = np.minimum(v.min(axis=0), q_lo)
    hi = np.maximum(v.max(axis=0), q_hi)
    s = _voxel_edge(edge, lo, hi, max_voxels)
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
    return mi.Point3f(*(owned(mi.Float, a[:, k]) for k in range(3)))


# -- the shrink certificate: a bound of GR through the homothety about G -----------------
r"""GR ≤ λ·GP where the shrunk point G + λ(P − G) lies outside H.

R is the first hit of H on the ray from G (inside H) through P, so the half-open
segment [G, R) lies inside H.  If Q_λ = G + λ·(P − G), λ ∈ (0, 1], lies outside H, it is
not on [G, R): λ·GP ≥ GR, and then W = 1 − GP/(σ·GR) ≤ 1 − 1/(σ⁺·λ) (``closest``; for
``smooth`` every GᵢRᵢ ≤ λ·GᵢP for the primitives of weight > 0, hence the weighted
means too).  In particular W ≤ 0 (nothing, any profile) once λ ≤ 1/σ⁺: a P whose point
shrunk towards its skeleton point by σ⁺ is still outside H is outside the perturbed
object.  This holds whether P itself is inside or outside H, and needs no distance from
P to H at all (it is exact on the unperturbed surface: W = 1 − 1/σ where GR = GP/σ).

Over a box B (centre c, half-diagonal h): G(P) is the projection of P onto one primitive
Sᵢ of the skeleton, a convex set, so G(P) = πᵢ(P) with |πᵢ(P) − πᵢ(c)| ≤ |P − c| ≤ h
(projection onto a convex set is 1-Lipschitz), and only primitives with dᵢ(c) ≤ d_S(c)
+ 2h can be closest somewhere in B (``smooth``: + the kernel radius, beyond which the
weight is 0).  Hence Q_λ ∈ ball(qᵢ, h), qᵢ = πᵢ(c) + λ·(c − πᵢ(c)), since
Q_λ − qᵢ = (1 − λ)(G − πᵢ(c)) + λ(P − c).  Those balls are proved outside H by
:func:`ball_outside`.

Outside H, per voxel of the distance transform above: a voxel is *clear* when its box
is at positive distance from H (D⁻(c_v) > (√3/2)·s); face-adjacent clear voxels form a
connected set that does not meet H, so each connected component (scipy.ndimage.label)
lies on one side of H, and a component holding a voxel centre outside H's bounding box
is outside H.  For q in a clear voxel of such a component, D(q) ≥ D⁻(c_v) − |q − c_v|,
and ball(q, r) with r below that does not meet H and contains q: it lies outside H.
Components that do not reach beyond H's box (enclosed pockets, H's inside) prove nothing.
"""

#: Voxel edge of the shrink certificate's distance transform, relative to the sub-boxes'
#: half-diagonal (the balls it proves outside have that radius).
SHRINK_SPACING = 0.2


class ShrinkGrid:
    """The outside certificate on voxels (block comment above): per voxel D⁻(c_v) where
    the voxel is clear and in a component outside H, −1e30 elsewhere (mi.Float, flat
    (ix·ny + iy)·nz + iz), with the voxel grid's origin and edge as opaque variables."""

    def __init__(self, val, origin, s, shape, box):
        self.val = val
        self.box_lo = dr.opaque(mi.Point3f, [float(x) for x in box[0]])
        self.box_hi = dr.opaque(mi.Point3f, [float(x) for x in box[1]])
        self.origin = dr.opaque(mi.Point3f, [float(x) for x in origin])
        self.inv_s = dr.opaque(mi.Float, 1.0 / s)
        self.s = dr.opaque(mi.Float, s)
        self.shape = tuple(int(x) for x in shape)
        self.edge = float(s)

    def ball_outside(self, q, r):
        """True where ball(q, r) provably lies outside H (q mi.Point3f, r mi.Float)."""
        rel = (q - self.origin) * self.inv_s
        i = mi.Vector3i(dr.floor(rel))
        nx, ny, nz = self.shape
        inside = (i.x >= 0) & (i.y >= 0) & (i.z >= 0) & (i.x < nx) & (i.y < ny) & (i.z < nz)
        flat = mi.UInt32((i.x * ny + i.y) * nz + i.z)
        d = dr.gather(mi.Float, self.val, flat, inside)
        to_centre = dr.norm((rel - mi.Vector3f(i) - 0.5) * self.s)
        # beyond H's box: outside H, at least that box's distance away
        gap = dr.norm(dr.maximum(dr.maximum(self.box_lo - q, q - self.box_hi), 0.0))
        return (inside & (d - to_centre > r)) | (gap > r)


_SHRINK_GRIDS = weakref.WeakKeyDictionary()     # Boundary -> (edge, lo, hi, ShrinkGrid)


def shrink_grid(boundary, edge, max_voxels=None) -> ShrinkGrid:
    """The :class:`ShrinkGrid` of a mesh boundary, voxels of edge ≈ ``edge`` over H's box
    grown by a tenth of its size (beyond, the distance to H's box serves), at most
    ``max_voxels`` (default :data:`MAX_VOXELS`); top level (evaluates); cached per
    boundary (reused by any query it serves, :func:`_serves`)."""
    from scipy.ndimage import label
    v, _ = boundary.mesh_arrays()
    v_lo, v_hi = v.min(axis=0), v.max(axis=0)
    grow = max(4 * edge, 0.1 * float(np.max(v_hi - v_lo)))   # balls beside H's box
    cached = _SHRINK_GRIDS.get(boundary)
    if cached is not None and _serves(cached[0], cached[1].edge, _voxel_edge(
            edge, v_lo - grow, v_hi + grow, max_voxels)):
        return cached[1]
    s, origin, edt, eps, slack = _build_distance_grid(boundary, edge, v_lo - grow,
                                                      v_hi + grow, max_voxels)
    half = 0.5 * np.sqrt(3.0) * s
    d_centre = edt - half - eps - slack                  # D(c_v) ≥ this (docstring above)
    clear = d_centre > half * (1 + 1e-6)
    labels, count = label(clear)                         # 6-connected components
    axes = [origin[k] + (np.arange(edt.shape[k]) + 0.5) * s for k in range(3)]
    beyond = np.zeros(edt.shape, dtype=bool)             # voxel centre outside H's box
    for k in range(3):
        out = (axes[k] < v_lo[k] - 1e-6 * s) | (axes[k] > v_hi[k] + 1e-6 * s)
        shape = [1, 1, 1]
        shape[k] = -1
        beyond |= out.reshape(shape)
    outer = np.zeros(count + 1, dtype=bool)
    outer[np.unique(labels[beyond & clear])] = True
    outer[0] = False                                     # label 0: not clear
    val = np.where(outer[labels], d_centre * (1 - 1e-6), -1e30).astype(np.float32)
    pad = 1e-6 * float(np.max(np.abs(v))) + slack        # float32 rounding of the box
    grid = ShrinkGrid(mi.Float(val.ravel()), origin, s, edt.shape, (v_lo - pad, v_hi + pad))
    dr.eval(grid.val)
    _SHRINK_GRIDS[boundary] = (edge, grid)
    return grid


class SphereShrink:
    """:class:`ShrinkGrid`'s test for a round sphere H (centre C, radius ρ): exact,
    ball(q, r) is outside H iff |q − C| − ρ > r."""

    def __init__(self, centre, rho):
        self.centre, self.rho = centre, rho

    def ball_outside(self, q, r):
        return dr.norm(q - self.centre) - self.rho > r
