"""Triangle meshes of Mitsuba's analytic shapes, for texel skins (paper §2.2): a skin is
built over a triangle mesh, so a ``sphere``, ``cylinder``, ``disk`` or ``rectangle``
boundary is tessellated at load, finely enough that every point of the mesh lies within
``tolerance`` of the true surface (and the mesh's vertices lie on it).

The error is measured, not estimated: for the sphere it is r − ρ_min, ρ_min the smallest
distance of a face's plane to the centre (every point of a face is at least that far, and
at most r, from the centre); for the cylinder and the disk the sagitta r·(1 − cos(π/n))
of the rim's n-gon, the largest distance between a chord and its arc (a flat cap or
ruled side is exact along the other direction); the rectangle is exact.  All in world
space: the local mesh is mapped by the shape's ``to_world`` (sphere: its centre and
radius), whose largest singular value scales the local error.

Orientation follows Mitsuba's normals (outward for the sphere and the cylinder, +z for the
disk and the rectangle): where ``to_world`` reflects (det < 0) the winding is reversed,
since Mitsuba maps an analytic shape's normals by the inverse transpose, which does not
flip them.  ``flip_normals`` is not visible through ``mi.traverse`` and is not honoured.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

#: Shapes :func:`tessellate` knows (Mitsuba class names).
ANALYTIC = ("Sphere", "Cylinder", "Disk", "Rectangle")

#: Most triangles a tessellation may have; a tolerance needing more is an error.
MAX_TRIANGLES = 1 << 20


def tessellate(shape, tolerance: float, owner: str = "hypertexture"):
    """(vertices (N, 3), faces (M, 3), error) of ``shape`` in world space, error ≤
    ``tolerance`` (a length); None if the shape is not one of :data:`ANALYTIC`."""
    name = shape.class_name()
    if name not in ANALYTIC:
        return None
    if not (tolerance > 0 and np.isfinite(tolerance)):
        raise ValueError(f"{owner}: tessellation tolerance must be a positive length, got "
                         f"{tolerance!r}")
    if name == "Sphere":
        bb = shape.bbox()
        lo, hi = np.array(bb.min, np.float64), np.array(bb.max, np.float64)
        centre, radius = 0.5 * (lo + hi), 0.5 * float(np.mean(hi - lo))
        v, f, err = _sphere(radius, tolerance, owner)
        return v + centre, f, err
    m = np.array(mi.traverse(shape)["to_world"].matrix, dtype=np.float64)
    m = m.reshape(4, 4, -1)[:, :, 0] if m.ndim == 3 else m    # (4, 4, 1) in JIT variants
    scale = float(np.linalg.svd(m[:3, :3], compute_uv=False)[0])
    if name == "Rectangle":
        v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float64)
        f, err = np.array([[0, 1, 2], [0, 2, 3]]), 0.0
    else:
        n = _polygon_sides(tolerance / max(scale, 1e-300), owner, name)
        err = scale * (1.0 - math.cos(math.pi / n))
        v, f = _cylinder(n) if name == "Cylinder" else _disk(n)
    v = v @ m[:3, :3].T + m[:3, 3]
    if np.linalg.det(m[:3, :3]) < 0:
        f = f[:, ::-1]
    return v, np.ascontiguousarray(f), err


def _sphere(radius, tolerance, owner):
    import trimesh
    for sub in range(12):
        m = trimesh.creation.icosphere(subdivisions=sub, radius=radius)
        if len(m.faces) > MAX_TRIANGLES:
            break
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
        rho = np.abs(np.einsum("ij,ij->i", m.face_normals, v[f[:, 0]])).min()
        if radius - rho <= tolerance:
            return v, f, float(radius - rho)
    raise ValueError(f"{owner}: a sphere of radius {radius:g} needs more than "
                     f"{MAX_TRIANGLES} triangles for a tessellation error below "
                     f"{tolerance:g}; use a larger span or a mesh")


def _polygon_sides(tolerance, owner, name):
    """Fewest sides n ≥ 8 of a regular n-gon in the unit circle with sagitta
    1 − cos(π/n) ≤ tolerance."""
    c = 1.0 - min(tolerance, 1.0)
    n = max(8, math.ceil(math.pi / math.acos(c)) if c < 1.0 else MAX_TRIANGLES)
    while 1.0 - math.cos(math.pi / n) > tolerance:   # rounding of the closed form
        n += 1
    if 4 * n * n > MAX_TRIANGLES:
        raise ValueError(f"{owner}: a {name.lower()} needs more than {MAX_TRIANGLES} "
                         f"triangles for a tessellation error below {tolerance:g} "
                         "(relative to its size); use a larger span or a mesh")
    return n


def _cylinder(n):
    """The unit cylinder's side (radius 1, z ∈ [0, 1], open, outward normals): n quads
    around, split so that the triangles stay about as wide as tall."""
    rows = max(1, round(n / (2 * math.pi)))
    phi = 2 * math.pi * np.arange(n) / n
    z = np.linspace(0.0, 1.0, rows + 1)
    v = np.array([[math.cos(p), math.sin(p), h] for h in z for p in phi])
    faces = []
    for r in range(rows):
        for i in range(n):
            a, b = r * n + i, r * n + (i + 1) % n
            c, d = a + n, b + n
            faces += [[a, b, d], [a, d, c]]
    return v, np.array(faces)


def _disk(n):
    """The unit disk in z = 0 (normal +z): concentric rings of about equal spacing, the
    outer one the n-gon."""
    rings = max(1, round(n / (2 * math.pi)))
    v = [[0.0, 0.0, 0.0]]
    counts = []
    for k in range(1, rings + 1):
        m = max(6, round(n * k / rings)) if k < rings else n
        phi = 2 * math.pi * np.arange(m) / m
        v += [[k / rings * math.cos(p), k / rings * math.sin(p), 0.0] for p in phi]
        counts.append(m)
    v = np.array(v)
    faces, start = [], 1
    for k, m in enumerate(counts):   # triangulate between ring k−1 (or the centre) and k
        if k == 0:
            faces += [[0, start + i, start + (i + 1) % m] for i in range(m)]
        else:
            p, ps = counts[k - 1], start - counts[k - 1]
            i = j = 0
            while i < m or j < p:    # advance along the ring whose next angle is smaller
                ai, aj = (i + 1) / m, (j + 1) / p
                if j >= p or (i < m and ai <= aj):
                    faces.append([ps + j % p, start + i % m, start + (i + 1) % m])
                    i += 1
                else:
                    faces.append([ps + j % p, start + (i % m), ps + (j + 1) % p])
                    j += 1
        start += m
    return v, np.array(faces)
