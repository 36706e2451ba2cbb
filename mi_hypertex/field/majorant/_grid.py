r"""The majorant grid: per-cell proved upper bounds μ̄ of σt, and tracking through it.

Build (:func:`build_majorant_grid`): the field's bounding box (:meth:`Field.bbox`, the
proved support of W > 0) is cut into cells, ``resolution`` along its longest axis; each
cell into k³ sub-boxes (k from a fixed evaluation budget, so a coarse grid still bounds
the noise finely); :func:`._bounds.w_upper` bounds W on every sub-box in one Dr.Jit
kernel over all of them (after one kernel over the cells for a mesh boundary's outside
test, :mod:`._outside`, or a texel skin's prism test, :mod:`._skin`), a block max gives the cell's W⁺ and, every profile being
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

from ...numerics import opaque_point, opaque_vector
from ..profile import density_profile
from ._bounds import bounds_for, w_upper
from ._outside import MAX_CLUSTERS

#: Sub-box evaluations one build may spend (cells × k³): about 0.1–0.4 s on 2 CPU cores.
BUDGET = 1 << 22
#: Most sub-boxes per cell axis.
MAX_SUBDIVISION = 16
#: Largest ``resolution`` accepted.
MAX_RESOLUTION = 256
#: Relative margin on μ̄ (rounding of the profile, e.g. exp(e·log W) of ``power``).
REL_MARGIN = 1e-4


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

    def __init__(self, w, resolution, bbox_min, bbox_max, subdivision):
        self.w = w                      # mi.Float, W⁺ per cell, (iz·ny + iy)·nx + ix
        self.resolution = resolution    # (nx, ny, nz)
        self.bbox_min = bbox_min
        self.bbox_max = bbox_max
        self.subdivision = subdivision  # k
        self.ranges = None              # {name: (low, high)} it was proved over, or None

    def majorant(self, density, profile: str, exponent=None) -> "MajorantGrid":
        """μ̄ = density·profile(W⁺) (profiles are non-decreasing in W)."""
        with dr.suspend_grad():
            e = dr.detach(exponent) if exponent is not None else None
            mu = mi.Float(dr.detach(density)) * density_profile(profile, self.w, e)
            mu = dr.maximum(mu * (1.0 + REL_MARGIN), 0.0)
            dr.eval(mu)
        nx, ny, nz = self.resolution
        return MajorantGrid(mi.TensorXf(mu, shape=(nz, ny, nx)), self.bbox_min,
                            self.bbox_max, self.subdivision)


def build_w_upper(field, resolution: int, noise_of=None, budget: int = BUDGET,
                  ranges=None) -> WUpperGrid:
    """W⁺ of ``field`` on every cell: the bounds of :mod:`._bounds` on k³ sub-boxes per
    cell, all at once in one kernel, and their block maximum.

    ``ranges`` ({name: (low, high)}, names from :func:`._bounds.interval_params`): a grid
    proved for every value of those parameters in their intervals (a fit's box around
    its current values, :meth:`~mi_hypertex.plugins.medium.FieldMedium.majorant_grid`);
    its cells span the support at the largest α of the interval."""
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
        if any(b.outside_mode == "mesh" or b.skin is not None for b in bounds):
            j = dr.arange(mi.UInt32, cells)
            size = opaque_vector(ext / np.array(n))
            c_lo = box_lo + mi.Vector3f(mi.Float(j % n[0]), mi.Float((j // n[0]) % n[1]),
                                        mi.Float(j // (n[0] * n[1]))) * size
            clusters = int(np.clip((1 << 27) // cells, 64, MAX_CLUSTERS))
            for b in bounds:
                b.prepare(c_lo - 1e-4 * size, c_lo + size * (1 + 1e-4), clusters)
        i = dr.arange(mi.UInt32, cells * k3)
        cell, sub = i // k3, i % k3
        nx, ny = dr.opaque(mi.UInt32, n[0]), dr.opaque(mi.UInt32, n[1])
        ix, rest = cell % nx, cell // nx
        iy, iz = rest % ny, rest // ny
        sx, sy, sz = sub % k, (sub // k) % k, sub // (k * k)
        h = opaque_vector(ext / (np.array(n) * k))
        corner = mi.Vector3f(mi.Float(ix * k + sx), mi.Float(iy * k + sy),
                             mi.Float(iz * k + sz))
        lo_s = box_lo + corner * h
        pad = 1e-4 * h                       # sub-boxes overlap by rounding's width
        w = w_upper(bounds, lo_s - pad, lo_s + h + pad, cell)
        if k3 > 1:
            w = dr.block_reduce(dr.ReduceOp.Max, w, k3)
        dr.eval(w)
    grid = WUpperGrid(w, tuple(n), lo, hi, k)
    grid.ranges = None if not ranges else {k_: tuple(np.array(x, np.float64) for x in v)
                                           for k_, v in ranges.items()}
    return grid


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

    def __init__(self, values, bbox_min, bbox_max, subdivision=1):
        self.values = values                                   # TensorXf (nz, ny, nx)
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

    def track(self, o, d, mint, maxt, tau, collide, state, active=True):
        """One DDA walk from ``mint`` to ``maxt`` visiting every tentative collision:
        where the optical depth ∫μ̄ since the last collision (or ``mint``) reaches ``tau``,
        ``collide(state, t, μ̄, lanes) -> (state, τ', stop)`` is called, and the walk goes
        on from t towards the next depth τ' unless ``stop``.  No restart per collision
        (:meth:`sample_distance` walks again from ``mint`` each time, which costs about
        as much as a field evaluation).  Returns (state, t of the stop, stopped); t =
        ``maxt`` where the walk did not stop.  Gradients suspended; inside symbolic loops
        too."""
        with dr.suspend_grad():
            o, d, mint, maxt, active, norm_d, start, cell_span = self._ray(o, d, mint,
                                                                           maxt, active)

            def visit(outer, index, p_in, p_out, act):
                user, tau, t_stop, stopped = outer
                mu, t_in, t_out = cell_span(index, p_in, p_out, act)
                rate = mu * norm_d                                  # depth per unit of t
                inv_rate = dr.rcp(dr.select(rate > 0, rate, 1.0))

                def depth_left(t0):
                    return rate * dr.maximum(t_out - t0, 0.0)

                # the cell's loop runs only on lanes with a collision in it (a packet
                # without any skips it: collide's field evaluation is the cost)
                depth = depth_left(t_in)
                first = act & (mu > 0) & (tau < depth)
                tau = dr.select(act & ~first, tau - depth, tau)

                def cond(user, tau, t0, t_stop, stopped, lanes):
                    return lanes

                def body(user, tau, t0, t_stop, stopped, lanes):
                    t = dr.minimum(dr.maximum(dr.fma(tau, inv_rate, t0), t0), t_out)
                    user, tau_next, stop = collide(user, t, mu, lanes)
                    stop = lanes & stop
                    stopped |= stop
                    t_stop = dr.select(stop, t, t_stop)
                    going = lanes & ~stop
                    t0 = dr.select(lanes, t, t0)
                    depth = depth_left(t0)
                    again = going & (tau_next < depth)
                    tau = dr.select(again, tau_next,
                                    dr.select(going, tau_next - depth, tau))
                    return user, tau, t0, t_stop, stopped, again

                user, tau, _, t_stop, stopped, _ = dr.while_loop(
                    (user, tau, mi.Float(t_in), t_stop, stopped, mi.Bool(first)), cond, body,
                    label="majorant_grid_cell")
                return (user, tau, t_stop, stopped), ~stopped

            outer = (state, mi.Float(dr.detach(tau)), mi.Float(maxt), mi.Bool(False))
            state, _, t_stop, stopped = dda(start, d, maxt - mint, self._res,
                                            mi.Vector3f(self.bbox_min),
                                            mi.Vector3f(self.bbox_max), visit, outer, active)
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
