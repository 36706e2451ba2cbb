r"""The majorant grid: per-cell proved upper bounds μ̄ of σt, and tracking through it.

Build (:func:`build_majorant_grid`): the field's bounding box (:meth:`Field.bbox`, the
proved support of W > 0) is cut into cells, ``resolution`` along its longest axis; each
cell into k³ sub-boxes (k from a fixed evaluation budget, so a coarse grid still bounds
the noise finely); :func:`._bounds.w_upper` bounds W on every sub-box in one Dr.Jit
kernel over all of them (after one kernel over the cells for a mesh boundary's outside
test, :mod:`._outside`, or a texel skin's prism test, :mod:`._skin`, and one over the
whole cells: only those it leaves positive are cut into sub-boxes), a block max gives the cell's W⁺ (then, on the cells left positive with no point of W > 0 found, rounds of
branch and bound: :func:`_refine`) and, every profile being
non-decreasing in W, μ̄ = density·profile(W⁺) ≥ σt on the whole cell (a separate, cheap
step: :class:`WUpperGrid`).  Outside the box σt = 0 and so is the grid.

Traversal (:meth:`MajorantGrid.sample_distance`, :meth:`MajorantGrid.optical_depth`):
``drjit.dda`` walks the cells a ray segment crosses; μ̄ is constant per cell, so the
optical depth ∫μ̄ ds is a sum of μ̄ᵢ·Δsᵢ and the free-flight distance for a target
depth τ is found in closed form inside the cell where the sum passes τ.
"""

from __future__ import annotations

import math

import drjit as dr
from drjit.dda import dda
import mitsuba as mi
import numpy as np

from ...numerics import opaque_point, opaque_vector, owned
from ..profile import density_profile
from ._bounds import bounds_for, w_upper
from ._outside import MAX_CLUSTERS

#: Sub-box evaluations one build may spend (cells × k³), counted over all cells (k does
#: not depend on how many the cell screen keeps): about 2 s on 2 CPU cores for the
#: teapot's Perlin bounds, unscreened.
BUDGET = 1 << 22
#: Rounds of :func:`_refine` (branch and bound on the cells the sub-boxes leave positive
#: with no witness of W > 0 inside).
REFINE_LEVELS = 2
#: Most children (boxes bounded) one round of :func:`_refine` may have: a round past it
#: is skipped.  On the paper's teapot (64³) round 1 has 0.79 M children and takes
#: positive cells 7977 → 7138 (the warm render 7.0 → 5.4 CPU s, loaded machine); round 2
#: would have 2.1 M, for 7138 → 6771 cells (Σμ̄ −5 %, the render ~0.2 s faster) at
#: +2.4 CPU s of build, which a still frame or an animation rebuilding its grid every
#: frame does not earn back.
REFINE_BUDGET = 1 << 20
#: Most voxels of a mesh's distance grids (:mod:`._outside`) asked for by the refinement
#: (the cells' own may have :data:`._outside.MAX_VOXELS`): the grids at the children's
#: scale took the paper's teapot's 16 M-voxel transforms, 3.4 of its build's 6.5 CPU s,
#: for 6771 → 6521 positive cells; at 2 M the cells' grids (3.5 and 4.1 M voxels) serve,
#: and at 4 M a 2.3 M-voxel lattice grid was built for 3 more cells proved empty (7138 →
#: 7135).  A coarse grid (24³ on the teapot) still gets finer grids: 745 → 631 positive
#: cells after two rounds (569 with 16 M voxels).
REFINE_VOXELS = 1 << 21
#: Most sub-boxes per cell axis.
MAX_SUBDIVISION = 16
#: Largest ``resolution`` accepted.
MAX_RESOLUTION = 256
#: Most tentative collisions :meth:`MajorantGrid.track` visits on one ray before it
#: gives up (media are refused above an optical depth of 1e6: a walk that gets here is
#: stuck, and ends as if it had not collided).
MAX_COLLISIONS = 10_000_000
#: Relative margin on μ̄ (rounding of the profile, e.g. exp(e·log W) of ``power``).
REL_MARGIN = 1e-4
#: The share of tentative collisions that must fall in sub-boxes proved empty (μ̄-weighted
#: share of the marked sub-boxes, :meth:`WUpperGrid.empty_share`) for
#: :meth:`MajorantGrid.track` to test them (:attr:`MajorantGrid.skip_empty`).  The test
#: adds loop state and a masked draw to every cell step of the walk, and pays only where
#: it saves enough field evaluations: measured (issue 17) on the paper's teapot, share
#: 0.17, the bits made the warm render 1.14–1.16× faster; on the cotton torus, share
#: 0.047, they made it 15–25 % slower (96×96, 16 spp, five alternating pairs).  The other
#: shipped scenes' shares: moss ground 0.062, fur ball 0.030, fuzzy ball 0.001.
EMPTY_MIN_SHARE = 0.1


def build_majorant_grid(field, resolution: int, density, profile: str, exponent=None,
                        noise_of=None, budget: int = BUDGET) -> "MajorantGrid":
    """A :class:`MajorantGrid` of ``field`` (a Field or a BlendField) with σt =
    density·profile(W).  ``noise_of(field) -> SolidNoise | None`` gives the noise of a
    field's perturbation when it has a proved Lipschitz bound (else Φ is only bounded by
    [−1, 1]).  Top level only: it evaluates."""
    return build_w_upper(field, resolution, noise_of, budget).majorant(density, profile,
                                                                       exponent)


class WUpperGrid:
    """W⁺ per cell (the part of a majorant grid that depends on the field's geometry and
    perturbation); :meth:`majorant` applies density and profile, a cheap kernel, so a new
    density or exponent does not rebuild it.

    A plain class on purpose (like :class:`MajorantGrid`): Dr.Jit traverses dataclasses,
    and a medium is part of an integrator loop's state, so a dataclass here would make
    the per-cell array a loop variable (a loop of the grid's size)."""

    def __init__(self, w, resolution, bbox_min, bbox_max, subdivision, empty=None):
        self.w = w                      # mi.Float, W⁺ per cell, (iz·ny + iy)·nx + ix
        self.empty = empty              # mi.UInt32 bits: sub-boxes proved W ≤ 0, or None
        self.resolution = resolution    # (nx, ny, nz)
        self.bbox_min = bbox_min
        self.bbox_max = bbox_max
        self.subdivision = subdivision  # k
        self.ranges = None              # {name: (low, high)} it was proved over, or None
        self.marked = None              # mi.Float per cell: its share of marked sub-boxes

    def empty_share(self, mu) -> float:
        """The μ̄-weighted share of the sub-boxes proved empty, Σ μ̄·marked / Σ μ̄ over
        the cells: the share of a walk's tentative collisions that fall in them, for
        rays that cross the cells alike (0 without bits)."""
        if self.empty is None or self.marked is None:
            return 0.0
        total = float(dr.sum(mu)[0]) if dr.width(mu) else 0.0
        return float(dr.sum(mu * self.marked)[0]) / total if total > 0 else 0.0

    def majorant(self, density, profile: str, exponent=None) -> "MajorantGrid":
        """μ̄ = density·profile(W⁺) (profiles are non-decreasing in W); the walk tests
        the empty sub-boxes where their share reaches :data:`EMPTY_MIN_SHARE`."""
        with dr.suspend_grad():
            e = dr.detach(exponent) if exponent is not None else None
            mu = mi.Float(dr.detach(density)) * density_profile(profile, self.w, e)
            mu = dr.maximum(mu * (1.0 + REL_MARGIN), 0.0)
            dr.eval(mu)
            share = self.empty_share(mu)
        nx, ny, nz = self.resolution
        grid = MajorantGrid(mi.TensorXf(mu, shape=(nz, ny, nx)), self.bbox_min,
                            self.bbox_max, self.subdivision, self.empty)
        grid.empty_share = share
        grid.skip_empty = share >= EMPTY_MIN_SHARE
        return grid


def build_w_upper(field, resolution: int, noise_of=None, budget: int = BUDGET,
                  ranges=None, refine: int = REFINE_LEVELS,
                  screen: bool = True) -> WUpperGrid:
    """W⁺ of ``field`` on every cell: the bounds of :mod:`._bounds` on k³ sub-boxes per
    cell, all at once in one kernel, and their block maximum.

    ``ranges`` ({name: (low, high)}, names from :func:`._bounds.interval_params`): a grid
    proved for every value of those parameters in their intervals (a fit's box around
    its current values, :meth:`~mi_hypertex.plugins.medium.FieldMedium.majorant_grid`);
    its cells span the support at the largest α of the interval.  ``refine``: levels of
    :func:`_refine` (0: none).  ``screen``: bound each whole cell first and evaluate the
    sub-boxes of the cells left positive only (:func:`_sub_boxes`; on the paper's teapot
    7977 of 63 488 cells, the sub-box kernel 2.0 → 0.3 s)."""
    if isinstance(resolution, bool) or not isinstance(resolution, int) \
            or not 1 <= resolution <= MAX_RESOLUTION:
        raise ValueError(f"majorant grid: 'resolution' must be an integer in "
                         f"[1, {MAX_RESOLUTION}], got {resolution!r}")
    if dr.flag(dr.JitFlag.SymbolicScope):
        raise RuntimeError("majorant grid: cannot be built inside a symbolic loop or call; "
                           "call medium.majorant_grid() before the integrator's loop")
    noise_of = noise_of or (lambda f: None)
    if ranges and "alpha" in ranges:
        box = field.bbox(alpha=float(np.max(ranges["alpha"][1])))
    else:
        box = field.bbox()
    lo, hi = (np.asarray(a, dtype=np.float64) for a in box)
    ext = np.maximum(hi - lo, 1e-12)
    n = [max(1, math.ceil(resolution * e / ext.max() - 1e-6)) for e in ext]
    cells = n[0] * n[1] * n[2]
    k = int(max(1, min(MAX_SUBDIVISION, math.floor((budget / cells) ** (1 / 3) + 1e-9))))
    k3 = k ** 3
    bounds = bounds_for(field, noise_of, ranges)
    box_lo = opaque_point(lo)
    with dr.suspend_grad():
        j = dr.arange(mi.UInt32, cells)
        size = opaque_vector(ext / np.array(n))
        c_lo = box_lo + mi.Vector3f(mi.Float(j % n[0]), mi.Float((j // n[0]) % n[1]),
                                    mi.Float(j // (n[0] * n[1]))) * size
        c_lo, c_hi = c_lo - 1e-4 * size, c_lo + size * (1 + 1e-4)
        if any(b.outside_mode == "mesh" or b.skin is not None for b in bounds):
            clusters = int(np.clip((1 << 27) // cells, 64, MAX_CLUSTERS))
            for b in bounds:
                b.prepare(c_lo, c_hi, clusters)
        w_cell = np.array(w_upper(bounds, c_lo, c_hi, j), dtype=np.float32)
        w, w_sub = _sub_boxes(bounds, w_cell, n, k, box_lo, ext, screen)
        empty = w_sub <= 0                                  # per sub-box, cell-major
        if refine:
            w = _refine(field, bounds, w, w_sub, n, k, lo, ext / (np.array(n) * k),
                        min(budget, REFINE_BUDGET),
                        refine, empty)
    w = w if refine else owned(mi.Float, w)
    grid = WUpperGrid(w, tuple(n), lo, hi, k, _pack_bits(empty))
    grid.marked = owned(mi.Float, empty.reshape(cells, k3).mean(axis=1).astype(np.float32))
    grid.ranges = None if not ranges else {k_: tuple(np.array(x, np.float64) for x in v)
                                           for k_, v in ranges.items()}
    return grid


def _sub_boxes(bounds, w_cell, n, k, box_lo, ext, screen=True):
    """(W⁺ per cell, W⁺ per sub-box), numpy float32, the sub-boxes cell-major: the bounds
    on the k³ sub-boxes of every cell, in one kernel, and their block maximum.
    ``screen``: only cells whose own bound ``w_cell`` (the same bounds on the whole
    cell) is > 0 are cut into sub-boxes; a cell with W⁺ ≤ 0 keeps that value, on it and
    on each of its sub-boxes (they lie inside it, so it bounds them too).  Where a cell
    is cut, its values are those the unscreened kernel gives (the same lanes' arithmetic,
    gathered by cell index)."""
    cells, k3 = len(w_cell), k ** 3
    kept = np.nonzero(w_cell > 0)[0] if screen else np.arange(cells)
    w = w_cell.copy()
    w_sub = np.repeat(w_cell, k3)
    if len(kept):
        i = dr.arange(mi.UInt32, len(kept) * k3)
        cell = dr.gather(mi.UInt32, owned(mi.UInt32, kept.astype(np.uint32)), i // k3)
        sub = i % k3
        nx, ny = dr.opaque(mi.UInt32, n[0]), dr.opaque(mi.UInt32, n[1])
        ix, rest = cell % nx, cell // nx
        iy, iz = rest % ny, rest // ny
        sx, sy, sz = sub % k, (sub // k) % k, sub // (k * k)
        h = opaque_vector(ext / (np.array(n) * k))
        corner = mi.Vector3f(mi.Float(ix * k + sx), mi.Float(iy * k + sy),
                             mi.Float(iz * k + sz))
        lo_s = box_lo + corner * h
        pad = 1e-4 * h                       # sub-boxes overlap by rounding's width
        ws = w_upper(bounds, lo_s - pad, lo_s + h + pad, cell)
        wk = dr.block_reduce(dr.ReduceOp.Max, ws, k3) if k3 > 1 else mi.Float(ws)
        dr.eval(wk, ws)
        w[kept] = np.array(wk, dtype=np.float32)
        w_sub.reshape(cells, k3)[kept] = np.array(ws, dtype=np.float32).reshape(-1, k3)
    return w, w_sub


def _refine(field, bounds, w, w_sub, n, k, box_lo, h, budget, levels, empty=None):
    """W⁺ per cell after up to ``levels`` rounds of branch and bound on the cells
    the sub-boxes left positive: a cell whose W⁺ > 0 and where W at no positive
    sub-box's centre is > 0 (so it may be empty in fact: nothing witnesses σt > 0 there)
    has each positive sub-box cut into 2³ children, bounded again (:func:`._bounds.w_upper`
    is sound on any box, and a finer box bounds the noise, GP and the shrink certificate
    more tightly); the cell's W⁺ is then the max over its sub-boxes of W⁺ ≤ 0 and the
    children, and the smaller of that and the previous value (both bound W on the whole
    cell).  A round is skipped when its children would exceed ``budget``.  Top level
    (evaluates); index bookkeeping in numpy, the bounds in one kernel per round.
    ``empty`` (bool per sub-box, cell-major, updated in place): a positive sub-box all of
    whose descendants end up with W⁺ ≤ 0 is proved empty too.  A mesh's distance grids are
    asked at the children's scale but within :data:`REFINE_VOXELS` (:mod:`._outside`:
    a grid at most one step coarser than asked serves, so the cells' grids do where the
    cap binds)."""
    nx, ny, _ = n
    k3 = k ** 3
    w_cell = np.array(w, dtype=np.float32)
    ws = np.array(w_sub, dtype=np.float32)
    # the positive sub-boxes: integer corner (in units of h) and cell
    idx = np.nonzero(ws > 0)[0]
    root = idx                           # the sub-box each refined box descends from
    open_roots = np.zeros(len(ws), dtype=bool)    # positive boxes left below a sub-box
    cell = idx // k3
    sub = idx % k3
    ix, rest = cell % nx, cell // nx
    iy, iz = rest % ny, rest // ny
    coord = np.stack([ix * k + sub % k, iy * k + (sub // k) % k, iz * k + sub // (k * k)], 1)
    # the best W⁺ of each cell over what is not refined further: its sub-boxes' W⁺ ≤ 0
    rest_max = np.full(len(w_cell), -np.inf, dtype=np.float32)
    np.maximum.at(rest_max, np.arange(len(ws)) // k3, np.where(ws > 0, -np.inf, ws))
    scale = np.asarray(h, dtype=np.float64)
    per_box = any(b.outside_mode == "mesh" or b.skin is not None for b in bounds)
    # (prepare() hands a mesh's shrink grid to the field's one-point outside test: the
    # renders keep the cells' one, a finer grid only costs them memory traffic)
    fields = [getattr(getattr(b, "inner", b), "field", None) for b in bounds]
    kept = [(f, f.outside) for f in fields if hasattr(f, "outside")]
    for _ in range(levels):
        if len(cell) == 0:
            break
        # witnesses: W > 0 at a positive box's centre proves the cell not empty
        centre = box_lo + (coord + 0.5) * scale
        wc = np.array(field.w(_point3(centre)), dtype=np.float32)
        witnessed = np.zeros(len(w_cell), dtype=bool)
        witnessed[cell[wc > 0]] = True
        keep = ~witnessed[cell]
        open_roots[root[~keep]] = True
        cell, coord, root = cell[keep], coord[keep], root[keep]
        if len(cell) == 0 or 8 * len(cell) > budget:
            break
        # children: 2³ per positive box, half the edge
        offs = np.array([[a, b, c] for c in (0, 1) for b in (0, 1) for a in (0, 1)])
        coord = (2 * coord[:, None, :] + offs[None]).reshape(-1, 3)
        cell = np.repeat(cell, 8)
        root = np.repeat(root, 8)
        scale = scale / 2
        lo_c = box_lo + coord * scale
        pad = 1e-4 * scale
        b_lo, b_hi = _point3(lo_c - pad), _point3(lo_c + scale + pad)
        with dr.suspend_grad():
            if per_box:      # the per-cell work (outside test, prisms) on the children
                clusters = int(np.clip((1 << 27) // len(cell), 64, MAX_CLUSTERS))
                for b in bounds:
                    b.prepare(b_lo, b_hi, clusters, REFINE_VOXELS)
                index = dr.arange(mi.UInt32, len(cell))
            else:
                index = owned(mi.UInt32, cell.astype(np.uint32))
            wk = np.array(w_upper(bounds, b_lo, b_hi, index), dtype=np.float32)
        refined = np.unique(cell)
        new = rest_max.copy()
        np.maximum.at(new, cell, wk)
        w_cell[refined] = np.minimum(w_cell[refined], new[refined])
        # the children left positive carry on; the others join their cell's rest
        np.maximum.at(rest_max, cell[wk <= 0], wk[wk <= 0])
        cell, coord, root = cell[wk > 0], coord[wk > 0], root[wk > 0]
    open_roots[root] = True              # positive boxes left (or never refined)
    if empty is not None:
        empty[idx] = ~open_roots[idx]
    for f, outside in kept:
        f.outside = outside
    return owned(mi.Float, w_cell)


def _pack_bits(flags):
    """Bools as mi.UInt32 words, bit i of the array in word i >> 5 at bit i & 31."""
    packed = np.packbits(np.asarray(flags, dtype=bool), bitorder="little")
    packed = np.concatenate([packed, np.zeros(-len(packed) % 4, dtype=np.uint8)])
    return owned(mi.UInt32, packed.view("<u4"))


def _point3(a):
    a = np.asarray(a, dtype=np.float32)
    return mi.Point3f(*(owned(mi.Float, a[:, j]) for j in range(3)))


class MajorantGrid:
    r"""Piecewise-constant upper bounds μ̄ ≥ σt on a regular grid over a medium's bounds.

    - :attr:`values`: mi.TensorXf of shape (nz, ny, nx) (Dr.Jit's texture/DDA order:
      cell (ix, iy, iz) is ``values[iz, iy, ix]``, flat index (iz·ny + iy)·nx + ix);
    - :attr:`bbox_min`, :attr:`bbox_max`: the world-space box (opaque mi.Point3f), cut
      into nx × ny × nz equal cells; μ̄ = 0 outside it;
    - :attr:`resolution` (nx, ny, nz), :attr:`subdivision` (k: sub-boxes per cell axis
      the bounds were evaluated on).

    Usage inside an integrator (the grid is built at top level, before any loop)::

        grid = medium.majorant_grid()                 # None when disabled
        tau = -dr.log(1 - sampler.next_1d())
        t, mu_bar, collided = grid.sample_distance(ray.o, ray.d, mint, maxt, tau, active)
        # collided: a tentative collision at ray(t), real with probability
        # σt(ray(t)) / mu_bar (delta tracking) or weight *= 1 − σt/mu_bar (ratio
        # tracking); then continue with mint = t.  Not collided: t = maxt.

    ``tests/reference_tracking.py`` writes both loops out (the tests' reference trackers);
    :mod:`mi_hypertex.tracking` is the integrator's.
    """

    def __init__(self, values, bbox_min, bbox_max, subdivision=1, empty=None):
        self.values = values                                   # TensorXf (nz, ny, nx)
        # bits of the sub-boxes (k³ per cell, cell-major, x fastest in both) proved to
        # hold W ≤ 0, so σt = 0 exactly: track() passes its collisions there by, where
        # skip_empty (WUpperGrid.majorant: where they are a large enough share)
        self.empty = empty
        self.skip_empty = empty is not None
        self.empty_share = None            # μ̄-weighted share of the bits (majorant())
        nz, ny, nx = values.shape
        self.resolution = (nx, ny, nz)                         # cells per axis, XYZ
        self.subdivision = subdivision                         # sub-boxes per cell axis
        self.bbox_arrays = (np.array(bbox_min, dtype=np.float64),
                            np.array(bbox_max, dtype=np.float64))
        lo, hi = self.bbox_arrays
        self.bbox_min = opaque_point(lo)   # world box
        self.bbox_max = opaque_point(hi)
        size = (hi - lo) / np.array(self.resolution)
        self._cell = opaque_vector(size)   # cell size
        self._inv_cell = opaque_vector(1.0 / size)
        self._res = dr.opaque(dr.uint32_array_t(mi.Vector3f), [nz, ny, nx])  # ZYX
        self._nx, self._ny = dr.opaque(mi.UInt32, nx), dr.opaque(mi.UInt32, ny)
        self._max = float(np.max(np.array(values.array)))     # global majorant

    # -- queries ---------------------------------------------------------------------
    def max_value(self) -> float:
        """The largest μ̄: a global majorant, never above the medium's ``density``."""
        return self._max

    def lookup(self, p, active=True):
        """μ̄ at world points ``p`` (mi.Float), 0 outside the box."""
        with dr.suspend_grad():
            p = mi.Point3f(dr.detach(p))
            inside = mi.Bool(active) & dr.all((p >= self.bbox_min) & (p <= self.bbox_max))
            rel = (p - self.bbox_min) * self._inv_cell
            top = mi.Vector3i(self.resolution) - 1
            idx = dr.clip(mi.Vector3i(dr.floor(rel)), 0, top)
            flat = mi.UInt32((idx.z * self._ny + idx.y) * self._nx + idx.x)
            return dr.select(inside, dr.gather(mi.Float, self.values.array, flat, inside), 0.0)

    def sample_distance(self, o, d, mint, maxt, tau, active=True, with_depth=False):
        """(t, μ̄, collided): the first t ≥ ``mint`` with ∫_mint^t μ̄(o + s·d)·|d| ds = τ,
        μ̄ there, and whether that t is ≤ ``maxt``.  Where the depth over [mint, maxt]
        stays below τ: t = maxt, μ̄ = 0, collided = False.  ``d`` need not be unit; t is
        the ray parameter.  Works at top level and inside symbolic loops, gradients
        suspended.  ``with_depth``: also the optical depth ∫_mint^t μ̄ (τ at a collision,
        that of [mint, maxt] otherwise), as a fourth value."""
        acc, t, mu, hit = self._walk(o, d, mint, maxt, tau, active, stop=True)
        out = dr.select(hit, t, mi.Float(maxt)), dr.select(hit, mu, 0.0), hit
        if with_depth:
            out += (dr.select(hit, dr.detach(mi.Float(tau)), acc),)
        return out

    def optical_depth(self, o, d, mint, maxt, active=True):
        """∫_mint^maxt μ̄(o + s·d)·|d| ds (mi.Float), e.g. for ratio-tracking weights."""
        return self._walk(o, d, mint, maxt, None, active, stop=False)[0]

    def track(self, o, d, mint, maxt, tau, collide, state, active=True, redraw=None):
        """Every tentative collision of [``mint``, ``maxt``] in one loop: where the
        optical depth ∫μ̄ since the last collision (or ``mint``) reaches ``tau``,
        ``collide(state, t, μ̄, lanes) -> (state, τ', stop)`` is called, and the
        tracking goes on from t towards the next depth τ' unless ``stop``.  Returns
        (state, t of the stop, stopped); t = ``maxt`` where it did not stop.  Gradients
        suspended; inside symbolic loops too.

        One iteration per collision: a walk over the cells from the last collision to
        the next (:meth:`_advance`), then ``collide`` — the field evaluation, the cost —
        on every lane that found one, together.  (Calling ``collide`` from inside the
        walk's per-cell visit, as a first version did, ran it in as many rounds as a SIMD
        packet's lanes had collisions in *different* cells, each with few lanes active:
        the cotton torus rendered in 0.78 against 0.56 CPU s this way, the moss ground
        in 0.66 against 0.51 s, issue 17 §1.)  The walk keeps its cell in the loop
        state: the next walk starts in the cell of the collision (a ``drjit.dda`` walk
        per collision, as :meth:`sample_distance` does, set the ray up in grid space
        and found the start cell again each time); the same estimator (the depths are
        memoryless, and the cells crossed are the same).

        ``redraw(state, lanes) -> (state, τ')``: the next depth after a tentative
        collision that falls in a sub-box proved empty (:attr:`empty`: W⁺ ≤ 0 there, so
        σt = 0 exactly and the collision is null for every profile), drawn inside the
        walk instead of calling ``collide`` — no field evaluation, and no round of the
        outer loop for the packet.  The same estimator: delta tracking continues after
        a null collision with a fresh depth, ratio tracking multiplies by 1 − 0/μ̄ = 1."""
        with dr.suspend_grad():
            o, d = mi.Vector3f(dr.detach(o)), mi.Vector3f(dr.detach(d))
            mint, maxt = mi.Float(dr.detach(mint)), mi.Float(dr.detach(maxt))
            walk = _CellWalk(self, o, d, mint, maxt, redraw)
            active = mi.Bool(active) & walk.valid

            def cond(user, tau, t0, cell, t_stop, stopped, count, lanes):
                return lanes

            def body(user, tau, t0, cell, t_stop, stopped, count, lanes):
                t, mu, hit, cell, user = walk.advance(cell, t0, tau, lanes, user)
                hit &= lanes
                user, tau_next, stop = collide(user, t, mu, hit)
                stop = hit & stop
                stopped |= stop
                t_stop = dr.select(stop, t, t_stop)
                going = hit & ~stop
                t0 = dr.select(going, t, t0)
                tau = dr.select(going, tau_next, tau)
                count += 1
                return (user, tau, t0, cell, t_stop, stopped, count,
                        going & (count < MAX_COLLISIONS))

            state, _, _, _, t_stop, stopped, _, _ = dr.while_loop(
                (state, mi.Float(dr.detach(tau)), walk.t_start, walk.start_cell(),
                 mi.Float(maxt), mi.Bool(False), mi.UInt32(0), mi.Bool(active)),
                cond, body, label="majorant_grid_track")
            return state, t_stop, stopped

    # -- the DDA walk ----------------------------------------------------------------
    def _walk(self, o, d, mint, maxt, tau, active, stop):
        with dr.suspend_grad():
            o, d, mint, maxt, active, norm_d, start, cell_span = self._ray(o, d, mint,
                                                                           maxt, active)
            tau = mi.Float(dr.detach(tau)) if stop else mi.Float(dr.inf)

            def visit(state, index, p_in, p_out, act):
                acc, t, mu_hit, hit = state
                mu, t_in, t_out = cell_span(index, p_in, p_out, act)
                depth = mu * dr.maximum(t_out - t_in, 0.0) * norm_d
                new = act & (mu > 0) & (acc + depth >= tau)
                t_new = dr.minimum(t_in + (tau - acc) * dr.rcp(dr.select(new, mu, 1.0))
                                   / norm_d, t_out)
                t = dr.select(new, dr.maximum(t_new, t_in), t)
                mu_hit = dr.select(new, mu, mu_hit)
                acc = dr.select(act & ~new, acc + depth, acc)
                return (acc, t, mu_hit, hit | new), ~new

            state = (mi.Float(0.0), mi.Float(maxt), mi.Float(0.0), mi.Bool(False))
            return dda(start, d, maxt - mint, self._res, mi.Vector3f(self.bbox_min),
                       mi.Vector3f(self.bbox_max), visit, state, active)

    def _ray(self, o, d, mint, maxt, active):
        """What both DDA walks start from (detached): (o, d, mint, maxt, active, |d|, the
        point at ``mint``, ``cell_span(index, p_in, p_out, act) -> (μ̄, t_in, t_out)`` of
        the cell ``index`` (ZYX) the walk visits, in the ray's t)."""
        o, d = mi.Vector3f(dr.detach(o)), mi.Vector3f(dr.detach(d))
        mint, maxt = mi.Float(dr.detach(mint)), mi.Float(dr.detach(maxt))
        active = mi.Bool(active) & (maxt > mint)
        dd = dr.squared_norm(d)
        inv_dd = dr.rcp(dr.select(dd > 0, dd, 1.0))
        start = dr.fma(d, mint, o)
        lo, cell = mi.Vector3f(self.bbox_min), self._cell
        values, nx, ny = self.values.array, self._nx, self._ny

        def cell_span(index, p_in, p_out, act):
            flat = (index[0] * ny + index[1]) * nx + index[2]
            mu = dr.gather(mi.Float, values, flat, act)
            base = mi.Vector3f(mi.Float(index[2]), mi.Float(index[1]), mi.Float(index[0]))
            t_in = mint + dr.dot(dr.fma(base + p_in, cell, lo) - start, d) * inv_dd
            t_out = mint + dr.dot(dr.fma(base + p_out, cell, lo) - start, d) * inv_dd
            return mu, t_in, t_out
        return o, d, mint, maxt, active, dr.sqrt(dd), start, cell_span

    @property
    def nbytes(self) -> int:
        """Memory of the values (float32)."""
        nx, ny, nz = self.resolution
        return 4 * nx * ny * nz

    def __repr__(self):
        lo, hi = self.bbox_arrays
        nx, ny, nz = self.resolution
        return (f"MajorantGrid[\n  resolution = {nx} x {ny} x {nz} (values[z, y, x]),\n"
                f"  subdivision = {self.subdivision},\n  bbox = [{lo.tolist()}, "
                f"{hi.tolist()}],\n  max = {self._max:g}\n]")


class _CellWalk:
    r"""The cells a ray segment crosses, walked in pieces that keep their place:
    :meth:`advance` goes from (cell, t) to the first t' where ∫_t^{t'} μ̄ reaches τ and
    returns the cell it stopped in, so the next piece starts there
    (:meth:`MajorantGrid.track`).  Grid coordinates g = (p − lo)/cell size, ray
    g(t) = g₀ + t·d_g; a cell's exit along axis i is where g_i reaches its upper
    (d_g,i > 0) or lower face, computed from the cell index each time (no running sums
    to drift); the segment is [max(mint, grid entry), min(maxt, grid exit)]."""

    def __init__(self, grid, o, d, mint, maxt, redraw=None):
        inv = grid._inv_cell
        self.o, self.d, self.lo = o, d, mi.Vector3f(grid.bbox_min)
        # sub-boxes proved empty (MajorantGrid.empty), passed by with a new depth
        self.redraw = redraw if grid.empty is not None and grid.skip_empty else None
        self.empty, self.k = grid.empty, grid.subdivision
        self.inv_sub = inv * grid.subdivision
        self.values, self.nx, self.ny = grid.values.array, grid._nx, grid._ny
        # the cell counts stay literals, deliberately: they follow the field's bounds
        # (alpha, a skin's span), so a new count traces a new kernel, but as opaque
        # values the walk ran 10-15 % slower (fur ball 0.216 -> 0.252 CPU s, cotton torus
        # 0.270 -> 0.297, fastest of 10-12 in one process; notes/firstrender.md)
        self.res = mi.Vector3i(grid.resolution)
        res_f = mi.Vector3f(grid.resolution)
        self.g0 = (o - mi.Vector3f(grid.bbox_min)) * inv
        self.dg = d * inv
        self.norm_d = dr.norm(d)
        flat = self.dg == 0.0
        self.rcp = dr.rcp(dr.select(flat, 1.0, self.dg))
        self.up = self.dg > 0.0
        self.flat = flat
        # the slab test of the grid's box, in grid coordinates [0, res]
        t_a = (0.0 - self.g0) * self.rcp
        t_b = (res_f - self.g0) * self.rcp
        inside = (self.g0 >= 0.0) & (self.g0 <= res_f)
        near = dr.select(flat, dr.select(inside, -dr.inf, dr.inf), dr.minimum(t_a, t_b))
        far = dr.select(flat, dr.select(inside, dr.inf, -dr.inf), dr.maximum(t_a, t_b))
        self.t_start = dr.maximum(mint, dr.max(near))
        self.t_end = dr.minimum(maxt, dr.min(far))
        self.valid = self.t_end > self.t_start

    def start_cell(self):
        g = dr.fma(self.dg, self.t_start, self.g0)
        return dr.clip(mi.Vector3i(dr.floor(g)), 0, self.res - 1)

    def advance(self, cell, t, tau, active, user=None):
        """(t', μ̄ at t', collided, cell of t', user) from ``cell`` (Vector3i, XYZ) at
        ``t``: t' where the optical depth since t reaches ``tau`` (collided), else the
        segment's end (not collided).  With ``redraw``, a collision in an empty sub-box
        draws a new depth (``redraw(user, lanes)``) and the walk goes on from there."""
        g0, rcp, up, flat = self.g0, self.rcp, self.up, self.flat
        res, values, nx, ny, t_end = self.res, self.values, self.nx, self.ny, self.t_end
        norm_d = self.norm_d
        tau = mi.Float(tau)

        redraw = self.redraw

        def cond(acc, t, cell, mu_hit, hit, act, tau, user):
            return act

        def body(acc, t, cell, mu_hit, hit, act, tau, user):
            flat_i = mi.UInt32((cell.z * ny + cell.y) * nx + cell.x)
            mu = dr.gather(mi.Float, values, flat_i, act)
            face = mi.Vector3f(cell + dr.select(up, 1, 0))
            t_face = dr.select(flat, dr.inf, (face - g0) * rcp)
            t_next = dr.min(t_face)
            t_out = dr.minimum(t_next, t_end)
            depth = mu * dr.maximum(t_out - t, 0.0) * norm_d
            new = act & (mu > 0.0) & (acc + depth >= tau)
            t_hit = dr.minimum(t + (tau - acc) * dr.rcp(dr.select(new, mu, 1.0) * norm_d),
                               t_out)
            going = act & ~new
            t_hit = dr.maximum(t_hit, t)
            skip = mi.Bool(False)
            if redraw is not None:                 # σt = 0 there: a null collision
                skip = new & self._in_empty(t_hit, new)
                user, tau_new = redraw(user, skip)
                tau = dr.select(skip, tau_new, tau)
                new &= ~skip
            t_new = dr.select(new | skip, t_hit, dr.select(going, dr.maximum(t_out, t), t))
            mu_hit = dr.select(new, mu, mu_hit)
            acc = dr.select(going, acc + depth, dr.select(skip, 0.0, acc))
            cross = going & (t_face == t_next)
            cell = dr.select(cross, cell + dr.select(up, 1, -1), cell)
            inside = dr.all((cell >= 0) & (cell < res))
            return (acc, t_new, cell, mu_hit, hit | new,
                    skip | (going & inside & (t_next < t_end)), tau, user)

        _, t, cell, mu, hit, _, _, user = dr.while_loop(
            (mi.Float(0.0), mi.Float(t), mi.Vector3i(cell), mi.Float(0.0), mi.Bool(False),
             mi.Bool(active), tau, user), cond, body, label="majorant_grid_cells")
        return dr.select(hit, t, t_end), dr.select(hit, mu, 0.0), hit, cell, user

    def _in_empty(self, t, active):
        """Whether the world point o + t·d (as the field sees it) lies in a sub-box
        proved empty; the sub-box from the point itself, not from the walk's cell (the
        build padded each sub-box by 10⁻⁴ of its edge, above this rounding)."""
        k = self.k
        p = dr.fma(self.d, t, self.o)
        gs = mi.Vector3i(dr.floor((p - self.lo) * self.inv_sub))
        inside = mi.Bool(active) & dr.all((gs >= 0) & (gs < self.res * k))
        c = gs // k
        sub = gs - c * k
        cell_i = (c.z * self.ny + c.y) * self.nx + c.x
        bit = mi.UInt32(cell_i) * (k * k * k) + mi.UInt32((sub.z * k + sub.y) * k + sub.x)
        word = dr.gather(mi.UInt32, self.empty, bit >> 5, inside)
        return inside & (((word >> (bit & 31)) & 1) != 0)
