r"""Fractal sums of a normalised basis noise n (|n| ≤ 1, Lipschitz constant L_n).

With G = Σ_{o<N} gainᵒ, λ = lacunarity, q_o = clamp(R_o(λᵒ·q) + s_o, ±2²²) and
n_o = n(q_o) hashed with the octave's own key.  R_o is a fixed rotation and s_o a fixed
shift (R_0 = I, s_0 = 0): without them the octaves' lattices line up, all Perlin octaves
vanish together on the integer points and Worley sums show the axes of the grid.
Rotations are isometries, so they change no bound below.

    none                 Φ = n_0                                    (one octave)
    fbm                  Φ = Σ gainᵒ n_o / G                        ∈ [−1, 1]
    turbulence           t = Σ gainᵒ |n_o| / G ∈ [0, 1],  Φ = 2t − 1
    squared_turbulence   Φ = 2t² − 1                                 (t as above)

Gradients by the chain rule: ∇n_o = λᵒ R_oᵀ (∇n)(q_o); ∇|n_o| = sign(n_o) ∇n_o;
∇(2t − 1) = 2∇t; ∇(2t² − 1) = 4t∇t.

Lipschitz constants (triangle inequality over the octaves, |t| ≤ 1):

    |∇Φ| ≤ M · L_n · Σ_o gainᵒ λᵒ / G,    M = 1 (none, fbm), 2 (turbulence), 4 (squared).

The coordinate clamp at ±2²² (float32 has no fractional bits left there) keeps the
integer cell index from overflowing; it is 1-Lipschitz, so the bound still holds.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from ..numerics import safe_div
from ._lattice import COORD_LIMIT, octave_key

#: Accepted values of ``fractal``.
FRACTALS = ("none", "fbm", "turbulence", "squared_turbulence")

#: Factor M of the Lipschitz bound contributed by each mapping (see module doc).
FRACTAL_LIPSCHITZ_FACTOR = {"none": 1.0, "fbm": 1.0, "turbulence": 2.0,
                            "squared_turbulence": 4.0}

# Per-octave frames: fixed, distinct, traced as constants (so they never recompile).
_GOLDEN = 0.6180339887498949
_SHIFT = (0.1234567, 0.5772157, 0.3183099)


def octave_count(fractal: str, octaves: int) -> int:
    """Number of octaves actually summed (``none`` ignores ``octaves``)."""
    return 1 if fractal == "none" else octaves


def fractal_sum(basis, q, seed, fractal: str, octaves: int, lacunarity, gain,
                with_grad: bool):
    """Φ (and dΦ/dq when ``with_grad``) of the fractal ``fractal`` over ``basis``.

    ``basis(q, key, with_grad) -> (value, grad | None)`` is a normalised noise;
    ``lacunarity`` and ``gain`` are (opaque) mi.Float; ``seed`` an mi.UInt32.
    The octave loop is unrolled in Python: ``octaves`` is a discrete choice.
    """
    absolute = fractal in ("turbulence", "squared_turbulence")
    total = mi.Float(0.0)
    grad = mi.Vector3f(0.0) if with_grad else None
    weight_sum = mi.Float(0.0)
    weight, scale = mi.Float(1.0), mi.Float(1.0)
    count = octave_count(fractal, octaves)
    for o in range(count):
        rotation, shift = _octave_frame(o)
        q_o = q if o == 0 else _rotate(rotation, q * scale) + mi.Vector3f(*shift)
        inside = dr.all(dr.abs(q_o) < COORD_LIMIT)
        q_o = dr.clip(q_o, -COORD_LIMIT, COORD_LIMIT)
        n, dn = basis(q_o, octave_key(seed, o), with_grad)
        if absolute:
            sign = dr.select(n < 0.0, -1.0, 1.0)
            n = dr.abs(n)
        total += weight * n
        weight_sum += weight
        if with_grad:
            if absolute:
                dn = dn * sign
            if o > 0:
                dn = _rotate(rotation, dn, transpose=True)
            grad += dr.select(inside, (weight * scale) * dn, 0.0)
        if o + 1 < count:
            weight, scale = weight * gain, scale * lacunarity

    # The weights are validated positive, but stay NaN-free for any value put in params.
    t = safe_div(total, weight_sum)
    if with_grad:
        grad = safe_div(grad, weight_sum)
    if fractal == "turbulence":
        return 2.0 * t - 1.0, (2.0 * grad if with_grad else None)
    if fractal == "squared_turbulence":
        return 2.0 * t * t - 1.0, (4.0 * t * grad if with_grad else None)
    return t, grad


def lipschitz_factor(fractal: str, octaves: int, lacunarity: float, gain: float) -> float:
    """M · Σ_o |gain|ᵒ |λ|ᵒ / Σ_o gainᵒ: multiply by L_n and the frequency for |∇Φ|."""
    n = octave_count(fractal, octaves)
    weights = [abs(gain) ** o for o in range(n)]
    num = sum(w * abs(lacunarity) ** o for o, w in enumerate(weights))
    den = abs(sum(gain ** o for o in range(n)))
    return FRACTAL_LIPSCHITZ_FACTOR[fractal] * num / max(den, 1e-12)


def _octave_frame(o: int):
    """Rotation (3×3 nested tuples) and shift of octave ``o``: identity and 0 for o = 0,
    else a rotation by ≈ 0.6–2.6 rad about a golden-ratio-spiral axis (Rodrigues)."""
    if o == 0:
        return ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), (0.0, 0.0, 0.0)
    z = 1.0 - 2.0 * ((o * _GOLDEN + 0.25) % 1.0)
    phi = 2.0 * math.pi * ((o * _GOLDEN * _GOLDEN) % 1.0)
    r = math.sqrt(max(0.0, 1.0 - z * z))
    a = (r * math.cos(phi), r * math.sin(phi), z)
    theta = 0.6 + 2.0 * ((o * _GOLDEN + 0.5) % 1.0)
    c, s = math.cos(theta), math.sin(theta)
    k = ((0.0, -a[2], a[1]), (a[2], 0.0, -a[0]), (-a[1], a[0], 0.0))
    rotation = tuple(tuple((1.0 if i == j else 0.0) * c + s * k[i][j] + (1.0 - c) * a[i] * a[j]
                           for j in range(3)) for i in range(3))
    # Shifts below one cell: enough to misalign the lattices, too small to cost float bits.
    shift = tuple((o * _GOLDEN + s_) % 1.0 for s_ in _SHIFT)
    return rotation, shift


def _rotate(rotation, v, transpose: bool = False):
    """R·v (or Rᵀ·v) for a constant 3×3 matrix and an mi.Vector3f."""
    m = rotation if not transpose else tuple(zip(*rotation))
    return mi.Vector3f(*[m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2] for i in range(3)])
