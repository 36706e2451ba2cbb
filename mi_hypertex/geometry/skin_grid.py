"""A uniform grid over the texel prisms of a skin, built and queried in Dr.Jit.

Each prism is cut into height slabs about one cell thick; every slab's bounding box (of
its six corners, which contain it: see :mod:`.skin`) is binned into the cells it
overlaps.  The bins are filled by a counting sort (``dr.scatter_inc`` for the slot of
each entry in its cell, exclusive prefix sums for the cell offsets), without a Python
loop over triangles.  Cells are about one mean edge long, so a cell holds a bounded
number of prism pieces however fine the mesh: the cost of a query does not grow with
the triangle count.  The grid's origin, cell size and dimensions are opaque JIT
variables, so rebuilding it (a new ``span``) does not recompile the kernels that read it.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

#: Upper bounds on the memory the grid may take (cells, and face references).
MAX_CELLS = 1 << 22
MAX_ENTRIES = 1 << 24


class PrismGrid:
    """Cells → lists of prism (face) indices; :meth:`cell_range` for the query loop."""

    def __init__(self, faces, h_top: float, lo: np.ndarray, hi: np.ndarray,
                 edge: float):
        """``faces``: the skin's Dr.Jit face arrays (a, e1, e2, na, d1, d2, width F);
        prisms span heights [0, ``h_top``]; [``lo``, ``hi``]: a box holding every prism
        (numpy); ``edge``: the mean edge length of H (the first cell size tried)."""
        extent = np.maximum(hi - lo, 1e-9)
        cell = max(float(edge), float(np.max(extent)) * 1e-6)
        while True:
            dims = np.maximum(np.ceil(extent / cell).astype(np.int64), 1)
            if int(np.prod(dims)) <= MAX_CELLS:
                built = self._build(faces, h_top, lo, cell, dims)
                if built is not None:
                    break
            cell *= 1.5
        self.cell = cell                                    # cell edge (host)
        self.dims = dims                                    # cells per axis (host)
        self.entries, self.cell_start, self.cell_count, self.max_count = built
        self.origin = dr.opaque(mi.Point3f, [float(x) for x in lo])  # grid corner
        self.inv_cell = dr.opaque(mi.Float, 1.0 / cell)
        self.dims_jit = tuple(dr.opaque(mi.Int32, int(d)) for d in dims)

    def _build(self, faces, h_top, lo, cell, dims):
        a, e1, e2, na, d1, d2 = faces
        nf = dr.width(a)
        slabs = max(int(np.ceil(h_top / cell)), 1)          # height pieces per prism
        item = dr.arange(mi.UInt32, nf * slabs)
        face = item // slabs
        s = mi.Float(item % slabs)
        h0, h1 = s * (h_top / slabs), (s + 1.0) * (h_top / slabs)
        base = dr.gather(mi.Point3f, a, face)
        normal = dr.gather(mi.Vector3f, na, face)
        verts = ((base, normal),
                 (base + dr.gather(mi.Vector3f, e1, face), normal + dr.gather(mi.Vector3f, d1, face)),
                 (base + dr.gather(mi.Vector3f, e2, face), normal + dr.gather(mi.Vector3f, d2, face)))
        corners = [dr.fma(n, h, p) for p, n in verts for h in (h0, h1)]
        bmin, bmax = corners[0], corners[0]
        for x in corners[1:]:
            bmin, bmax = dr.minimum(bmin, x), dr.maximum(bmax, x)
        origin = mi.Point3f(*(float(x) for x in lo))
        dims_i = [int(d) for d in dims]
        # a slack of 1e-4 cell on either side covers rounding in the corners
        i0 = mi.Vector3i(dr.floor((bmin - origin) / cell - 1e-4))
        i1 = mi.Vector3i(dr.floor((bmax - origin) / cell + 1e-4))
        for k in range(3):
            i0[k] = dr.clip(i0[k], 0, dims_i[k] - 1)
            i1[k] = dr.clip(i1[k], 0, dims_i[k] - 1)
        n = i1 - i0 + 1
        count = mi.UInt32(n.x * n.y * n.z)
        total = int(dr.sum(count)[0]) if dr.width(count) else 0
        if total > MAX_ENTRIES:
            return None
        offset = dr.prefix_sum(count)                       # exclusive
        # owner item of every entry: a 1 where each item's run starts, summed up
        marks = dr.zeros(mi.UInt32, total)
        dr.scatter(marks, mi.UInt32(1), offset, active=item > 0)
        owner = dr.prefix_reduce(dr.ReduceOp.Add, marks, exclusive=False)
        entry = dr.arange(mi.UInt32, total)
        local = mi.Int32(entry - dr.gather(mi.UInt32, offset, owner))
        o0 = dr.gather(mi.Vector3i, i0, owner)
        # ≥ 1 even in the masked tail lanes of a packet, which integer division would trap
        on = dr.maximum(dr.gather(mi.Vector3i, n, owner), 1)
        ix = o0.x + local % on.x
        iy = o0.y + (local // on.x) % on.y
        iz = o0.z + local // (on.x * on.y)
        cell_id = mi.UInt32(ix + dims_i[0] * (iy + dims_i[1] * iz))
        # counting sort by cell
        cell_count = dr.zeros(mi.UInt32, int(np.prod(dims)))
        slot = dr.scatter_inc(cell_count, cell_id)
        dr.eval(slot, cell_count)
        cell_start = dr.prefix_sum(cell_count)
        entries = dr.zeros(mi.UInt32, total)
        dr.scatter(entries, owner // slabs,
                   dr.gather(mi.UInt32, cell_start, cell_id) + slot)
        dr.eval(entries, cell_start)
        max_count = int(dr.max(cell_count)[0])
        return entries, cell_start, cell_count, max_count

    def cell_range(self, p, active=True):
        """(start, end) into :attr:`entries` of the cell holding ``p``; empty outside."""
        ijk = mi.Vector3i(dr.floor((p - self.origin) * self.inv_cell))
        nx, ny, nz = self.dims_jit
        inside = (active & (ijk.x >= 0) & (ijk.y >= 0) & (ijk.z >= 0)
                  & (ijk.x < nx) & (ijk.y < ny) & (ijk.z < nz))
        c = mi.UInt32(dr.select(inside, ijk.x + nx * (ijk.y + ny * ijk.z), 0))
        start = dr.gather(mi.UInt32, self.cell_start, c, inside)
        count = dr.gather(mi.UInt32, self.cell_count, c, inside)
        return start, start + dr.select(inside, count, 0)

    def stats(self) -> dict:
        counts = np.array(self.cell_count)
        nonempty = counts[counts > 0]
        return {"cells": int(np.prod(self.dims)), "cell": self.cell,
                "entries": int(dr.width(self.entries)), "max_per_cell": self.max_count,
                "mean_per_nonempty_cell": float(nonempty.mean()) if len(nonempty) else 0.0}
