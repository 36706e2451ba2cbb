"""Empirical check of a majorant grid against the medium it bounds: σt sampled densely
(used by the medium's debug mode, ``MI_HYPERTEX_CHECK_MAJORANT``, by the tests and the
benchmarks).  The reference trackers the tests compare against live in
``tests/reference_tracking.py``."""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

@dataclass
class MajorantCheck:
    """Result of :func:`verify_majorant`."""

    max_ratio: float          # max σt/μ̄ over the samples (inf where μ̄ = 0 < σt); ≤ 1 is valid
    worst_point: np.ndarray   # world point of that maximum
    violations: int           # samples with σt > μ̄
    violating_cells: list     # (ix, iy, iz) of up to 10 cells holding violations
    samples: int              # points sampled
    mean_sigma_t: float       # mean σt over the samples inside the grid's box
    mean_majorant: float      # mean μ̄ over the same samples

    @property
    def valid(self) -> bool:
        return self.violations == 0

    @property
    def tightness(self) -> float:
        """mean σt / mean μ̄: the expected fraction of real collisions in delta tracking
        through a uniformly filled box (1 = no null collisions)."""
        return self.mean_sigma_t / self.mean_majorant if self.mean_majorant > 0 else 0.0


def verify_majorant(medium, grid, n: int = 8, seed: int = 0, shell: float = 0.05) -> MajorantCheck:
    """Sample σt of ``medium`` (its own ``get_scattering_coefficients``, what renders see)
    at ``n`` uniform random points in every cell of ``grid``, plus as many points again in
    a shell of relative width ``shell`` around the grid's box (where μ̄ = 0, so σt must be
    0), and compare with :meth:`MajorantGrid.lookup`."""
    nx, ny, nz = grid.resolution
    cells = nx * ny * nz
    lo, hi = grid.bbox_arrays
    size = (hi - lo) / np.array(grid.resolution)
    with dr.suspend_grad():
        count = cells * n
        rng = mi.PCG32(count, dr.opaque(mi.UInt64, seed))
        i = dr.arange(mi.UInt32, count) // n
        idx = mi.Vector3f(mi.Float(i % nx), mi.Float((i // nx) % ny), mi.Float(i // (nx * ny)))
        u = mi.Vector3f(rng.next_float32(), rng.next_float32(), rng.next_float32())
        inner = dr.fma(idx + u, _vec(size), _vec(lo))
        # the shell: points in the grown box, rejected to lie outside the grid's box
        grow = shell * (hi - lo) + 1e-6
        v = mi.Vector3f(rng.next_float32(), rng.next_float32(), rng.next_float32())
        outer = dr.fma(v, _vec(hi - lo + 2 * grow), _vec(lo - grow))
        p = mi.Point3f(dr.concat([inner.x, outer.x]), dr.concat([inner.y, outer.y]),
                       dr.concat([inner.z, outer.z]))
        mei = dr.zeros(mi.MediumInteraction3f, dr.width(p))
        mei.p = p
        sigma_t = medium.get_scattering_coefficients(mei, True)[2][0]
        mu = grid.lookup(p)
        dr.eval(sigma_t, mu)
    s = np.array(sigma_t, dtype=np.float64)
    m = np.array(mu, dtype=np.float64)
    pts = np.array(p, dtype=np.float64).T if np.array(p).shape[0] == 3 else np.array(p)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(m > 0, s / m, np.where(s > 0, np.inf, 0.0))
    worst = int(np.argmax(ratio))
    bad = np.nonzero(s > m)[0]
    bad_cells = []
    for j in bad[:1000]:
        c = tuple(int(x) for x in np.clip(np.floor((pts[j] - lo) / size), 0,
                                          np.array(grid.resolution) - 1))
        if c not in bad_cells:
            bad_cells.append(c)
        if len(bad_cells) == 10:
            break
    return MajorantCheck(float(ratio[worst]), pts[worst], int(len(bad)), bad_cells,
                         int(len(s)), float(s[:count].mean()), float(m[:count].mean()))


def _vec(a):
    return mi.Vector3f(*(float(x) for x in a))
