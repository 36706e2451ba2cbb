"""Keyframe values: interpolation between keys (scalars, vectors, 4×4 transforms) and
the transform helpers (polar decomposition, quaternions, slerp).  See
:mod:`mi_hypertex.anim.timeline` for the modes and the file format."""

from __future__ import annotations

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
    with M[:3, :3] = R·S (polar decomposition by SVD; a reflection stays in S)."""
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
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    d = float(np.dot(q0, q1))
    if d < 0:                          # the shorter arc
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + w * (q1 - q0)
    else:
        theta = np.arccos(np.clip(d, -1.0, 1.0))
        q = (np.sin((1 - w) * theta) * q0 + np.sin(w * theta) * q1) / np.sin(theta)
    return q / np.linalg.norm(q)


def _matrix_to_quat(r):
    """Rotation matrix → unit quaternion (w, x, y, z), Shepperd's method: divide by the
    largest of 4w², 4x², 4y², 4z², so 180° turns (w = 0) keep their axis' signs."""
    tr = np.trace(r)
    k = int(np.argmax([tr, r[0, 0], r[1, 1], r[2, 2]]))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 - r[0, 0] + r[1, 1] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 - r[0, 0] - r[1, 1] + r[2, 2])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
    q = np.array(q)
    return q / np.linalg.norm(q)


def _quat_to_matrix(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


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
