r"""Proved constants of W for a round sphere boundary around one skeleton point, and the
Lipschitz bound of W they give (the safe step of the reference ray-marcher,
``hypertexture_raymarch``; the majorant grid's sphere-and-point bounds,
:mod:`.majorant._bounds`, use the same constants).

A sphere H (centre C, radius ρ) and a single point skeleton G strictly inside,
e = |C − G| < ρ.  With d = GP, u = (P − G)/d and s = u·(C − G), R is the exit of the ray
from G along u and

    GR = g(u) = s + √(s² + ρ² − e²) ∈ [ρ − e, ρ + e],
    |∇_S g| ≤ T = (ρ + e)·e/√(ρ² − e²),   |∂R/∂u| ≤ K = √(T² + (ρ + e)²)

on the unit sphere of directions (R = G + g(u)·u with u ⊥ ∂u).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry.boundary import box_corners, round_sphere

__all__ = ["SpherePoint", "sphere_constants", "NoLipschitzBound", "lipschitz_bound"]


@dataclass(frozen=True)
class SpherePoint:
    """The constants above for one sphere (``centre``, ``rho``) and point ``g``."""

    centre: np.ndarray        # C
    rho: float                # ρ
    g: np.ndarray             # G
    e: float                  # |C − G| < ρ
    t: float                  # T, the bound of |∇_S g|
    k: float                  # K, the bound of |∂R/∂u|

    @property
    def g_min(self) -> float:
        return self.rho - self.e

    @property
    def g_max(self) -> float:
        return self.rho + self.e

    @property
    def rho2_e2(self) -> float:
        return self.rho * self.rho - self.e * self.e


def sphere_constants(centre, rho: float, g) -> SpherePoint:
    """:class:`SpherePoint` of the sphere (``centre``, ``rho``) and the point ``g``."""
    centre, g = np.asarray(centre, np.float64), np.asarray(g, np.float64)
    e = float(np.linalg.norm(centre - g))
    t = (rho + e) * e / math.sqrt(max(rho * rho - e * e, 1e-30))
    return SpherePoint(centre, float(rho), g, e, t, math.hypot(t, rho + e))


class NoLipschitzBound(ValueError):
    """The field is not one :func:`lipschitz_bound` has a proof for."""


def lipschitz_bound(field, noise=None, what: str = "a Lipschitz bound of W") -> float:
    r"""A proved upper bound L of |∇W| over the field's bounds, for a sphere boundary H
    and a single point skeleton G strictly inside (constants in the module docstring).
    ``noise``: the :class:`~mi_hypertex.noise.SolidNoise` of the perturbation (None
    without one).  With σ ≥ 1 and W = 1 − d/(σ g):

        |∇W| ≤ |∇d|/(σg) + d|∇g|/(σg²) + d|∇σ|/(σ²g)
             ≤ 1/g_min + T/g_min² + (α/2)·L_Φ·K'/g_min

    - |∇d| = 1; g depends on u only, so d|∇g| = |∇_S g| ≤ T.
    - Φ at P: |∇σ| ≤ (α/2)L_Φ and d ≤ d_max (farthest box corner from G): K' = d_max.
    - Φ at R: |∂u/∂P| = 1/d, so d|∇σ| ≤ (α/2)L_Φ·K: K' = K.

    L_Φ is the noise's own :meth:`SolidNoise.lipschitz_bound` (the clamp to [−1, 1]
    does not increase it).  Other fields raise :class:`NoLipschitzBound`, whose message
    starts with ``what`` (the caller's name for the feature that needs the bound).
    """
    if field.to_local is not None:
        raise NoLipschitzBound(f"{what} is not available for a medium with 'to_world' (the "
                               "bound is proved in the field's own frame)")
    if field.members is not None:
        raise NoLipschitzBound(f"{what} is not available for a blend ('hypertexture_blend'): "
                               "a Lipschitz bound of W is proved only for one sphere around "
                               "one point")
    if field.deformation is not None:
        raise NoLipschitzBound(f"{what} is not available with a 'deformation' (no Lipschitz "
                               "bound of Ω⁻¹ is proved)")
    shape = field.boundary.shape
    if shape.class_name() != "Sphere":
        raise NoLipschitzBound(f"{what} needs a 'sphere' boundary (a Lipschitz bound of W is "
                               f"proved only there), got {field.boundary.describe()}")
    sphere = round_sphere(shape)
    if sphere is None:
        raise NoLipschitzBound(f"{what} needs a round sphere boundary, not an ellipsoid (its "
                               "to_world must be a rotation, uniform scale and translation)")
    skel = field.skeleton
    if len(skel.points) != 1 or skel.count != 1:
        raise NoLipschitzBound(f"{what} needs a skeleton of exactly one point (a Lipschitz "
                               f"bound of W is proved only there), got {skel!r}")
    sp = sphere_constants(*sphere, skel.points[0])
    bound = 1.0 / sp.g_min + sp.t / sp.g_min ** 2
    if field.perturbation is not None:
        if noise is None:
            raise NoLipschitzBound(f"{what} needs the perturbation to be a 'noise' texture "
                                   "(its gradient bound is known)")
        alpha = float(field.params["alpha"][0])
        if field.phi_at == "point":
            lo, hi = field.bbox()
            k = float(np.max(np.linalg.norm(box_corners(lo, hi) - sp.g, axis=1)))
        else:
            k = sp.k
        bound += 0.5 * alpha * float(noise.lipschitz_bound()) * k / sp.g_min
    return float(bound)
