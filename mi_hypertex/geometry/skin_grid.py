"""A hashed uniform grid over the texel prisms of a skin, built and queried in Dr.Jit.

Each prism is cut into height slabs about one cell thick; every slab's bounding box (of
its six corners, which contain it: see :mod:`.skin`) is binned into the cells it
overlaps, less the cells its hull misses along the face normal (one separating axis:
a tilted triangle's box is mostly empty).  Cells are about one mean edge long, so a cell
holds a bounded number of prism pieces however fine the mesh: the cost of a query does
not grow with the triangle count.

Only occupied cells cost memory: a cell (i, j, k) is stored in bucket hash(i, j, k) of a
table about as large as the number of entries (a collision only adds candidates, whose
solve then fails), so a far-away part of the mesh enlarges neither the table nor the
cells.  The buckets are filled by a counting sort (``dr.scatter_inc`` for each entry's
slot, an exclusive prefix sum for the bucket offsets), without a Python loop over
triangles.  Origin, cell size, table mask and box are opaque JIT variables, so a rebuilt
grid (a new ``span``) does not recompile the kernels that read it.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

#: Upper bound on the face references the grid may hold (cells grow past it).
MAX_ENTRIES = 1 << 24

#: First cell size tried, in mean edge lengths of H.  Smaller cells mean fewer
#: candidate prisms per query (the loop runs as long as the packet's longest bucket)
#: and more entries: 0.4 halved the render time of the cotton torus against 1.0
#: (issue 17 §1); the cell grows while the entries exceed the budget below.
CELL_FACTOR = 0.4

#: Candidate entries (before the hull cull) allowed per face before the cell grows.
ENTRIES_PER_FACE = 1024

#: Entries per hash bucket, on average: a larger table has fewer collisions (each adds
#: another cell's prisms as candidates) for 8 bytes a bucket.
TABLE_LOAD = 2

#: Spatial-hash multipliers (large primes).
_PRIMES = (73856093, 19349663, 83492791)


class PrismGrid:
    """Cells → lists of prism (face) indices; :meth:`cell_range` for the query loop."""

    def __init__(self, faces, h_top: float, lo: np.ndarray, hi: np.ndarray,
                 edge: float):
        """``faces``: the skin's Dr.Jit face arrays (a, e1, e2, na, d1, d2, width F);
        prisms span heights [0, ``h_top``]; [``lo``, ``hi``]: a box holding every prism
        (numpy); ``edge``: the mean edge length of H (the first cell size tried)."""
        extent = np.maximum(hi - lo, 1e-9)
        # at most 2^20 cells along an axis keeps the integer cell coordinates exact
        cell = max(CELL_FACTOR * float(edge), float(np.max(extent)) * 2.0 ** -20)
        while (built := self._build(faces, h_top, lo, cell)) is None:
            cell *= 1.5
        self.cell = cell                                    # cell edge (host)
        self.entries, self.bucket_start, self.bucket_count, self.max_count = built
        self.origin = dr.opaque(mi.Point3f, [float(x) for x in lo])  # grid corner
        self.inv_cell = dr.opaque(mi.Float, 1.0 / cell)
        self.mask = dr.opaque(mi.UInt32, dr.width(self.bucket_count) - 1)
        self.box = (dr.opaque(mi.Point3f, [float(x) for x in lo]),
                    dr.opaque(mi.Point3f, [float(x) for x in hi]))

    def _build(self, faces, h_top, lo, cell):
        a, e1, e2, na, d1, d2 = faces
        nf = dr.width(a)
        n_slabs = max(int(np.ceil(h_top / cell)), 1)        # height pieces per prism
        # opaque, so that a new span or mesh rebuilds without recompiling
        slabs = dr.opaque(mi.UInt32, n_slabs)
        dh = dr.opaque(mi.Float, h_top / n_slabs)
        item = dr.arange(mi.UInt32, nf * n_slabs)
        face = item // slabs
        s = mi.Float(item % slabs)
        h0, h1 = s * dh, (s + 1.0) * dh
        base = dr.gather(mi.Point3f, a, face)
        normal = dr.gather(mi.Vector3f, na, face)
        verts = ((base, normal),
                 (base + dr.gather(mi.Vector3f, e1, face), normal + dr.gather(mi.Vector3f, d1, face)),
                 (base + dr.gather(mi.Vector3f, e2, face), normal + dr.gather(mi.Vector3f, d2, face)))
        corners = [dr.fma(n, h, p) for p, n in verts for h in (h0, h1)]
        bmin, bmax = corners[0], corners[0]
        for x in corners[1:]:
            bmin, bmax = dr.minimum(bmin, x), dr.maximum(bmax, x)
        # the slab's extent along its face normal: a separating axis of its hull
        fn = dr.normalize(dr.cross(dr.gather(mi.Vector3f, e1, face),
                                   dr.gather(mi.Vector3f, e2, face)))
        smin = smax = dr.dot(fn, corners[0])
        for x in corners[1:]:
            smin, smax = dr.minimum(smin, dr.dot(fn, x)), dr.maximum(smax, dr.dot(fn, x))
        origin = dr.opaque(mi.Point3f, [float(x) for x in lo])
        cell_j = dr.opaque(mi.Float, cell)
        # a slack of 1e-4 cell on either side covers rounding in the corners
        i0 = mi.Vector3i(dr.floor((bmin - origin) / cell_j - 1e-4))
        n = mi.Vector3i(dr.floor((bmax - origin) / cell_j + 1e-4)) - i0 + 1
        count = mi.UInt32(n.x * n.y * n.z)
        # (a float sum first: a 32-bit integer sum could wrap for far too small cells)
        if float(dr.sum(mi.Float(count))[0]) > min(MAX_ENTRIES, ENTRIES_PER_FACE * nf):
            return None
        total = int(dr.sum(count)[0])
        offset = dr.prefix_sum(count)                       # exclusive
        # owner item of every entry: a 1 where each item's run starts, summed up
        marks = dr.zeros(mi.UInt32, total)
        dr.scatter(marks, mi.UInt32(1), offset, active=item > 0)
        owner = dr.prefix_reduce(dr.ReduceOp.Add, marks, exclusive=False)
        local = mi.Int32(dr.arange(mi.UInt32, total) - dr.gather(mi.UInt32, offset, owner))
        o0 = dr.gather(mi.Vector3i, i0, owner)
        # ≥ 1 even in the masked tail lanes of a packet, which integer division would trap
        on = dr.maximum(dr.gather(mi.Vector3i, n, owner), 1)
        ijk = mi.Vector3i(o0.x + local % on.x, o0.y + (local // on.x) % on.y,
                          o0.z + local // (on.x * on.y))
        # drop the cells of the box that the slab's hull misses along its face normal
        centre = origin + (mi.Vector3f(ijk) + 0.5) * cell_j
        f_n = dr.gather(mi.Vector3f, fn, owner)
        reach = 0.5 * cell_j * (dr.abs(f_n.x) + dr.abs(f_n.y) + dr.abs(f_n.z)) * (1 + 1e-4)
        c_n = dr.dot(f_n, centre)

        def covers(it, valid):
            """Does slab ``it`` (of the same face) keep this cell?"""
            lo_i = dr.gather(mi.Vector3i, i0, it, valid)
            hi_i = lo_i + dr.gather(mi.Vector3i, n, it, valid) - 1
            return (valid & dr.all((ijk >= lo_i) & (ijk <= hi_i))
                    & (c_n + reach >= dr.gather(mi.Float, smin, it, valid))
                    & (c_n - reach <= dr.gather(mi.Float, smax, it, valid)))

        # ... and keep a face once per cell: only its lowest slab that covers the cell
        keep = covers(owner, True) & ~covers(owner - 1, owner % slabs > 0)
        # counting sort into the buckets of a table ~ as large as the entries
        size = 1 << max(int(np.ceil(np.log2(max(total, 1) / TABLE_LOAD + 1))), 10)
        bucket = _hash(ijk, dr.opaque(mi.UInt32, size - 1))
        bucket_count = dr.zeros(mi.UInt32, size)
        slot = dr.scatter_inc(bucket_count, bucket, keep)
        dr.eval(slot, bucket_count)
        bucket_start = dr.prefix_sum(bucket_count)
        entries = dr.zeros(mi.UInt32, max(int(dr.sum(bucket_count)[0]), 1))
        dr.scatter(entries, owner // slabs,
                   dr.gather(mi.UInt32, bucket_start, bucket) + slot, keep)
        dr.eval(entries, bucket_start)
        max_count = int(dr.max(bucket_count)[0])
        return entries, bucket_start, bucket_count, max_count

    def cell_range(self, p, active=True):
        """(start, end) into :attr:`entries` of the bucket of ``p``'s cell; empty
        outside the grid's box."""
        lo, hi = self.box
        inside = mi.Bool(active) & dr.all((p >= lo) & (p <= hi))
        ijk = mi.Vector3i(dr.floor((dr.clip(p, lo, hi) - self.origin) * self.inv_cell))
        b = _hash(ijk, self.mask)
        start = dr.gather(mi.UInt32, self.bucket_start, b, inside)
        count = dr.gather(mi.UInt32, self.bucket_count, b, inside)
        return start, start + dr.select(inside, count, 0)

    def stats(self) -> dict:
        counts = np.array(self.bucket_count)
        nonempty = counts[counts > 0]
        return {"buckets": len(counts), "cell": self.cell,
                "entries": int(dr.width(self.entries)), "max_per_cell": self.max_count,
                "mean_per_nonempty_cell": float(nonempty.mean()) if len(nonempty) else 0.0}


def _hash(ijk, mask):
    """Bucket of integer cell coordinates (wrapping unsigned arithmetic)."""
    x, y, z = (mi.UInt32(c) for c in ijk)
    return ((x * _PRIMES[0]) ^ (y * _PRIMES[1]) ^ (z * _PRIMES[2])) & mask
