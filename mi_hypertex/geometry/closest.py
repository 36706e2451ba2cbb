"""Closest-point projections onto points, segments and triangles (paper §2.1), in Dr.Jit.

All functions are branch-free over the lanes of ``p`` and take their types from the
arrays passed in, so they run on every backend and under AD.
"""

from __future__ import annotations

import drjit as dr

from ..numerics import safe_div


def closest_on_segment(p, a, b):
    """The point of segment [a, b] closest to p (the perpendicular foot, clamped)."""
    ab = b - a
    t = dr.clip(safe_div(dr.dot(p - a, ab), dr.squared_norm(ab)), 0.0, 1.0)
    return dr.fma(ab, t, a)


def closest_on_triangle(p, a, b, c):
    """The point of triangle (a, b, c) closest to p.

    Voronoi-region classification of the point against the triangle's vertices, edges
    and face; evaluated for all regions at once and resolved by priority with selects
    (vertex regions beat edge regions beat the face), so no lane diverges.
    """
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = dr.dot(ab, ap), dr.dot(ac, ap)
    d3, d4 = dr.dot(ab, bp), dr.dot(ac, bp)
    d5, d6 = dr.dot(ab, cp), dr.dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    # Face region: barycentric coordinates of the perpendicular foot.
    inv = safe_div(1.0, va + vb + vc)
    result = a + ab * (vb * inv) + ac * (vc * inv)
    # Edge regions, lowest priority first.
    e_bc, f_bc = d4 - d3, d5 - d6
    result = dr.select((va <= 0) & (e_bc >= 0) & (f_bc >= 0),
                       b + (c - b) * safe_div(e_bc, e_bc + f_bc), result)
    result = dr.select((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * safe_div(d2, d2 - d6), result)
    result = dr.select((d6 >= 0) & (d5 <= d6), c, result)
    result = dr.select((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * safe_div(d1, d1 - d3), result)
    # Vertex regions win.
    result = dr.select((d3 >= 0) & (d4 <= d3), b, result)
    result = dr.select((d1 <= 0) & (d2 <= 0), a, result)
    return result
