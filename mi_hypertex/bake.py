"""Baking a field medium (``hypertexture``, ``hypertexture_blend``) into voxel grids.

:func:`bake_volume` samples the field once, at the voxel centres of a regular grid over
the medium's proved bounds (``medium.bbox()``, where σt can be > 0), and returns a
:class:`BakedVolume`: σt, the albedo and, where the medium emits, the emitted radiance
Le and the blackbody temperature, as numpy arrays.  :mod:`mi_hypertex.export` writes it
as Mitsuba ``.vol`` files (with the ``heterogeneous`` XML that reads them) or as one
OpenVDB file for Blender and Houdini.

:func:`bake_medium` returns the same grids as a ``heterogeneous`` scene dictionary that
any Mitsuba integrator renders without our plugins (for preview, or to compare costs:
``benchmarks/bench_procedural_vs_grid.py``).  A grid trades the exact, resolution-free
procedural field for memory (4 bytes per voxel and channel) and a blur of every detail
finer than a voxel: the error against resolution is measured by that benchmark.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .field.emission import temperature_ramp
from .field.profile import density_profile
from .numerics import opaque_point, opaque_vector

__all__ = ["BakedVolume", "bake_volume", "bake_medium", "voxel_centres"]

#: Points evaluated per Dr.Jit launch (bounds memory; the kernel is compiled once).
CHUNK = 1 << 20
#: Largest number of voxels a bake accepts (16 bytes each without emission: 2 GiB).
MAX_VOXELS = 1 << 27


class BakedVolume:
    """A medium sampled at the voxel centres of a box.

    Arrays are numpy float32 in Mitsuba's and numpy's order ``[z, y, x]`` (x fastest);
    voxel ``[k, j, i]`` is centred at ``lo + ((i, j, k) + ½) · voxel_size``.
    """

    def __init__(self, lo, voxel_size, density, sigma_t, albedo, emission=None,
                 temperature=None, phase=None):
        self.lo = np.asarray(lo, np.float64)                  # box corner (world)
        self.voxel_size = np.asarray(voxel_size, np.float64)  # (3,) world lengths
        self.density = float(density)                         # σt scale (majorant)
        self.sigma_t = sigma_t          # σt / density = profile(W) ∈ [0, 1], (nz, ny, nx)
        self.albedo = albedo            # clipped RGB albedo, (nz, ny, nx, 3)
        self.emission = emission        # Le (emission_scale included), RGB, or None
        self.temperature = temperature  # Kelvin (blackbody emission only), or None
        self.phase = phase              # the medium's phase function (Mitsuba object)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(nz, ny, nx)."""
        return self.sigma_t.shape

    @property
    def resolution(self) -> tuple[int, int, int]:
        """(nx, ny, nz)."""
        return self.shape[::-1]

    @property
    def hi(self) -> np.ndarray:
        return self.lo + self.voxel_size * np.array(self.resolution)

    def to_world(self) -> "mi.ScalarTransform4f":
        """The ``to_world`` of a ``gridvolume`` holding these grids: the unit cube onto
        the box (Mitsuba puts voxel centres at ((i, j, k) + ½)/res of that cube)."""
        return (mi.ScalarTransform4f().translate(mi.ScalarPoint3f(*map(float, self.lo)))
                @ mi.ScalarTransform4f().scale(mi.ScalarVector3f(*map(float, self.hi - self.lo))))

    def __repr__(self):
        extra = [n for n in ("emission", "temperature") if getattr(self, n) is not None]
        return (f"BakedVolume[\n  resolution = {self.resolution},\n"
                f"  box = {tuple(self.lo)} .. {tuple(self.hi)},\n"
                f"  voxel_size = {tuple(self.voxel_size)},\n  density = {self.density},\n"
                f"  grids = {['sigma_t', 'albedo', *extra]}\n]")


def bake_volume(medium, resolution=64, chunk: int = CHUNK) -> BakedVolume:
    """Sample a field medium on a voxel grid over its proved bounds.

    Args:
        medium: a loaded ``hypertexture`` or ``hypertexture_blend`` medium (e.g.
            ``shape.interior_medium()`` of a loaded scene).
        resolution: an int N — N voxels along the longest axis of ``medium.bbox()``,
            cubic voxels, the box grown symmetrically to whole voxels on the other
            axes (what Blender and Houdini expect) — or ``(nx, ny, nz)``: exactly that
            many voxels over the box.
        chunk: points per Dr.Jit launch.

    The current values of the medium's parameters (alpha, density, the noise's offset,
    a deformation's time, …) are baked: change them and bake again.  σt is stored as
    profile(W) ∈ [0, 1] with ``density`` as its scale; the albedo is the clipped RGB
    albedo; where the medium emits, ``emission`` is Le (``emission_scale`` included)
    and, for a blackbody emission, ``temperature`` its temperature in Kelvin.  Needs an
    RGB variant.
    """
    if not hasattr(medium, "field") or not hasattr(medium, "bbox"):
        raise TypeError(f"bake: expected a 'hypertexture' or 'hypertexture_blend' medium, "
                        f"got {type(medium).__name__}")
    if not mi.is_rgb:
        raise ValueError(f"bake: needs an RGB variant, not '{mi.variant()}'")
    bbox = medium.bbox()
    lo, hi = np.array(bbox.min, np.float64), np.array(bbox.max, np.float64)
    if np.isscalar(resolution) and not isinstance(resolution, bool):
        n = _count(resolution)
        h = float(np.max(hi - lo)) / n
        res = np.maximum(np.ceil((hi - lo) / h - 1e-6), 2).astype(int)
        centre = 0.5 * (lo + hi)
        lo = centre - 0.5 * res * h
        size = np.full(3, h)
    else:
        res = np.array(_resolution(resolution))
        size = (hi - lo) / res
    nx, ny, nz = (int(r) for r in res)
    if nx * ny * nz > MAX_VOXELS:
        raise ValueError(f"bake: {nx}×{ny}×{nz} voxels is more than the {MAX_VOXELS} "
                         "allowed; lower the resolution")
    emits = bool(getattr(medium, "has_emission", False))
    blackbody = emits and medium.emission_model.mode == "blackbody"
    grids = _sample(medium, lo, size * res, (nx, ny, nz), chunk, emits, blackbody)
    shape = (nz, ny, nx)
    return BakedVolume(
        lo, size, float(medium.density[0]), grids["sigma_t"].reshape(shape),
        grids["albedo"].reshape(*shape, 3),
        grids["emission"].reshape(*shape, 3) if emits else None,
        grids["temperature"].reshape(shape) if blackbody else None,
        medium.phase_function())


def bake_medium(medium, resolution, chunk: int = CHUNK) -> dict:
    """Bake a field medium into a ``heterogeneous`` medium dictionary.

    Args:
        medium: a loaded ``hypertexture`` (or ``hypertexture_blend``) medium.
        resolution: voxels per axis over ``medium.bbox()``, an int (n³) or
            ``(nx, ny, nz)``.
        chunk: points per Dr.Jit launch.

    Returns:
        ``{'type': 'heterogeneous', 'sigma_t': gridvolume, 'albedo': gridvolume,
        'scale': density, 'phase': <the medium's phase function>}``, ready for
        ``mi.load_dict`` or to be nested as a shape's ``interior`` (without emission:
        Mitsuba 3.9's ``heterogeneous`` has none); the grids are those of :func:`bake_volume` (σt/density ∈ [0, 1],
        sampled at the voxel centres of the box, see :func:`voxel_centres`), their
        ``to_world`` maps the unit cube onto the box.

    Memory: 16 bytes per voxel (1 + 3 float32 channels), e.g. 256 MiB at 256³.

    Example::

        scene = mi_hypertex.load_file("scenes/fur_ball.xml")
        shape = next(s for s in scene.shapes() if s.interior_medium() is not None)
        baked = mi.load_dict(bake_medium(shape.interior_medium(), 128))
    """
    res = (resolution,) * 3 if np.isscalar(resolution) else resolution
    return heterogeneous_dict(bake_volume(medium, tuple(_resolution(res)), chunk))


def heterogeneous_dict(baked: BakedVolume) -> dict:
    """A ``heterogeneous`` medium dictionary over the grids of ``baked``."""
    to_world = baked.to_world()

    def grid(values, channels):
        return {"type": "gridvolume", "to_world": to_world, "filter_type": "trilinear",
                "grid": mi.VolumeGrid(np.ascontiguousarray(
                    values.reshape(*baked.shape, channels), np.float32))}

    # Mitsuba 3.9's heterogeneous has no emission ("radiance" is an unreferenced
    # property there): the emission grid is not part of the dictionary.
    d = {"type": "heterogeneous", "sigma_t": grid(baked.sigma_t, 1),
         "albedo": grid(baked.albedo, 3), "scale": baked.density}
    if baked.phase is not None:
        d["phase"] = baked.phase
    return d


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


# -- helpers -------------------------------------------------------------------------

def _count(n) -> int:
    if isinstance(n, bool) or not float(n).is_integer() or n < 2:
        raise ValueError(f"bake: 'resolution' must be an integer >= 2 or three of them "
                         f"(x, y, z), got {n!r}")
    return int(n)


def _resolution(resolution) -> tuple[int, int, int]:
    res = (resolution,) * 3 if np.isscalar(resolution) else tuple(resolution)
    if len(res) != 3:
        raise ValueError(f"bake: 'resolution' must be an integer >= 2 or three of them "
                         f"(x, y, z), got {resolution!r}")
    return tuple(_count(r) for r in res)


def _sample(medium, lo, extent, res, chunk, emits, blackbody) -> dict:
    """σt/density, albedo (and Le, T) at the voxel centres, flat numpy arrays."""
    nx, ny, nz = res
    total = nx * ny * nz
    out = {"sigma_t": np.empty(total, np.float32), "albedo": np.empty((total, 3), np.float32)}
    if emits:
        out["emission"] = np.empty((total, 3), np.float32)
    if blackbody:
        out["temperature"] = np.empty(total, np.float32)
    # Opaque box, sizes and offsets: every chunk and resolution reuse one kernel.
    lo_ = opaque_point(lo)
    ext = opaque_vector(extent)
    ox, oxy = dr.opaque(mi.UInt32, nx), dr.opaque(mi.UInt32, nx * ny)
    inv = opaque_vector([1.0 / nx, 1.0 / ny, 1.0 / nz])
    for start in range(0, total, chunk):
        count = min(chunk, total - start)
        idx = dr.arange(mi.UInt32, count) + dr.opaque(mi.UInt32, start)
        i, j, k = idx % ox, (idx % oxy) // ox, idx // oxy
        local = (mi.Vector3f(mi.Float(i), mi.Float(j), mi.Float(k)) + 0.5) * inv
        mei = dr.zeros(mi.MediumInteraction3f, count)
        mei.p = dr.fma(local, ext, lo_)
        w = medium.field.eval(mei.p).w
        values = {"sigma_t": density_profile(medium.profile, w, medium.exponent),
                  "albedo": dr.clip(medium._albedo(mei, w, True), 0.0, 1.0)}
        if emits:
            values["emission"] = medium.emission(mei)
        if blackbody:
            temps = medium.emission_model.temperatures
            values["temperature"] = temperature_ramp(w, temps["temperature_boundary"],
                                                     temps["temperature_skeleton"])
        dr.eval(*values.values())
        for name, v in values.items():
            a = np.array(v)
            out[name][start:start + count] = a.T if a.ndim == 2 else a
    return out
