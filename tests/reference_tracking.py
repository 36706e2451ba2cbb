"""Reference trackers: an independent oracle for the tests (and ``bench_majorant``), not
the integrator's tracker.

:func:`track_transmittance` (delta tracking, 0/1 per ray) and :func:`ratio_transmittance`
(ratio tracking) estimate the transmittance of rays through a field medium, written
directly from the definitions (Novák et al. 2014) on a :class:`MajorantGrid`'s
``sample_distance`` or the medium's global ``density``; they share nothing with
:mod:`mi_hypertex.tracking` (the ``hypertexture_volpath`` tracker) beyond the medium's
``get_scattering_coefficients``, so agreement between the two is evidence, not a tautology.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from mi_hypertex.geometry.boundary import ray_box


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
