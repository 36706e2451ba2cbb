r"""Deformation inside a texel skin (paper §2.2 + §3; issue 17 §3): fur on any surface
waving in the wind.

A skin has no skeleton, so what the skeleton gives a deformation comes from H instead:

* **Particles** (:func:`skin_particles`): the nodes of a regular lattice of pitch
  ``spacing`` that lie in a prism of the skin (located with h < h_top), plus a *column*
  over every vertex i of H, xᵢ + h·nᵢ at heights h = j·h_top/L (j = 0 … L, L =
  ⌈h_top/spacing⌉): the roots on H (j = 0, the paper's "particles representing the
  vertices of the mesh of H"), the tips at h_top.  The columns make the skin's motion
  defined through its whole depth even when the skin is thinner than the lattice pitch.
* **Stiffness** by u = h/h_top: 0 on H (``stiffness_axis``, the rooted end), 1 at the
  tips (``stiffness``, the soft end), modulated as for skeletons.
* **Outward direction** (``burning``): the unit interpolated normal N(u, v)/|N|.

Bounds need nothing new: W_def(P) = W(Ω⁻¹(P)) and Ω⁻¹(P) − P ∈ [δ⁻, δ⁺] per axis, so
the skin's box goes through ``deformed_bounds`` and the majorant bounds the undeformed
skin on boxes shifted by [δ⁻, δ⁺] (:mod:`...field.majorant._bounds`), both proved.

**Folds** (:func:`check_skin_folds`).  The undeformed skin passed its own fold check
(:meth:`~...geometry.skin.Skin.check`); the deformed one is the preimage of it under
Ω⁻¹, which folds it where Ω⁻¹ is not injective: two points of space map to one point of
the skin, which then shows twice, inside out (a tip pushed below its root, or a skin moved
farther than the kernel's reach, whose rest place is then left uncovered and shows a ghost).
Renders read Ω⁻¹ from the baked lattice, trilinear per cell, so the check runs on exactly
that function.  On a lattice cell each entry Jₖₐ = ∂δₖ/∂xₐ of the displacement's Jacobian
is bilinear in the other two coordinates, so it lies between the least and the largest of
the cell's four differences of node values along axis a (divided by the pitch); interval
arithmetic on det(I + J) over those nine intervals gives a lower bound D⁻ of the Jacobian
determinant of Ω⁻¹ on the whole cell.  Ω⁻¹ maps the cell into the cell grown by the range
of its corners' values (trilinear values are convex combinations), a box the skin's prism
grid tests (:func:`...field.majorant._skin.skin_cells`).  If D⁻ > :data:`FOLD_MARGIN` on every
cell whose image may meet a prism, every point of the skin has preimages of positive
Jacobian only, and since Ω⁻¹ is the identity outside the lattice (degree 1) each has
exactly one: the deformed skin is the skin, unfolded (proved, up to the float32
rounding of the bound, which the margin covers).  Otherwise :class:`SkinFoldError`
names the time, where, the forces that move the particles and the factor on the
displacements (bisected on the same bound) below which the skin stays fold-free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..field.majorant._skin import skin_cells
from ..geometry.skin import SkinFoldError
from .inverse import ParticleGrid
from .particles import MAX_GRID_NODES, lattice_nodes

#: Least lower bound of det(∂Ω⁻¹/∂P) accepted on a lattice cell that may map into the skin.
FOLD_MARGIN = 1e-3

#: Lattice nodes the default spacing of a skin's particles may test (locate per node).
DEFAULT_NODES = 1 << 20

#: Bisection steps of the fold-free factor on the displacements.
LIMIT_STEPS = 16

#: The forces whose scale moves the particles (named by a fold error when non-zero).
FORCES = ("wind_strength", "force", "gravity")


@dataclass
class SkinParticles:
    """The particles of a skin: rest positions (N, 3) float64, ordered: the halo,
    lattice nodes in the prisms, columns above H (j ≥ 1), then H's vertices (j = 0)."""

    rest: np.ndarray        # xᵢ(0)
    grid_count: int         # particles before H's vertices
    faces: np.ndarray       # H's faces as indices of particles
    height: np.ndarray      # h of each particle above H (its prism height)
    u: np.ndarray           # h/h_top ∈ [0, 1]
    outward: np.ndarray     # unit interpolated normal at each particle
    halo_count: int = 0     # the first particles: the halo around the skin


def default_spacing(skin) -> float:
    """The mean edge of H, or larger where the skin's box would hold more than
    :data:`DEFAULT_NODES` lattice nodes."""
    lo, hi = skin.box
    volume = float(np.prod(np.maximum(np.asarray(hi) - np.asarray(lo), 1e-12)))
    return max(skin.edge, (volume / DEFAULT_NODES) ** (1.0 / 3.0))


def skin_particles(skin, spacing: float, cutoff: float,
                   owner: str = "particle_deformation") -> SkinParticles:
    """The particles of a deformation bound to ``skin`` (module docstring), with a halo
    of lattice nodes within ``cutoff`` of them."""
    h_top = float(skin.h_top[0])
    lo, hi = skin.box
    nodes = lattice_nodes(np.asarray(lo) - cutoff, np.asarray(hi) + cutoff, spacing, owner)
    hs, ns, keep = [], [], []
    for chunk in np.array_split(nodes, max(1, len(nodes) // 250_000)):
        p = mi.Point3f(*(np.ascontiguousarray(chunk[:, k], dtype=np.float32) for k in range(3)))
        with dr.suspend_grad():
            loc = skin.locate(p)
        found = np.array(loc.found, dtype=bool) & (np.array(loc.h) < h_top)
        keep.append(found)
        hs.append(np.array(loc.h, dtype=np.float64))
        ns.append(np.array(loc.n, dtype=np.float64).T)
    keep = np.concatenate(keep)
    grid, grid_h = nodes[keep], np.concatenate(hs)[keep]
    grid_n = np.concatenate(ns)[keep]
    outside = nodes[~keep]

    used = np.unique(skin.faces.ravel())
    remap = np.full(len(skin.vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    v, n = skin.vertices[used], skin.normals[used]
    layers = max(1, math.ceil(h_top / spacing - 1e-9))
    if len(grid) + len(v) * (layers + 1) > MAX_GRID_NODES:
        raise ValueError(f"{owner}: 'spacing' {spacing:g} gives {len(grid)} lattice "
                         f"particles and {layers + 1} layers over {len(v)} vertices (at "
                         f"most {MAX_GRID_NODES} particles); use a larger spacing")
    j = np.arange(layers, 0, -1, dtype=np.float64)         # tips first, roots (j = 0) last
    col_h = np.concatenate([np.repeat(j * h_top / layers, len(v)), np.zeros(len(v))])
    col_n = np.tile(n, (layers + 1, 1))
    cols = np.tile(v, (layers + 1, 1)) + col_h[:, None] * col_n
    rest = np.concatenate([grid, cols])
    height = np.concatenate([grid_h, col_h])
    normal = np.concatenate([grid_n, col_n])
    halo, halo_h, halo_n = _halo(outside, rest, height, normal, cutoff)
    rest = np.concatenate([halo, rest])
    height = np.concatenate([halo_h, height])
    normal = np.concatenate([halo_n, normal])
    outward = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    grid_count = len(rest) - len(v)
    return SkinParticles(rest, grid_count, grid_count + remap[skin.faces], height,
                         np.clip(height / h_top, 0.0, 1.0), outward, len(halo))


def _halo(nodes, rest, height, normal, cutoff):
    """The lattice nodes outside the prisms within ``cutoff`` of a skin particle, with
    the kernel-weighted mean height and normal of those particles: they move like the
    skin beside them, so Ω⁻¹'s blend to the identity (where no particle is in reach)
    lies a cutoff beyond the skin instead of across its tips and roots."""
    if len(nodes) == 0:
        return nodes, np.zeros(0), np.zeros((0, 3))
    grid = ParticleGrid(cutoff)
    f32 = lambda a: [np.ascontiguousarray(a[:, k], dtype=np.float32) for k in range(3)]
    pos = mi.Point3f(*f32(rest))
    q = mi.Point3f(*f32(nodes))
    # coverage s and s·mean(h) in one pass, then s·mean(normal)
    grid.build(pos, mi.Vector3f(mi.Float(height.astype(np.float32)), 1.0, 0.0))
    hs = np.array(grid.displacement(q), dtype=np.float64)
    grid.build(pos, mi.Vector3f(*f32(normal)))
    ns = np.array(grid.displacement(q), dtype=np.float64).T
    near = hs[1] > 0.0
    cover = np.where(near, hs[1], 1.0)
    return nodes[near], (hs[0] / cover)[near], ns[near]


# -- the fold check of the deformed skin ------------------------------------------------
def fold_bound(baked, skin, scale=1.0):
    """Per cell of the baked lattice of Ω⁻¹ − id (:class:`~.baked.BakedInverse`), with
    the displacements scaled by ``scale``: (D⁻, the centre of the cell, whether Ω⁻¹ may
    map it into a prism of ``skin``), as numpy arrays over the cells where D⁻ ≤
    :data:`FOLD_MARGIN` (the others are fold-free whatever they map to)."""
    dims = [int(x) for x in np.array(baked.dims).ravel()]
    nx, ny, nz = dims
    h = float(baked.used_pitch)
    cells = (nx - 1) * (ny - 1) * (nz - 1)
    if cells <= 0:
        return np.zeros(0), np.zeros((0, 3)), np.zeros(0, dtype=bool)
    with dr.suspend_grad():
        c = dr.arange(mi.UInt32, cells)
        ix, rest = c % (nx - 1), c // (nx - 1)
        iy, iz = rest % (ny - 1), rest // (ny - 1)
        s = dr.opaque(mi.Float, float(scale))
        corner = []
        for k in range(8):
            ox, oy, oz = k & 1, (k >> 1) & 1, (k >> 2) & 1
            i = (ix + ox) + nx * ((iy + oy) + ny * (iz + oz))
            corner.append(dr.gather(mi.Vector3f, baked.values, i) * s)
        inv_h = 1.0 / h
        jac = {}
        for a in range(3):                         # ∂δ/∂x_a: the four edges along a
            bit = 1 << a
            diffs = [(corner[k | bit] - corner[k]) * inv_h for k in range(8) if not k & bit]
            lo_v, hi_v = diffs[0], diffs[0]
            for d in diffs[1:]:
                lo_v, hi_v = dr.minimum(lo_v, d), dr.maximum(hi_v, d)
            for k in range(3):
                jac[k, a] = (lo_v[k] + (1.0 if k == a else 0.0),
                             hi_v[k] + (1.0 if k == a else 0.0))
        m = jac
        det = _isub(_iadd(_imul(m[0, 0], _isub(_imul(m[1, 1], m[2, 2]), _imul(m[1, 2], m[2, 1]))),
                          _imul(m[0, 2], _isub(_imul(m[1, 0], m[2, 1]), _imul(m[1, 1], m[2, 0])))),
                    _imul(m[0, 1], _isub(_imul(m[1, 0], m[2, 2]), _imul(m[1, 2], m[2, 0]))))[0]
        bad = det <= FOLD_MARGIN
        idx = dr.compress(bad)
        if dr.width(idx) == 0:
            return np.zeros(0), np.zeros((0, 3)), np.zeros(0, dtype=bool)
        d_lo, d_hi = corner[0], corner[0]
        for x in corner[1:]:
            d_lo, d_hi = dr.minimum(d_lo, x), dr.maximum(d_hi, x)
        origin = mi.Point3f(baked.origin)
        cell_lo = origin + mi.Vector3f(mi.Float(ix), mi.Float(iy), mi.Float(iz)) * h
        pick = lambda x: dr.gather(type(x), x, idx)
        lo = pick(cell_lo) + pick(d_lo) - 1e-4 * h
        hi = pick(cell_lo) + h + pick(d_hi) + 1e-4 * h
        meets, _ = skin_cells(skin, lo, hi)
        centre = pick(cell_lo) + 0.5 * h
        return (np.array(pick(det), dtype=np.float64), np.array(centre, dtype=np.float64).T,
                np.array(meets, dtype=bool))


def check_skin_folds(model) -> None:
    """Raise :class:`SkinFoldError` if ``model``'s Ω⁻¹ (a bound ParticleDeformation in
    ``spring`` mode with a baked lattice) folds its skin (module docstring)."""
    det, centre, meets = fold_bound(model.baked, model.skin)
    if not meets.any():
        return
    worst = int(np.argmin(np.where(meets, det, np.inf)))
    lo, hi = 0.0, 1.0                       # the largest fold-free factor, bisected
    for _ in range(LIMIT_STEPS):
        mid = 0.5 * (lo + hi)
        d, _, m = fold_bound(model.baked, model.skin, mid)
        lo, hi = (mid, hi) if not m.any() else (lo, mid)
    prm = model.params
    moving = []
    for name in FORCES:
        value = np.ravel(np.array(prm[name], dtype=np.float64))
        if np.any(value != 0.0):
            shown = (f"{value[0]:g}" if len(value) == 1 else
                     "(" + ", ".join(f"{x:g}" for x in value) + ")")
            limit = (f"{lo * value[0]:.3g}" if len(value) == 1 else
                     "(" + ", ".join(f"{lo * x:.3g}" for x in value) + ")")
            moving.append(f"'{name}' = {shown} (fold-free up to about {limit})")
    forces = ", ".join(moving) if moving else "no force is set: the motion is the springs'"
    raise SkinFoldError(
        f"{model.owner}: at 'time' {model.time:g} s the deformation folds the skin (paper "
        f"§2.2: Ω⁻¹ maps two points onto one point of the skin, which would show twice or "
        f"inside out): near {np.round(centre[worst], 4).tolist()} det(∂Ω⁻¹/∂P) may fall to "
        f"{det[worst]:.3g} (it must stay above {FOLD_MARGIN:g}).  Displacements up to "
        f"{lo:.3g}× these keep the skin fold-free: {forces}; or raise 'stiffness', "
        f"'stiffness_axis' or 'friction', or a larger 'cutoff' (a smoother motion)")


def _imul(a, b):
    p = (a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1])
    return (dr.minimum(dr.minimum(p[0], p[1]), dr.minimum(p[2], p[3])),
            dr.maximum(dr.maximum(p[0], p[1]), dr.maximum(p[2], p[3])))


def _iadd(a, b):
    return a[0] + b[0], a[1] + b[1]


def _isub(a, b):
    return a[0] - b[1], a[1] - b[0]
