"""A field moved as a whole: boundary H, skeleton S and perturbation Φ under one
similarity transform T (rotation, uniform scale s, translation) — the paper's "moving
the projection primitive and the interacting polyhedrons" (§4.1) as one rigid motion.

    W_T(P) = W(T⁻¹P)

is exact for a similarity: closest points and ray exits commute with T, and GP, GR both
scale by s, so their ratio (and W) is unchanged; R maps to T·R.  Φ moves with the object
(it is evaluated at T⁻¹P or at the local R): animate the noise's ``offset`` for a
pattern that flows through the moving object.  A non-uniform scale or a shear would not
be a moved hypertexture (closest points do not commute with it) and is refused.

The transform lives in opaque JIT variables, so a new T (a keyframed motion) reuses the
compiled kernels.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..geometry.boundary import box_corners
from .base import FieldBase
from .pseudo_implicit import FieldSample


class TransformedField(FieldBase):
    """``field`` (anything with ``eval(p, active, spatial_grad)`` and ``bbox()``) moved
    by the 4×4 similarity ``to_world``; every other attribute is the inner field's."""

    def __init__(self, field, to_world, owner: str = "hypertexture"):
        self.inner = field
        self.owner = owner
        m = _matrix(to_world)
        similarity_scale(m, owner)
        # the traversed value: mi.traverse writes into this very object, so it is
        # created once and never replaced; set_transform derives what eval uses
        self.to_world = _opaque_transform(m, np.linalg.inv(m))
        self.set_transform(m)

    def set_transform(self, matrix) -> None:
        """Validate and upload T (a 4×4 array-like); :meth:`eval` uses it from now on."""
        m = _matrix(matrix)
        self.scale = similarity_scale(m, self.owner)
        inv = np.linalg.inv(m)
        self.matrix = m
        self._to_world = _opaque_transform(m, inv)
        self.to_local = _opaque_transform(inv, m)
        self._scale = dr.opaque(mi.Float, self.scale)

    def refresh(self) -> None:
        """Re-read the traversed :attr:`to_world` (after ``params.update()``).  When its
        matrix carries derivatives (a fit of the placement), the maps :meth:`eval` uses
        are derived from it differentiably: T⁻¹ = (Aᵀ/s², −Aᵀb/s²) for T = (A, b),
        A = s·Q with s² = tr(AᵀA)/3, which needs no matrix inverse."""
        m = self.to_world.matrix
        self.set_transform(np.array(m, dtype=np.float64))     # validates, numpy mirror
        if dr.grad_enabled(m):
            s2 = sum(m[i][j] * m[i][j] for i in range(3) for j in range(3)) / 3.0
            a_t = [[m[j][i] / s2 for j in range(3)] for i in range(3)]     # Aᵀ/s²
            b = [m[i][3] for i in range(3)]
            inv = [a_t[i] + [-(a_t[i][0] * b[0] + a_t[i][1] * b[1] + a_t[i][2] * b[2])]
                   for i in range(3)] + [[0.0, 0.0, 0.0, 1.0]]
            inv = mi.Matrix4f(*[v for row in inv for v in row])
            self._to_world = mi.AffineTransform4f(m, inv.T)
            self.to_local = mi.AffineTransform4f(inv, m.T)
            self._scale = dr.sqrt(s2)
            dr.eval(self._to_world, self.to_local, self._scale)

    def eval(self, p, active=True, spatial_grad=False, need="value") -> FieldSample:
        s = self.inner.eval(self.to_local @ mi.Point3f(p), active, spatial_grad, need)
        return FieldSample(s.w, s.gp * self._scale, s.gr * self._scale, s.sigma,
                           self._to_world @ s.r)

    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        """The world box of the inner field's box (its 8 corners moved by T)."""
        lo, hi = self.inner.bbox()
        corners = np.concatenate([box_corners(lo, hi), np.ones((8, 1))], axis=1)
        moved = corners @ self.matrix.T
        return moved[:, :3].min(axis=0), moved[:, :3].max(axis=0)

    def support_sphere(self):
        """The inner field's ball moved by T (centre mapped, radius times the scale)."""
        inner = self.inner.support_sphere()
        if inner is None:
            return None
        centre, radius = inner
        moved = self.matrix @ np.append(np.asarray(centre, np.float64), 1.0)
        return moved[:3], radius * self.scale * (1.0 + 1e-6)

    # the optional parts are the inner field's (declared on FieldBase, so they are
    # forwarded explicitly; everything else through __getattr__)
    deformation = property(lambda self: self.inner.deformation)
    skin = property(lambda self: self.inner.skin)
    members = property(lambda self: self.inner.members)

    def __getattr__(self, name):
        # skeleton, boundary, perturbation, params, phi_at, sigma_max, … (local space)
        return getattr(self.__dict__["inner"], name)


def _matrix(m) -> np.ndarray:
    m = np.asarray(m, dtype=np.float64)
    return m[..., 0] if m.ndim == 3 else m


def _opaque_transform(m, inv):
    # matrix and inverse transpose both uploaded: no inversion traced into a kernel
    return mi.AffineTransform4f(dr.opaque(mi.Matrix4f, m.tolist()),
                                dr.opaque(mi.Matrix4f, inv.T.tolist()))


def similarity_scale(m: np.ndarray, owner: str = "hypertexture") -> float:
    """s of a 4×4 similarity (A = s·Q, Q orthogonal, last row 0 0 0 1); a clear error
    for anything else."""
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"{owner}: 'to_world' must be a finite 4x4 transform")
    if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
        raise ValueError(f"{owner}: 'to_world' must be affine (last row 0 0 0 1), got "
                         f"{m[3].tolist()}")
    a = m[:3, :3]
    gram = a.T @ a
    s2 = float(np.trace(gram)) / 3.0
    if not s2 > 1e-12 or not np.allclose(gram, s2 * np.eye(3), rtol=0, atol=1e-4 * s2):
        raise ValueError(f"{owner}: 'to_world' must be a rotation, a uniform scale and a "
                         "translation (a similarity): a non-uniform scale or a shear does "
                         "not move a hypertexture rigidly; scale the boundary and "
                         "skeleton themselves instead")
    return float(np.sqrt(s2))
