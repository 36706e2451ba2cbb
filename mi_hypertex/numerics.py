"""Safe arithmetic used everywhere in the field: no NaN or Inf may leave it.

Every helper keeps both its value and its derivative finite at the singular point
(x = 0 for division and square roots), so that AD through W stays finite on the
skeleton (GP = 0), on the boundary (GR = GP) and where R does not exist.

:func:`opaque_point` and :func:`opaque_vector` upload three numbers (a box corner, a
cell size, …) as an opaque width-1 JIT variable of the active variant, so that a new
value reuses the compiled kernels.
"""

from __future__ import annotations

import drjit as dr

#: Smallest magnitude a denominator may take.
EPS = 1e-12


def safe_div(a, b, eps: float = EPS):
    """a / b with |b| kept away from zero (its sign preserved)."""
    b_safe = dr.select(dr.abs(b) < eps, dr.select(b < 0, -eps, eps), b)
    return a / b_safe


def safe_norm(v, eps: float = EPS):
    """|v|, with a finite (zero) derivative at v = 0."""
    sq = dr.squared_norm(v)
    small = sq < eps * eps
    return dr.select(small, 0.0, dr.sqrt(dr.select(small, 1.0, sq)))


def safe_normalize(v, fallback, eps: float = EPS):
    """v / |v|, or ``fallback`` (a unit vector) where |v| is below ``eps``."""
    sq = dr.squared_norm(v)
    small = sq < eps * eps
    inv = dr.rsqrt(dr.select(small, 1.0, sq))
    return dr.select(small, fallback, v * inv)


def finite_or(x, value=0.0):
    """Replace NaN and Inf entries of ``x`` by ``value``."""
    return dr.select(dr.isfinite(x), x, value)


def opaque_point(a):
    """Three numbers (any sequence or array) as an opaque ``mi.Point3f`` of width 1."""
    import mitsuba as mi
    return dr.opaque(mi.Point3f, [float(x) for x in a])


def opaque_vector(a):
    """Three numbers (any sequence or array) as an opaque ``mi.Vector3f`` of width 1."""
    import mitsuba as mi
    return dr.opaque(mi.Vector3f, [float(x) for x in a])


def owned(cls, a):
    """``cls`` (a 1-D JIT array type) holding an evaluated copy of the numpy array ``a``
    in Dr.Jit's own (64-byte aligned) memory.  An array made straight from numpy shares
    numpy's buffer, 16-byte aligned only, and Dr.Jit compiles a buffer's alignment into
    the kernels that read it: the majorant grid's kernels recompiled at random (by the
    buffer's address) and 8-float packet gathers from a skin's face records straddled
    cache lines, the same query 1.6× slower in every other process."""
    import numpy as np
    src = cls(np.ascontiguousarray(a))
    n = dr.width(src)
    out = dr.zeros(cls, n)
    dr.scatter(out, src, dr.arange(dr.uint32_array_t(cls), n))
    dr.eval(out)
    return out
