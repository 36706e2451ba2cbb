r"""The inverse deformation Ω⁻¹ (paper §3), smoothly extended from the particles:

    Ω⁻¹(P) = P + s(ΣK)·Σᵢ K(|P − xᵢ(t)|)·(xᵢ(0) − xᵢ(t)) / Σᵢ K(|P − xᵢ(t)|)

* K is inverse-distance with a cutoff radius R (the paper's kernel, made to vanish
  smoothly so that particles entering or leaving the ball do not make a jump): the
  modified Shepard weight K(r) = ((R − r)₊ / (R·r))², r floored at 1e-4·R.  It is
  continuous, C¹ at r = R, and ∝ 1/r² near a particle.
* Points with no particle in reach: s(ΣK) = smoothstep(clamp(ΣK·R², 0, 1)) blends the
  weighted mean towards zero displacement (Ω⁻¹ = identity far from every particle).  s
  = 1 wherever a particle lies within R/2 (K(R/2) = 1/R²), so with R ≥ √3·spacing
  (the default is 2·spacing) every point of H's particle cloud reproduces a constant
  displacement exactly; s·mean is continuous everywhere, since |mean| ≤ maxᵢ|dᵢ| and
  s → 0 as ΣK → 0.  Hence |Ω⁻¹(P) − P| ≤ maxᵢ |xᵢ(t) − xᵢ(0)| (a proved bounds margin).

Acceleration (§3: "a regular grid of voxels, each voxel containing an own list of
particles"): a uniform grid of cells of side ≥ R over the current particles, rebuilt by
a counting sort in Dr.Jit (``dr.scatter_inc`` for the slot in the cell, an exclusive
``dr.prefix_sum`` for the cell starts, a scatter into cell order).  A query visits the 27
cells around P as 9 runs of 3 consecutive cells (x-major indexing), in one symbolic loop.
Grid origin, size and cell side are opaque variables: a rebuild never recompiles.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..numerics import opaque_point

#: Floor of r in K(r), relative to the cutoff radius.
R_FLOOR = 1e-4

#: Most cells per particle (beyond, the cell side grows above the cutoff radius).
CELLS_PER_PARTICLE = 8

#: Most cells along one axis.
MAX_AXIS_CELLS = 1024


def kernel(r, radius):
    """K(r) = ((R − r)₊ / (R·max(r, 1e-4·R)))²."""
    rr = dr.maximum(r, R_FLOOR * radius)
    k = dr.maximum(radius - r, 0.0) / (radius * rr)
    return k * k


def coverage(weight_sum, radius):
    """s = smoothstep(clamp(ΣK·R², 0, 1)): 1 where a particle lies within R/2."""
    t = dr.clip(weight_sum * (radius * radius), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


class ParticleGrid:
    """Current particle positions and their inverse displacements xᵢ(0) − xᵢ(t), sorted
    into a uniform grid; :meth:`displacement` evaluates Ω⁻¹(P) − P at any points."""

    def __init__(self, radius: float):
        self.radius = dr.opaque(mi.Float, radius)     # cutoff radius R (opaque)
        self.count = 0                                # particles in the grid
        self.cells = 0                                # cells in the grid
        self.max_displacement = 0.0                   # maxᵢ |dᵢ| (Python float)
        self.displacement_range = (np.zeros(3), np.zeros(3))   # per-axis min/max of dᵢ
        self.positions = self.displacements = None    # cell-ordered mi.Point3f / Vector3f
        self.starts = None                            # mi.UInt32, cells + 1 entries
        self.origin = self.inv_cell = self.dims = None

    def build(self, positions, displacements, radius: float | None = None) -> None:
        """Sort particles (mi.Point3f) and their displacements (mi.Vector3f) by cell."""
        if radius is not None:
            self.radius = dr.opaque(mi.Float, radius)
        r = float(self.radius[0])
        n = dr.width(positions)
        lo = np.array(dr.min(positions, axis=1), dtype=np.float64).ravel()
        hi = np.array(dr.max(positions, axis=1), dtype=np.float64).ravel()
        extent = np.maximum(hi - lo, 0.0)
        cap = max(64, CELLS_PER_PARTICLE * n)
        cell = max(r, float(extent.max()) / MAX_AXIS_CELLS, float(np.prod(extent)) ** (1 / 3)
                   / cap ** (1 / 3))
        dims = np.floor(extent / cell).astype(np.int64) + 1
        while float(np.prod(dims.astype(np.float64))) > cap or int(dims.max()) > MAX_AXIS_CELLS:
            cell *= 2.0 ** (1.0 / 3.0)             # a larger side still covers radius R
            dims = np.floor(extent / cell).astype(np.int64) + 1
        cells = int(np.prod(dims))

        self.origin = opaque_point(lo)
        self.inv_cell = dr.opaque(mi.Float, 1.0 / cell)
        self.dims = dr.opaque(mi.Vector3i, [int(x) for x in dims])
        index = self._linear(self._cell_of(positions))
        counts = dr.zeros(mi.UInt32, cells + 1)
        slot = dr.scatter_inc(counts, index)
        dr.eval(slot)
        self.starts = dr.prefix_sum(counts)            # exclusive: starts[cells] = n
        dest = dr.gather(mi.UInt32, self.starts, index) + slot
        self.positions = dr.zeros(mi.Point3f, n)
        self.displacements = dr.zeros(mi.Vector3f, n)
        dr.scatter(self.positions, positions, dest)
        dr.scatter(self.displacements, displacements, dest)
        norms = dr.norm(displacements)
        self.max_displacement = float(dr.max(norms)[0]) if n else 0.0
        self.displacement_range = (   # per-axis min and max of the dᵢ (numpy)
            np.array(dr.min(displacements, axis=1), dtype=np.float64).ravel(),
            np.array(dr.max(displacements, axis=1), dtype=np.float64).ravel())
        dr.eval(self.starts, self.positions, self.displacements)
        self.count, self.cells = n, cells

    # -- queries ----------------------------------------------------------------------
    def displacement(self, p, active=True):
        """Ω⁻¹(p) − p at points ``p`` (mi.Point3f, any width): see the module docstring."""
        p = mi.Point3f(p)
        radius = mi.Float(self.radius)
        c = self._cell_of(p)
        row0 = dr.zeros(mi.UInt32, dr.width(p))
        begin, end = self._row(c, row0, active)

        def cond(row, i, end, sw, sx, sy, sz):
            return row < 9

        def body(row, i, end, sw, sx, sy, sz):
            has = i < end
            xp = dr.gather(mi.Point3f, self.positions, i, has)
            d = dr.gather(mi.Vector3f, self.displacements, i, has)
            w = dr.select(has, kernel(dr.norm(p - xp), radius), 0.0)
            sw, sx, sy, sz = sw + w, dr.fma(w, d.x, sx), dr.fma(w, d.y, sy), dr.fma(w, d.z, sz)
            nxt = row + 1
            b, e = self._row(c, nxt, active)
            return (dr.select(has, row, nxt), dr.select(has, i + 1, b),
                    dr.select(has, end, e), sw, sx, sy, sz)

        zero = dr.zeros(mi.Float, dr.width(p))
        _, _, _, sw, sx, sy, sz = dr.while_loop(
            (row0, begin, end, zero, zero, zero, zero), cond, body,
            label="inverse_deformation", max_iterations=-1)  # sums: reverse AD fast path
        scale = coverage(sw, radius) / dr.select(sw > 0, sw, 1.0)
        return mi.Vector3f(sx, sy, sz) * scale

    def nearest(self, p, active=True):
        """(found, value) of the nearest particle within the cutoff radius of points
        ``p``: its stored displacement vector (used as any per-particle attribute)."""
        p = mi.Point3f(p)
        radius = mi.Float(self.radius)
        c = self._cell_of(p)
        row0 = dr.zeros(mi.UInt32, dr.width(p))
        begin, end = self._row(c, row0, active)

        def body(row, i, end, best, value):
            has = i < end
            xp = dr.gather(mi.Point3f, self.positions, i, has)
            d = dr.gather(mi.Vector3f, self.displacements, i, has)
            r2 = dr.select(has, dr.squared_norm(p - xp), dr.inf)
            closer = r2 < best
            best, value = dr.select(closer, r2, best), dr.select(closer, d, value)
            nxt = row + 1
            b, e = self._row(c, nxt, active)
            return (dr.select(has, row, nxt), dr.select(has, i + 1, b),
                    dr.select(has, end, e), best, value)

        state = (row0, begin, end, dr.full(mi.Float, dr.inf, dr.width(p)),
                 dr.zeros(mi.Vector3f, dr.width(p)))
        _, _, _, best, value = dr.while_loop(state, lambda row, *_: row < 9, body,
                                             label="nearest_particle")
        return best < radius * radius, value

    def inverse(self, p, active=True):
        """Ω⁻¹(p) (mi.Point3f)."""
        return mi.Point3f(p) + self.displacement(p, active)

    # -- helpers ----------------------------------------------------------------------
    def _cell_of(self, p):
        """Integer cell coordinates of points (unclamped, mi.Vector3i)."""
        q = (mi.Point3f(p) - self.origin) * self.inv_cell
        # clamp before the conversion: far points stay far without int overflow
        return mi.Vector3i(dr.floor(dr.clip(q, -4.0, float(MAX_AXIS_CELLS) + 4.0)))

    def _linear(self, c):
        d = self.dims
        c = dr.clip(c, 0, d - 1)
        return mi.UInt32(c.x + d.x * (c.y + d.y * c.z))

    def _row(self, c, row, active=True):
        """[begin, end) of the particles in run ``row`` (0..8) of the 27 cells around
        cell c: cells (c.x − 1 … c.x + 1, c.y + dy, c.z + dz); empty when outside."""
        d = self.dims
        r = mi.Int32(row)
        y, z = c.y + r % 3 - 1, c.z + r // 3 - 1
        x0, x1 = dr.maximum(c.x - 1, 0), dr.minimum(c.x + 1, d.x - 1)
        ok = (mi.Bool(active) & (row < 9) & (y >= 0) & (y < d.y) & (z >= 0) & (z < d.z)
              & (x0 <= x1))
        base = d.x * (y + d.y * z)
        begin = dr.gather(mi.UInt32, self.starts, mi.UInt32(base + x0), ok)
        end = dr.gather(mi.UInt32, self.starts, mi.UInt32(base + x1 + 1), ok)
        return dr.select(ok, begin, 0), dr.select(ok, end, 0)
