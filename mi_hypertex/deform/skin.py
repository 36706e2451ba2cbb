r"""Deformation inside a texel skin (paper §2.2 + §3; issue 17 §3): fur on any surface
waving in the wind.

A skin has no skeleton, so what the skeleton gives a deformation comes from H instead:

* **Particles** (:func:`skin_particles`): the nodes of a regular lattice of pitch
  ``spacing`` that lie in a prism of the skin (located with h < h_top), plus a *column*
  over every vertex i of H, xᵢ + h·nᵢ at heights h = j·h_top/L (j = 0 … L, L =
  ⌈h_top/spacing⌉): the roots on H (j = 0, the paper's "particles representing the
  vertices of the mesh of H"), the tips at h_top.  The columns make the skin's motion
  defined through its whole depth even when the skin is thinner than the lattice pitch.
  Plus a *halo*: the lattice nodes outside the prisms within the cutoff radius of those
  particles, each with the height (so the stiffness) of its nearest one.  Without it
  Ω⁻¹ blends to the identity right across the tips and roots, and a motion of a sixth
  of the cutoff already folds the skin there (the blend's slope is ~6/cutoff).
* **Stiffness** by u = h/h_top: 0 on H (``stiffness_axis``, the rooted end), 1 at the
  tips (``stiffness``, the soft end), modulated as for skeletons.
* **Outward direction** (``burning``): the unit interpolated normal N(u, v)/|N|.

Bounds need nothing new: W_def(P) = W(Ω⁻¹(P)) and Ω⁻¹(P) − P ∈ [δ⁻, δ⁺] per axis, so
the skin's box goes through ``deformed_bounds`` and the majorant bounds the undeformed
skin on boxes shifted by [δ⁻, δ⁺] (:mod:`...field.majorant._bounds`), both proved.

**Folds** (:func:`check_skin_folds`).  The undeformed skin passed its own fold check
(:meth:`~...geometry.skin.Skin.check`); the deformed one is its preimage under Ω⁻¹,
folded wherever Ω⁻¹ is not injective: two points of space map to one point of the
skin, which then shows twice, once inside out (a tip pushed below its root; a skin
moved farther than the kernel's reach, whose rest place, left uncovered, shows a ghost;
or Shepard's kernel steepening a motion that changes fast from root to tip).  Renders
read Ω⁻¹ from the baked lattice, trilinear per cell, so the check runs on exactly that
function.  On a lattice cell each entry Jₖₐ = ∂δₖ/∂xₐ of the displacement's Jacobian is
bilinear in the other two coordinates, so it lies between the least and the largest of
the cell's four differences of node values along axis a, over the pitch.  Interval
arithmetic on det(I + J) over those nine intervals, or the centred form (the
determinant at the midpoints less a Hadamard bound of the change, :func:`_centred_det`),
whichever is larger, is a lower bound D⁻ of det(∂Ω⁻¹/∂P) on the cell; a cell that fails
is split into :data:`REFINE`³ sub-cells (trilinear again, on interpolated corner values,
with narrower intervals) and bounded again.  Ω⁻¹ maps a (sub-)cell into itself grown by
the range of its corner values (trilinear values are convex combinations), a box the
skin's prism grid tests (:func:`...field.majorant._skin.skin_cells`).  If D⁻ >
:data:`FOLD_MARGIN` on every (sub-)cell whose image may meet a prism, every point of the
skin has only preimages of positive Jacobian, and since Ω⁻¹ is the identity outside the
lattice (degree 1) it has exactly one: the deformed skin is the skin, unfolded (proved,
up to the float32 rounding of the bound, which the margin covers).  Otherwise
:class:`SkinFoldError` names the time, the place, the forces that move the particles and
the factor on the displacements (bisected on the same bound) that keeps the skin
fold-free.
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

#: Sub-cells per axis a lattice cell that fails the fold bound is split into.
REFINE = 4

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
    the height and normal of the nearest one: they move like the skin beside them (soft
    above the tips, stiff below the roots), so Ω⁻¹'s blend to the identity (where no
    particle is in reach) lies a cutoff beyond the skin instead of across it."""
    if len(nodes) == 0:
        return nodes, np.zeros(0), np.zeros((0, 3))
    grid = ParticleGrid(cutoff)
    f32 = lambda a: [np.ascontiguousarray(a[:, k], dtype=np.float32) for k in range(3)]
    pos, q = mi.Point3f(*f32(rest)), mi.Point3f(*f32(nodes))
    grid.build(pos, mi.Vector3f(mi.Float(height.astype(np.float32)), 0.0, 0.0))
    near, h = grid.nearest(q)
    grid.build(pos, mi.Vector3f(*f32(normal)))
    _, n = grid.nearest(q)
    near = np.array(near, dtype=bool)
    return (nodes[near], np.array(h.x, dtype=np.float64)[near],
            np.array(n, dtype=np.float64).T[near])


# -- the fold check of the deformed skin ------------------------------------------------
def fold_bound(baked, skin, scale=1.0):
    """Per cell of the baked lattice of Ω⁻¹ − id (:class:`~.baked.BakedInverse`), with
    the displacements scaled by ``scale``: (D⁻, the centre, whether Ω⁻¹ may map it into
    a prism of ``skin``), numpy arrays over the cells (sub-cells, see below) where D⁻ ≤
    :data:`FOLD_MARGIN`; the others are fold-free whatever they map to.

    Two stages: every cell, then the :data:`REFINE`³ sub-cells of the cells that failed
    (the trilinear function restricted to a sub-cell is trilinear in the values
    interpolated at its corners, so the same bound applies with intervals as many times
    narrower; Shepard's kernel makes Ω⁻¹ vary fast inside a cell, where one box of
    Jacobians over the whole cell is loose)."""
    nx, ny, nz = (int(x) for x in np.array(baked.dims).ravel())
    h = float(baked.used_pitch)
    cells = (nx - 1) * (ny - 1) * (nz - 1)
    none = np.zeros(0), np.zeros((0, 3)), np.zeros(0, dtype=bool)
    if cells <= 0:
        return none
    with dr.suspend_grad():
        # sizes and scales opaque: a new lattice (every time step) compiles nothing
        s = dr.opaque(mi.Float, float(scale))
        cx, cy = dr.opaque(mi.UInt32, nx - 1), dr.opaque(mi.UInt32, ny - 1)
        nxo, nyo = dr.opaque(mi.UInt32, nx), dr.opaque(mi.UInt32, ny)
        h, pad = dr.opaque(mi.Float, h), dr.opaque(mi.Float, 1e-4 * h)

        def corners_of(c):
            """Cell coordinates and the 8 scaled corner values of cells ``c``."""
            ix, rest = c % cx, c // cx
            iy, iz = rest % cy, rest // cy
            out = []
            for k in range(8):
                ox, oy, oz = k & 1, (k >> 1) & 1, (k >> 2) & 1
                i = (ix + ox) + nxo * ((iy + oy) + nyo * (iz + oz))
                out.append(dr.gather(mi.Vector3f, baked.values, i) * s)
            return mi.Vector3f(mi.Float(ix), mi.Float(iy), mi.Float(iz)), out

        index, corners = corners_of(dr.arange(mi.UInt32, cells))
        det = _det_lower(corners, h)
        failed = dr.compress(det <= FOLD_MARGIN)
        if dr.width(failed) == 0:
            return none
        # stage 2: the sub-cells of the failed cells
        k = REFINE
        lane = dr.arange(mi.UInt32, dr.width(failed) * k ** 3)
        parent = dr.gather(mi.UInt32, failed, lane // k ** 3)
        sub = lane % k ** 3
        frac = mi.Vector3f(mi.Float(sub % k), mi.Float((sub // k) % k), mi.Float(sub // (k * k)))
        index, parent_corners = corners_of(parent)
        sub_corners = []
        for j in range(8):
            f = (frac + mi.Vector3f(j & 1, (j >> 1) & 1, (j >> 2) & 1)) * (1.0 / k)
            sub_corners.append(_trilinear(parent_corners, f))
        det = _det_lower(sub_corners, h / k)
        bad = dr.compress(det <= FOLD_MARGIN)
        if dr.width(bad) == 0:
            return none
        pick = lambda x: dr.gather(type(x), x, bad)
        sub_corners = [pick(x) for x in sub_corners]
        d_lo, d_hi = sub_corners[0], sub_corners[0]
        for x in sub_corners[1:]:      # Ω⁻¹ maps the sub-cell into it + [d_lo, d_hi]
            d_lo, d_hi = dr.minimum(d_lo, x), dr.maximum(d_hi, x)
        cell_lo = mi.Point3f(baked.origin) + (pick(index) + pick(frac) * (1.0 / k)) * h
        meets, _ = skin_cells(skin, cell_lo + d_lo - pad, cell_lo + h / k + d_hi + pad)
        centre = cell_lo + 0.5 * h / k
        return (np.array(pick(det), dtype=np.float64), np.array(centre, dtype=np.float64).T,
                np.array(meets, dtype=bool))


def _trilinear(c, f):
    """The trilinear interpolation of corner values ``c`` (8, x-major bits) at ``f``."""
    out = mi.Vector3f(0.0)
    for j in range(8):
        w = ((f.x if j & 1 else 1.0 - f.x) * (f.y if j & 2 else 1.0 - f.y)
             * (f.z if j & 4 else 1.0 - f.z))
        out += w * c[j]
    return out


def _det_lower(corner, pitch):
    """Lower bound of det(I + J) over a cell of side ``pitch`` with corner values
    ``corner`` (module docstring): the better of interval arithmetic and the centred
    form over the entry intervals of J."""
    jac = {}
    for a in range(3):                         # ∂δ/∂x_a: the four edges along a
        bit = 1 << a
        diffs = [(corner[k | bit] - corner[k]) / pitch for k in range(8) if not k & bit]
        lo_v, hi_v = diffs[0], diffs[0]
        for d in diffs[1:]:
            lo_v, hi_v = dr.minimum(lo_v, d), dr.maximum(hi_v, d)
        for k in range(3):
            one = 1.0 if k == a else 0.0
            jac[k, a] = (lo_v[k] + one, hi_v[k] + one)
    return dr.maximum(_interval_det(jac), _centred_det(jac))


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


def _interval_det(m):
    """Lower end of det over the entry intervals m[k, a] = (lo, hi), interval arithmetic
    on the cofactor expansion along the first row."""
    minor = lambda i, j, k, l: _isub(_imul(m[1, i], m[2, j]), _imul(m[1, k], m[2, l]))
    return _isub(_iadd(_imul(m[0, 0], minor(1, 2, 2, 1)), _imul(m[0, 2], minor(0, 1, 1, 0))),
                 _imul(m[0, 1], minor(0, 2, 2, 0)))[0]


def _centred_det(m):
    """Lower bound of det over the entry intervals by the centred form: with M = A + E,
    A the midpoints and |Eₖₐ| ≤ rₖₐ, det is multilinear in the columns and |det(x, y, z)|
    ≤ |x||y||z| (Hadamard), so det M ≥ det A − (Πₐ(|aₐ| + |rₐ|) − Πₐ|aₐ|), aₐ, rₐ the
    columns of A and of the radii.  Much tighter than interval arithmetic when the
    intervals are narrow beside the entries."""
    mid = [[0.5 * (m[k, a][0] + m[k, a][1]) for a in range(3)] for k in range(3)]
    rad = [[0.5 * (m[k, a][1] - m[k, a][0]) for a in range(3)] for k in range(3)]
    col = lambda x, a: dr.sqrt(x[0][a] * x[0][a] + x[1][a] * x[1][a] + x[2][a] * x[2][a])
    det = (mid[0][0] * (mid[1][1] * mid[2][2] - mid[1][2] * mid[2][1])
           - mid[0][1] * (mid[1][0] * mid[2][2] - mid[1][2] * mid[2][0])
           + mid[0][2] * (mid[1][0] * mid[2][1] - mid[1][1] * mid[2][0]))
    a = [col(mid, k) for k in range(3)]
    r = [col(rad, k) for k in range(3)]
    return det - ((a[0] + r[0]) * (a[1] + r[1]) * (a[2] + r[2]) - a[0] * a[1] * a[2])


def _imul(a, b):
    p = (a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1])
    return (dr.minimum(dr.minimum(p[0], p[1]), dr.minimum(p[2], p[3])),
            dr.maximum(dr.maximum(p[0], p[1]), dr.maximum(p[2], p[3])))


def _iadd(a, b):
    return a[0] + b[0], a[1] + b[1]


def _isub(a, b):
    return a[0] - b[1], a[1] - b[0]
