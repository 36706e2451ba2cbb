"""Baking a ``hypertexture`` medium into Mitsuba's native ``heterogeneous`` medium.

:func:`bake_medium` samples the field once, on a regular grid over the medium's tight
bounds, and returns a scene dictionary that any Mitsuba integrator renders without our
plugins at render time (for preview, export, or to compare costs: see
``benchmarks/bench_procedural_vs_grid.py``).  The grid trades the exact, resolution-free
procedural field for memory (4 bytes per voxel and channel) and a blur of every detail
finer than a voxel.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .field.profile import density_profile

#: Points evaluated per Dr.Jit launch (bounds memory; the kernel is compiled once).
CHUNK = 1 << 20


def _resolution(resolution) -> tuple[int, int, int]:
    res = (resolution,) * 3 if np.isscalar(resolution) else tuple(resolution)
    if len(res) != 3 or any(int(r) != r or r < 2 for r in res):
        raise ValueError(f"bake_medium: 'resolution' must be an integer >= 2 or three of "
                         f"them (x, y, z), got {resolution!r}")
    return tuple(int(r) for r in res)


def voxel_centres(bbox, resolution):
    """World positions of the voxel centres (numpy, shape (nz, ny, nx, 3), x fastest):
    Mitsuba's ``gridvolume`` puts value [k, j, i] at local ((i, j, k) + 0.5) / res of the
    unit cube that its ``to_world`` maps onto ``bbox`` (and clamps outside the centres)."""
    nx, ny, nz = _resolution(resolution)
    lo, hi = np.array(bbox.min, np.float64), np.array(bbox.max, np.float64)
    axes = [lo[a] + (np.arange(n) + 0.5) / n * (hi[a] - lo[a])
            for a, n in enumerate((nx, ny, nz))]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    return np.stack([x, y, z], axis=-1)


def bake_medium(medium, resolution, chunk: int = CHUNK) -> dict:
    """Bake a ``hypertexture`` medium into a ``heterogeneous`` medium dictionary.

    Args:
        medium: a loaded :class:`~mi_hypertex.plugins.medium.HypertextureMedium`
            (e.g. ``shape.interior_medium()`` of a loaded scene).
        resolution: voxels per axis, an int (cube) or ``(nx, ny, nz)``.
        chunk: points per Dr.Jit launch.

    Returns:
        ``{'type': 'heterogeneous', 'sigma_t': gridvolume, 'albedo': gridvolume,
        'scale': density, 'phase': <the medium's phase function>}``, ready for
        ``mi.load_dict`` or to be nested as a shape's ``interior``.  ``sigma_t`` holds
        profile(W) ∈ [0, 1] = σt/density and ``albedo`` the clipped RGB albedo, both
        sampled at the voxel centres of ``medium.bbox()`` (see :func:`voxel_centres`)
        and trilinearly interpolated by Mitsuba; the grids' ``to_world`` maps the unit
        cube onto that box.  The current values of the medium's parameters (alpha,
        density, noise offset, …) are baked; change them and bake again.  Spectral
        variants are not supported (the albedo is baked as RGB).

    Memory: 16 bytes per voxel (1 + 3 float32 channels), e.g. 256 MiB at 256³.

    Example::

        scene = mi_hypertex.load_file("scenes/fur_ball.xml")
        shape = next(s for s in scene.shapes() if s.interior_medium() is not None)
        baked = mi.load_dict(bake_medium(shape.interior_medium(), 128))
    """
    if not hasattr(medium, "field") or not hasattr(medium, "bbox"):
        raise TypeError(f"bake_medium: expected a 'hypertexture' medium, got "
                        f"{type(medium).__name__}")
    if not mi.is_rgb:
        raise ValueError(f"bake_medium: needs an RGB variant, not '{mi.variant()}'")
    nx, ny, nz = _resolution(resolution)
    bbox = medium.bbox()
    lo = dr.opaque(mi.Point3f, [float(v) for v in bbox.min])
    extent = dr.opaque(mi.Vector3f, [float(v) for v in bbox.extents()])
    total = nx * ny * nz
    sigma = np.empty(total, np.float32)
    albedo = np.empty((total, 3), np.float32)
    # Opaque box, sizes and offsets: every chunk and resolution reuse one kernel.
    ox, oxy = dr.opaque(mi.UInt32, nx), dr.opaque(mi.UInt32, nx * ny)
    inv = dr.opaque(mi.Vector3f, [1.0 / nx, 1.0 / ny, 1.0 / nz])
    for start in range(0, total, chunk):
        count = min(chunk, total - start)
        idx = dr.arange(mi.UInt32, count) + dr.opaque(mi.UInt32, start)
        i, j, k = idx % ox, (idx % oxy) // ox, idx // oxy
        local = (mi.Vector3f(mi.Float(i), mi.Float(j), mi.Float(k)) + 0.5) * inv
        mei = dr.zeros(mi.MediumInteraction3f, count)
        mei.p = dr.fma(local, extent, lo)
        w = medium.field.eval(mei.p).w
        s = density_profile(medium.profile, w, medium.exponent)
        a = dr.clip(medium._albedo(mei, w, True), 0.0, 1.0)
        dr.eval(s, a)
        sigma[start:start + count] = s.numpy()
        albedo[start:start + count] = np.stack([a[c].numpy() for c in range(3)], axis=-1)

    to_world = (mi.ScalarTransform4f().translate(mi.ScalarPoint3f(*(float(v) for v in bbox.min)))
                @ mi.ScalarTransform4f().scale(mi.ScalarVector3f(*(float(v) for v in bbox.extents()))))

    def grid(values, channels):
        return {"type": "gridvolume", "to_world": to_world, "filter_type": "trilinear",
                "grid": mi.VolumeGrid(values.reshape(nz, ny, nx, channels))}

    return {"type": "heterogeneous", "sigma_t": grid(sigma, 1), "albedo": grid(albedo, 3),
            "scale": float(medium.density[0]), "phase": medium.phase_function()}
