"""Keyframe values: interpolation between keys (scalars, vectors, 4×4 transforms) and
the transform helpers (polar decomposition, quaternions, slerp).  See
:mod:`mi_hypertex.anim.timeline` for the modes and the file format."""

from __future__ import annotations

import drjit as dr
import numpy as np

INTERPOLATIONS = ("linear", "smooth", "catmull_rom", "step")


class TimelineError(ValueError):
    """A timeline that cannot be built or bound (bad key, value or parameter name)."""


# ----------------------------------------------------------------------- interpolation
def check_interpolation(mode, owner):
    if mode not in INTERPOLATIONS:
        raise TimelineError(f"{owner}: interpolation must be one of "
                            f"{', '.join(INTERPOLATIONS)}, got {mode!r}")


def interpolate(frames: np.ndarray, values: list, t: float, mode: str) -> np.ndarray:
    """Value at ``t`` of the keys ``(frames[i], values[i])``."""
    n = len(frames)
    if n == 1 or t <= frames[0]:
        return np.array(values[0], copy=True)
    if t >= frames[-1]:
        return np.array(values[-1], copy=True)
    i = int(np.searchsorted(frames, t, side="right")) - 1     # frames[i] <= t < frames[i+1]
    u = (t - frames[i]) / (frames[i + 1] - frames[i])
    if mode == "step":
        return np.array(values[i], copy=True)
    a, b = values[i], values[i + 1]
    if a.shape == (4, 4):
        return _interpolate_transform(frames, values, i, u, mode)
    if mode == "catmull_rom":
        return _catmull_rom(frames, values, i, u)
    w = u if mode == "linear" else u * u * (3.0 - 2.0 * u)
    return (1.0 - w) * a + w * b


def _catmull_rom(frames, values, i, u):
    """Cubic Hermite on [frames[i], frames[i+1]] with Catmull–Rom tangents (finite
    differences over the neighbouring keys, one-sided at the ends), for uneven spacing."""
    n = len(frames)
    f0, f1 = frames[i], frames[i + 1]
    p0, p1 = values[i], values[i + 1]

    def slope(j):
        lo, hi = max(j - 1, 0), min(j + 1, n - 1)
        return (values[hi] - values[lo]) / (frames[hi] - frames[lo])
    h = f1 - f0
    m0, m1 = slope(i) * h, slope(i + 1) * h
    u2, u3 = u * u, u * u * u
    return ((2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * m0
            + (-2 * u3 + 3 * u2) * p1 + (u3 - u2) * m1)


def _interpolate_transform(frames, values, i, u, mode):
    parts = [decompose(v) for v in values]
    trs = [np.concatenate([t, s.ravel()]) for t, _, s in parts]
    if mode == "catmull_rom":
        ts = _catmull_rom(frames, trs, i, u)
        w = u
    else:
        w = u if mode == "linear" else u * u * (3.0 - 2.0 * u)
        ts = (1.0 - w) * trs[i] + w * trs[i + 1]
    q = slerp(parts[i][1], parts[i + 1][1], w)
    return compose(ts[:3], q, ts[3:].reshape(3, 3))


# ----------------------------------------------------------------------- transforms
def decompose(m: np.ndarray):
    """Affine 4×4 → (translation, unit quaternion (w, x, y, z), 3×3 symmetric stretch)
    with M[:3, :3] = R·S (polar decomposition by SVD; a reflection stays in S).

    Not ``dr.transform_decompose``: its iterative polar decomposition puts a reflection
    into R's sign and all of S (S = −P), so mirrored keys would interpolate differently;
    the quaternion conversions and the slerp are Dr.Jit's."""
    a = np.asarray(m, float)[:3, :3]
    u, s, vt = np.linalg.svd(a)
    r = u @ vt
    if np.linalg.det(r) < 0:          # keep R a rotation; the reflection goes into S
        u[:, -1] *= -1
        s[-1] *= -1
        r = u @ vt
    stretch = vt.T @ np.diag(s) @ vt
    return np.asarray(m, float)[:3, 3].copy(), _matrix_to_quat(r), stretch


def compose(t, q, stretch) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = _quat_to_matrix(q) @ np.asarray(stretch, float)
    m[:3, 3] = t
    return m


def slerp(q0, q1, w):
    """Spherical interpolation of unit quaternions (w, x, y, z) along the shorter arc
    (``dr.slerp``), renormalised."""
    q = _wxyz(dr.slerp(_quat(q0), _quat(q1), float(w)))
    return q / np.linalg.norm(q)


def _matrix_to_quat(r):
    """Rotation matrix → unit quaternion (w, x, y, z) (``dr.matrix_to_quat``, which
    keeps 180° turns' axes: it divides by the largest of 4w², 4x², 4y², 4z²)."""
    q = _wxyz(dr.matrix_to_quat(dr.scalar.Matrix3f64(np.asarray(r, float).tolist())))
    return q / np.linalg.norm(q)


def _quat_to_matrix(q):
    m = dr.quat_to_matrix(dr.scalar.Matrix3f64, _quat(q))
    return np.array([[m[i][j] for j in range(3)] for i in range(3)])


def _quat(q):
    """(w, x, y, z) → Dr.Jit's scalar quaternion (imaginary parts first)."""
    w, x, y, z = (float(c) for c in q)
    return dr.scalar.Quaternion4f64(x, y, z, w)


def _wxyz(q) -> np.ndarray:
    return np.array([q[3], q[0], q[1], q[2]], dtype=np.float64)


def transform_matrix(spec) -> np.ndarray:
    """A 4×4 from a nested list, or from ``{"scale", "rotate": [ax, ay, az, degrees],
    "translate"}`` applied in that order (like Mitsuba's XML)."""
    if isinstance(spec, dict):
        bad = sorted(set(spec) - {"scale", "rotate", "translate"})
        if bad:
            raise TimelineError(f"transform: unknown entries {bad}; use scale, rotate "
                                "[ax, ay, az, degrees], translate")
        m = np.eye(4)
        if "scale" in spec:
            m = np.diag(np.append(np.broadcast_to(np.asarray(spec["scale"], float), 3), 1.0)) @ m
        if "rotate" in spec:
            r = np.asarray(spec["rotate"], float)
            if r.shape != (4,) or np.linalg.norm(r[:3]) == 0:
                raise TimelineError("transform: 'rotate' must be [ax, ay, az, degrees] "
                                    "with a non-zero axis")
            axis, half = r[:3] / np.linalg.norm(r[:3]), np.radians(r[3]) / 2
            rot = np.eye(4)
            rot[:3, :3] = _quat_to_matrix(np.r_[np.cos(half), np.sin(half) * axis])
            m = rot @ m
        if "translate" in spec:
            t = np.eye(4)
            t[:3, 3] = np.asarray(spec["translate"], float)
            m = t @ m
        return m
    return np.asarray(spec, float)
