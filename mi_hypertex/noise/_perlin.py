r"""Perlin gradient noise in 3D, normalised to [−1, 1], with its analytic gradient.

Definition (noise space q, cell c₀ = ⌊q⌋, local t = q − c₀ ∈ [0, 1)³):

    n(q) = Σ_{c ∈ {0,1}³}  w_c(t) · g_c·(t − c),     w_c(t) = Π_i ω(c_i, t_i),
    ω(0, t) = 1 − s(t),  ω(1, t) = s(t),  s(t) = 6t⁵ − 15t⁴ + 10t³  (quintic fade),

with g_c a unit vector drawn from the hash of the lattice point c₀ + c (uniform on the
sphere).  n = 0 on lattice points, and n is C² because s' and s'' vanish at 0 and 1.

Normalisation, proved: |n| ≤ Σ_c w_c |t − c| ≤ sqrt(Σ_c w_c |t − c|²) (Jensen; the w_c are
a partition of unity), and Σ_c w_c |t − c|² = Σ_i h(t_i) with h(t) = (1 − s)t² + s(1 − t)².
On [0, ½] the fade is convex with s(0) = 0, s(½) = ½, so s(t) ≤ t and h(t) ≤ ¼ (symmetric on
[½, 1]).  Hence |n| ≤ √3/2, attained at a cell centre, and we return (2/√3)·n ∈ [−1, 1].
Float rounding may overshoot by an ulp; the caller's final clamp catches it.

Gradient: ∇n = Σ_c [ w_c g_c + (g_c·(t − c)) ∇w_c ],  ∂_i w_c = ±s'(t_i) Π_{j≠i} ω(c_j, t_j).

Lipschitz constant, proved: the first sum has norm ≤ Σ_c w_c = 1.  For the second, along
axis i the corners pair up (c_i = 0, 1) with the same weight W of the other two axes:
Σ_c |t − c| |∂_i w_c| = s'(t_i) Σ W (|t − c⁰| + |t − c¹|) ≤ s'(t_i)(√(t_i² + ½) + √((1 − t_i)² + ½))
=: B(t_i), again by Jensen, since Σ W (distance² in the other axes) = h(t_j) + h(t_k) ≤ ½.
With t = ½ + x: s' = (15/8)(1 − 4x²)², and the bracket is ≤ √3 + √2·x² (its second
derivative is ≤ 2√2), so B ≤ (15/8)√3·(1 − 4y)(1 + 0.82y) ≤ 15√3/8 for y = x² ∈ [0, ¼].
By Cauchy–Schwarz over the axes the second sum is ≤ √3 · 15√3/8 = 45/8, so

    |∇n| ≤ 1 + 45/8 = 53/8,     |∇((2/√3) n)| ≤ 53/(4√3) ≈ 7.65   (per noise-space unit).
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from ._lattice import lattice_hashes, split_cell, unit_vector

#: Maps the proven range |n| ≤ √3/2 onto [−1, 1].
PERLIN_SCALE = 2.0 / math.sqrt(3.0)

#: Proven bound of |∇| of the normalised noise, per unit of noise space (see module doc).
PERLIN_LIPSCHITZ = 53.0 / (4.0 * math.sqrt(3.0))


def perlin(q, key, with_grad: bool):
    """Normalised Perlin noise at noise-space points ``q`` (mi.Vector3f).

    Returns ``(value, gradient)``, the gradient (dvalue/dq, mi.Vector3f) only when
    ``with_grad``, else ``None``: the untraced branch costs nothing in the kernel.
    """
    cell, t = split_cell(q)
    fade = [_fade(t[i]) for i in range(3)]
    if not with_grad:
        return PERLIN_SCALE * _value(cell, t, fade, key), None
    dfade = [_fade_derivative(t[i]) for i in range(3)]

    value = mi.Float(0.0)
    grad = mi.Vector3f(0.0) if with_grad else None
    for corner, h in lattice_hashes(cell, (0, 1), key).items():
        g = unit_vector(h)
        along = dr.dot(g, t - mi.Vector3f(*corner))
        w = [fade[i] if corner[i] else 1.0 - fade[i] for i in range(3)]
        weight = w[0] * w[1] * w[2]
        value += weight * along
        if with_grad:
            dw = [dfade[i] if corner[i] else -dfade[i] for i in range(3)]
            grad += weight * g + along * mi.Vector3f(dw[0] * w[1] * w[2],
                                                     w[0] * dw[1] * w[2],
                                                     w[0] * w[1] * dw[2])
    return PERLIN_SCALE * value, (PERLIN_SCALE * grad if with_grad else None)


def _value(cell, t, fade, key):
    """n(q) alone: the eight corners' g_c·(t − c) blended by three nested linear
    interpolations in the fades (x, then y, then z): the same sum Σ w_c g_c·(t − c) up
    to float rounding, in 7 interpolations instead of 8 weight products."""
    shifted = [t, t - 1.0]                  # t − c per axis, c ∈ {0, 1}
    along = {}
    for corner, h in lattice_hashes(cell, (0, 1), key).items():
        g = unit_vector(h)
        d = [shifted[corner[i]][i] for i in range(3)]
        along[corner] = dr.fma(g.x, d[0], dr.fma(g.y, d[1], g.z * d[2]))

    def lerp(a, b, s):
        return dr.fma(s, b - a, a)
    x = {(dy, dz): lerp(along[0, dy, dz], along[1, dy, dz], fade[0])
         for dy in (0, 1) for dz in (0, 1)}
    y = {dz: lerp(x[0, dz], x[1, dz], fade[1]) for dz in (0, 1)}
    return lerp(y[0], y[1], fade[2])


def _fade(t):
    """s(t) = 6t⁵ − 15t⁴ + 10t³ (Horner)."""
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def _fade_derivative(t):
    """s'(t) = 30 t² (1 − t)²."""
    u = t * (1.0 - t)
    return 30.0 * u * u
