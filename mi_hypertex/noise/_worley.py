r"""Worley (cellular) noise in 3D: F1 and F2 − F1, normalised to [−1, 1], with gradients.

Each unit cell k ∈ Z³ holds one feature point x_k = k + ¼ + ½·u_k, u_k ∈ (0, 1)³ from the
hash of k: the points are jittered inside the middle half of their cells (|x_k − centre|
≤ c = ¼ per axis).  F1(q), F2(q) are the distances from q to the nearest and second
nearest feature point, found among the 3×3×3 cells around ⌊q⌋.

Why c = ¼: it is the largest jitter for which that 27-cell search is *exact* for F1 and F2,
so the noise is continuous and its Lipschitz bound holds (fully jittered points make the
search miss points now and then, and the noise jump).  Proof: by symmetry let the local
coordinate f = q − ⌊q⌋ lie in [½, 1)³, a_i = f_i − ½ ∈ [0, ½), m = argmax a_i.  The points of
the own cell and of the neighbour along +m are both within √U of q,
U = (1 − a_m + c)² + Σ_{j≠m} (a_j + c)², so F2 ≤ √U.  A point of a cell outside the block
(|k_i| ≥ 2 on some axis i) is at least √L_i away, L_i = (2 − c − a_i)² + Σ_{j≠i} max(0, a_j − c)².
Using (a + c)² − max(0, a − c)² ≤ 4c·max(a, c), with c = ¼: for i = m,
L_m − U ≥ ½(3 − 2a_m) − 2·max(a_m, ¼) ≥ 0; for i ≠ m (worst case a_i = a_m = a),
L_i − U ≥ 3/2 − 3a ≥ 0 when a ≥ ¼ and 3 − 4a − (5/4 − a)² − ¼ > 0 when a < ¼.  Equality
holds only at a cell corner, which is why no larger jitter works.

Range: U ≤ (5/4 − a_m)² + 2(a_m + ¼)² ≤ 27/16 (convex in a_m, equal at both ends), so
0 ≤ F1 ≤ F2 ≤ 3√3/4 ≈ 1.30 and 0 ≤ F2 − F1 ≤ 3√3/4.

Normalisation: Φ_F1 = clamp(2·F1 − 1, −1, 1) and Φ_F2−F1 = clamp(2·(F2 − F1) − 1, −1, 1),
both in cell units (the clamp acts only where F > 1, near cell corners; the gradient is 0
there).  F1 and F2 are 1-Lipschitz (a k-th smallest distance is), so the normalised
noises are 2-Lipschitz (F1) and 4-Lipschitz (F2 − F1) per unit of noise space.

Gradients: ∇F = (q − x)/|q − x| for the feature point x that attains it (0 on x itself).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..numerics import safe_norm, safe_normalize
from ._lattice import cube_point, lattice_hashes, split_cell

#: Half-width of the feature points' jitter box, per axis (see module doc: ¼ is maximal).
WORLEY_JITTER = 0.25

#: Proven bounds of |∇| of the normalised noise per unit of noise space, by feature.
WORLEY_LIPSCHITZ = {"f1": 2.0, "f2_minus_f1": 4.0}

#: Accepted values of ``worley_feature``.
WORLEY_FEATURES = tuple(WORLEY_LIPSCHITZ)

# Larger than any squared distance in the 27-cell block (at most 3·(2 − c)²).
_FAR = 1e4


def worley(q, key, with_grad: bool, feature: str = "f1"):
    """Normalised Worley noise at noise-space points ``q`` (mi.Vector3f).

    Returns ``(value, gradient)``; the gradient (dvalue/dq) only when ``with_grad``.
    """
    cell, t = split_cell(q)
    want_f2 = feature == "f2_minus_f1"

    # Offsets from the feature points to q; the selects keep AD flowing into t.
    d1, v1 = mi.Float(_FAR), mi.Vector3f(0.0)
    d2, v2 = (mi.Float(_FAR), mi.Vector3f(0.0)) if want_f2 else (None, None)
    for offset, h in lattice_hashes(cell, (-1, 0, 1), key).items():
        centre = mi.Vector3f(offset[0] + 0.5, offset[1] + 0.5, offset[2] + 0.5)
        v = t - (centre + (2.0 * WORLEY_JITTER) * (cube_point(h) - 0.5))
        d = dr.squared_norm(v)
        nearest = d < d1
        if want_f2:
            second = ~nearest & (d < d2)
            d2 = dr.select(nearest, d1, dr.select(second, d, d2))
            v2 = dr.select(nearest, v1, dr.select(second, v, v2))
        d1 = dr.select(nearest, d, d1)
        v1 = dr.select(nearest, v, v1)

    f1 = safe_norm(v1)
    if want_f2:
        f2 = safe_norm(v2)
        raw = 2.0 * (f2 - f1) - 1.0
    else:
        raw = 2.0 * f1 - 1.0
    value = dr.clip(raw, -1.0, 1.0)
    if not with_grad:
        return value, None

    zero = mi.Vector3f(0.0)
    grad = safe_normalize(v1, zero)
    if want_f2:
        grad = safe_normalize(v2, zero) - grad
    grad = dr.select((raw > -1.0) & (raw < 1.0), 2.0 * grad, zero)
    return value, grad
