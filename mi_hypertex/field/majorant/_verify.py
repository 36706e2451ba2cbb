"""Empirical check of a majorant grid against the medium it bounds: σt sampled densely."""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ...geometry.boundary import ray_box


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


@dr.syntax
def track_transmittance(medium, grid, o, d, maxt, sampler, active=True):
    """Delta tracking along rays (o, d) over [0, maxt] through ``medium``: per ray 1 if
    it passed without a real collision, else 0 (an unbiased transmittance estimate),
    and the number of tentative collisions (σt evaluations).  The majorant is ``grid``
    (a :class:`MajorantGrid`, its DDA nested in this loop), or with ``grid=None`` the
    medium's global ``density`` inside its bounds.  A reference estimator for tests and
    benchmarks, in the form an integrator's medium loop takes."""
    o, d, t, t_end, density, tracking = _segment(medium, o, d, maxt, active)
    alive = mi.Bool(True)
    count = mi.UInt32(0)
    while tracking:
        t_new, mu, collided, sigma_t = _tentative(medium, grid, density, o, d, t, t_end,
                                                  sampler, tracking)
        real = collided & (sampler.next_1d(tracking) * mu < sigma_t)
        count += dr.select(collided, 1, 0)
        alive &= ~real
        tracking &= collided & ~real
        t = dr.select(collided, t_new, t)
    return dr.select(alive, 1.0, 0.0), count



@dr.syntax
def ratio_transmittance(medium, grid, o, d, maxt, sampler, active=True):
    """Ratio tracking along rays (o, d) over [0, maxt]: per ray the product of
    (1 − σt/μ̄) over the tentative collisions (an unbiased transmittance estimate with
    less variance than delta tracking's 0/1, as for shadow rays), and their count.
    ``grid`` as in :func:`track_transmittance`."""
    o, d, t, t_end, density, tracking = _segment(medium, o, d, maxt, active)
    weight = mi.Float(1.0)
    count = mi.UInt32(0)
    while tracking:
        t_new, mu, collided, sigma_t = _tentative(medium, grid, density, o, d, t, t_end,
                                                  sampler, tracking)
        ratio = dr.clip(1.0 - sigma_t * dr.rcp(dr.select(mu > 0, mu, 1.0)), 0.0, 1.0)
        weight = dr.select(collided, weight * ratio, weight)
        count += dr.select(collided, 1, 0)
        tracking &= collided & (weight > 0)
        t = dr.select(collided, t_new, t)
    return weight, count


def _free_flight(grid, density, o, d, t, t_end, tau, active):
    if grid is None:                      # the global majorant: one exponential step
        t_new = t + tau / (density * dr.norm(d))
        return t_new, mi.Float(density), t_new < t_end
    return grid.sample_distance(o, d, t, t_end, tau, active)


def _segment(medium, o, d, maxt, active):
    """The part of rays (o, d) over [0, maxt] inside the medium's bounds, for the
    reference trackers: (o, d, t, t_end, density, lanes to track)."""
    o, d = mi.Point3f(o), mi.Vector3f(d)
    lo, hi = (dr.opaque(mi.Point3f, [float(x) for x in a]) for a in medium.bbox_arrays)
    in_box, t_lo, t_hi = ray_box(o, d, lo, hi)
    t = dr.maximum(t_lo, 0.0)
    t_end = dr.minimum(t_hi, mi.Float(maxt))
    return o, d, t, t_end, mi.Float(medium.density), mi.Bool(active) & in_box & (t < t_end)


def _tentative(medium, grid, density, o, d, t, t_end, sampler, tracking):
    """The next tentative collision after t: (t, μ̄ there, collided, σt there)."""
    tau = -dr.log(1.0 - sampler.next_1d(tracking))
    t_new, mu, collided = _free_flight(grid, density, o, d, t, t_end, tau, tracking)
    collided &= tracking
    mei = dr.zeros(mi.MediumInteraction3f)
    mei.p = dr.fma(d, t_new, o)
    sigma_t = medium.get_scattering_coefficients(mei, collided)[2][0]
    return t_new, mu, collided, sigma_t
