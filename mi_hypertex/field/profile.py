"""From W to optical properties: density profiles and colour ramps (paper §2.1, "it is
possible to assign to W(P) a density variation, from 1 on S down to 0 on H").

Every profile maps W ≤ 0 to 0 and never exceeds 1, so ``density`` is a true majorant.
"""

from __future__ import annotations

import drjit as dr

PROFILES = ("hard", "linear", "power")


def density_profile(kind: str, w, exponent=None):
    """profile(W) ∈ [0, 1].

    * ``hard``: 1 where W > 0 (a dense solid);
    * ``linear``: clamp(W, 0, 1), the paper's fuzzy variation;
    * ``power``: clamp(W, 0, 1)^exponent, sharper (exponent > 1) or softer (< 1) edges.
    """
    if kind == "hard":
        return dr.select(w > 0, 1.0, 0.0)
    t = dr.clip(w, 0.0, 1.0)
    if kind == "linear":
        return t
    if kind == "power":
        # exp(e·log t) with t kept away from 0, so the derivative stays finite at W = 0.
        positive = t > 1e-7
        return dr.select(positive, dr.exp(exponent * dr.log(dr.select(positive, t, 1.0))), 0.0)
    raise ValueError(f"unknown profile '{kind}'")


def ramp(w, at_boundary, at_skeleton):
    """Colour along W: ``at_boundary`` where W ≤ 0, ``at_skeleton`` where W ≥ 1."""
    return dr.lerp(at_boundary, at_skeleton, dr.clip(w, 0.0, 1.0))
