r"""Ω⁻¹ baked onto a regular lattice after each time change, trilinear in renders.

The kernel sum of :mod:`.inverse` visits every particle of 27 voxels per sample; a render
evaluates it at millions of points.  Baking samples that same Ω⁻¹(P) − P (through the
voxel grid) at the nodes of a lattice of pitch h over the current particles' box grown
by the cutoff radius R plus h, then interpolates trilinearly: eight gathers per sample.

* Continuous: trilinear interpolation of node values is continuous, and the outermost
  nodes lie at ≥ R from every particle, where Ω⁻¹ − id is exactly 0, so the clamped
  lookup outside the lattice (0) joins it continuously.
* Constant and zero displacements are reproduced exactly (trilinear weights sum to 1).
* Bounded by the same margin: every node value is a displacement of norm ≤ maxᵢ|dᵢ|,
  and so is any convex combination of them.
* The error against the kernel sum is the interpolation error, O(h²·|∇²δ|); δ varies at
  the scale of R, so the default pitch h = R/6 keeps it small where the motion is at
  most about R; at the frontier of a cloud moved much farther than R, the blend to
  zero is steep and the error grows (the tests measure both); lookup ``particles``
  evaluates the kernel sum itself.

Lattice origin, size and pitch are opaque variables: a rebuild never recompiles.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..numerics import opaque_point

#: Most lattice nodes (beyond, the pitch grows).
MAX_NODES = 1 << 22


class BakedInverse:
    """Node values of Ω⁻¹ − id on a lattice, and their trilinear interpolation."""

    def __init__(self, pitch: float):
        self.pitch = float(pitch)          # requested lattice pitch h (a length)
        self.nodes = 0                     # lattice nodes
        self.values = None                 # mi.Vector3f, x-major node values
        self.origin = self.inv_pitch = self.dims = None

    def bake(self, grid) -> None:
        """Sample ``grid.displacement`` (a :class:`ParticleGrid`) on the lattice."""
        r = float(grid.radius[0])
        lo = np.array(dr.min(grid.positions, axis=1), dtype=np.float64).ravel()
        hi = np.array(dr.max(grid.positions, axis=1), dtype=np.float64).ravel()
        h = max(self.pitch, float(np.prod(hi - lo + 2 * r) / MAX_NODES) ** (1 / 3))
        while True:
            lo_l = lo - r - h
            dims = np.ceil((hi + r + h - lo_l) / h).astype(np.int64) + 1
            if float(np.prod(dims.astype(np.float64))) <= MAX_NODES:   # no int overflow
                break
            h *= 2.0 ** (1.0 / 3.0)
        n = int(np.prod(dims))
        idx = dr.arange(mi.UInt32, n)
        # opaque sizes and corner: a lattice moved by a time step compiles nothing
        nx, ny = dr.opaque(mi.UInt32, int(dims[0])), dr.opaque(mi.UInt32, int(dims[1]))
        ix, rest = idx % nx, idx // nx
        iy, iz = rest % ny, rest // ny
        node = mi.Point3f(mi.Float(ix), mi.Float(iy), mi.Float(iz)) * \
            dr.opaque(mi.Float, h) + opaque_point(lo_l)
        self.values = grid.displacement(node)
        dr.eval(self.values)
        self.origin = opaque_point(lo_l)
        self.inv_pitch = dr.opaque(mi.Float, 1.0 / h)
        self.dims = dr.opaque(mi.Vector3i, [int(x) for x in dims])
        self.nodes, self.used_pitch = n, h

    def displacement(self, p, active=True):
        """Trilinear Ω⁻¹(p) − p; 0 outside the lattice."""
        q = (mi.Point3f(p) - self.origin) * self.inv_pitch
        d = self.dims
        limit = mi.Vector3f(d - 1)
        inside = mi.Bool(active) & dr.all((q >= 0.0) & (q <= limit))
        q = dr.clip(q, 0.0, limit)
        base = mi.Vector3i(dr.minimum(dr.floor(q), limit - 1.0))
        base = dr.maximum(base, 0)
        f = q - mi.Vector3f(base)
        out = mi.Vector3f(0.0)
        for corner in range(8):
            ox, oy, oz = corner & 1, (corner >> 1) & 1, (corner >> 2) & 1
            i = (base.x + ox) + d.x * ((base.y + oy) + d.y * (base.z + oz))
            w = ((f.x if ox else 1.0 - f.x) * (f.y if oy else 1.0 - f.y)
                 * (f.z if oz else 1.0 - f.z))
            out += w * dr.gather(mi.Vector3f, self.values, mi.UInt32(i), inside)
        return dr.select(inside, out, 0.0)


def default_pitch(cutoff: float) -> float:
    """h = R/6: several nodes across the kernel's support."""
    return cutoff / 6.0 if cutoff > 0 and math.isfinite(cutoff) else 1.0
