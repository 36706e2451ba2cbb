"""The particles of the deformation model (paper §3): a regular grid inside H plus H's
vertices, and per-particle parameters modulated by the distance to the skeleton.

"In practice, we used a regular grid, plus the particles representing the vertices of the
mesh of H" and "we made the stiffness coefficient dependent on the distance to the axis
[…] linear or exponential" (§3).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

#: Stiffness modulations along the normalised distance u ∈ [0, 1] to the skeleton.
MODULATIONS = ("none", "linear", "exponential")

#: Most grid nodes tested for seeding (the inside test runs on the CPU in numpy batches).
MAX_GRID_NODES = 4_000_000


def seed_particles(boundary, spacing: float, owner: str = "particle_deformation",
                   support=None):
    """Rest positions xᵢ(0), shape (N, 3) float64: the nodes of a regular grid of pitch
    ``spacing`` (centred in H's box) that lie inside H by ray parity, then H's mesh
    vertices (welded; none for an analytic shape).  Returns (positions, grid count,
    H's faces as indices of particles, or None for an analytic shape).

    ``support`` = (lo, hi, inside): seed over the box [lo, hi] and keep the nodes where
    ``inside(points) -> bool array`` holds instead (see :func:`perturbed_support`)."""
    lo, hi = boundary.bbox_min, boundary.bbox_max
    inside_test = boundary.contains
    if support is not None:
        lo, hi, inside_test = support
    grid = lattice_nodes(lo, hi, spacing, owner)
    inside = np.concatenate([inside_test(chunk)
                             for chunk in np.array_split(grid, max(1, len(grid) // 250_000))])
    grid = grid[inside]
    extent = np.asarray(hi, np.float64) - np.asarray(lo, np.float64)
    arrays = boundary.mesh_arrays()
    vertices, inverse = np.zeros((0, 3)), None
    if arrays is not None:
        scale = max(float(extent.max()), 1e-12)
        keys = np.round(arrays[0] / (1e-6 * scale)).astype(np.int64)
        _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        vertices = arrays[0][first]        # unique order: `inverse` indexes it
    rest = np.concatenate([grid, vertices])
    if len(rest) == 0:
        raise ValueError(f"{owner}: no particle inside the boundary "
                         f"{boundary.describe()}: use a smaller 'spacing' than {spacing:g}")
    faces = None
    if arrays is not None:
        faces = len(grid) + inverse.reshape(-1)[arrays[1]]
    return rest, len(grid), faces


def lattice_nodes(lo, hi, spacing: float, owner: str = "particle_deformation"):
    """The nodes (K, 3) float64 of a regular lattice of pitch ``spacing`` centred in the
    box [lo, hi], at least spacing/2 from its faces (at least one node per axis)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    extent = hi - lo
    counts = np.maximum(np.floor(extent / spacing).astype(np.int64), 1)   # ≥ s/2 from the box
    if int(np.prod(counts)) > MAX_GRID_NODES:
        raise ValueError(f"{owner}: 'spacing' {spacing:g} gives {int(np.prod(counts))} grid "
                         f"nodes over the boundary's box (at most {MAX_GRID_NODES}); use a "
                         f"larger spacing (e.g. {float(extent.max()) / 16:.3g})")
    start = lo + 0.5 * (extent - (counts - 1) * spacing)      # centred lattice
    axes = [start[k] + spacing * np.arange(counts[k]) for k in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def perturbed_support(field):
    """(lo, hi, inside) of the region a perturbed field can fill: {GP < σ_max·GR} (H
    scaled by σ_max = 1 + α about the skeleton, closest projection) united with H, over
    the field's box.  Seeding particles there (not only in H, as the paper does for
    α = 0) lets hairs and picks beyond H follow the motion instead of being cut off at
    the kernel's reach.  Uses α as it is when the deformation is bound."""
    from ..field.projection import project_closest

    s = field.sigma_max()
    lo, hi = field.bbox()

    def inside(pts):
        p = mi.Point3f(*(np.ascontiguousarray(pts[:, k], dtype=np.float32) for k in range(3)))
        proj = project_closest(field.primitives, field.boundary, p)
        grown = np.array(proj.gp < s * proj.gr, dtype=bool)
        return grown | field.boundary.contains(pts) if s > 1.0 else \
            field.boundary.contains(pts)
    return lo, hi, inside


def skeleton_distance(primitives, rest: np.ndarray) -> np.ndarray:
    """Distance of each rest position to the projection primitive (the skeleton S)."""
    p = mi.Point3f(*(np.ascontiguousarray(rest[:, k], dtype=np.float32) for k in range(3)))
    _, d = primitives.closest(p)
    return np.array(d, dtype=np.float64)


def modulated_stiffness(u, stiffness, stiffness_axis, modulation: str):
    """kᵢ along the normalised distance u ∈ [0, 1] to the skeleton (§3; u = distance over
    the largest distance of a particle in H, clipped to 1): ``stiffness`` at
    the farthest particles, ``stiffness_axis`` on the skeleton, interpolated linearly or
    geometrically (``exponential``: k_axis·(k/k_axis)^u); ``none``: ``stiffness``.
    Dr.Jit arrays in, Dr.Jit array out (the parameters stay opaque)."""
    if modulation == "none":
        return stiffness + 0.0 * u
    if modulation == "linear":
        return dr.fma(stiffness - stiffness_axis, u, stiffness_axis)
    ratio = stiffness / stiffness_axis
    return stiffness_axis * dr.exp(u * dr.log(ratio))
