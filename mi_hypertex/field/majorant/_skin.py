r"""Proved per-cell bounds for texel skins (``projection='skin'``, :mod:`...geometry.skin`).

In a skin W = 1 − h/(σ·span) inside a prism (h ∈ [0, h_top] its height along the
interpolated normal, h_top = span·σ_max) and W = W_MISS outside every prism.  So on a box B

    W⁺(B) = 1 − h⁻(B)/(σ⁺(B)·span)   if B may meet a prism,   W_MISS   otherwise,

h⁻(B) a lower bound of h over B ∩ prisms, σ⁺ as for every field (:mod:`._bounds`).

Which prisms B may meet (:func:`skin_cells`): a point P is only ever located in a prism
listed in the bucket of P's cell of the skin's :class:`~...geometry.skin_grid.PrismGrid`
(``cell_range``: floor((clip(P, box) − origin)/cell), empty outside the grid's box).  That
map is monotone in each coordinate, so every P ∈ B lies in a cell between those of B's
corners: the faces of those cells' buckets are all the candidates, and a box whose cells'
buckets are empty (or outside the grid's box) provably holds W = W_MISS.

h⁻: each candidate prism is cut into :data:`SLABS` height slabs [s, s + 1]·h_top/SLABS;
slab s lies in the hull of its six corners (X is affine in (u, v) and linear in h, see
:mod:`...geometry.skin`), so in their box, grown by :data:`PAD` of its diagonal (points
count as inside down to a barycentric −1e-4, and rounding).  A point of B in prism f has
its height in some slab t whose grown box meets B, so h ≥ t·h_top/SLABS ≥ s_f·h_top/SLABS,
s_f the lowest slab of f whose grown box meets B; no such slab: f does not meet B.  And
along f's face normal k₀ = e₁ × e₂, k₀·(P − a) = h·k₀·N(u, v) with k₀·N ≤ k_hi (the
bracket of the skin's solve, ``geometry.skin._bracket``, tolerance included), so also
h ≥ min_B k₀·(P − a) / k_hi: a bound without the slabs' steps, tight on flat parts.  h⁻
is the least over the candidates of the larger of the two.  An absolute
:data:`H_SLACK`·h_top is taken off for the cubic's solve.

The test runs once per grid cell (``prepare``), a loop over the PrismGrid cells the cell
overlaps and their buckets' faces, in one Dr.Jit kernel over all cells (a cell overlapping
more than :data:`MAX_CELLS` of them gets W⁺ = 1: valid, just loose).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ...geometry.skin import _packet0

#: Height slabs per prism for h⁻ (1 would give the coarse occupancy bound only).
SLABS = 8
#: Growth of each slab's box, relative to its diagonal (barycentric tolerance, rounding).
PAD = 1e-2
#: Most prism-grid cells visited per box; a larger box (a very coarse majorant grid on
#: a fine mesh) gets the trivial bound W⁺ = 1 instead of a long loop.
MAX_CELLS = 512
#: Slack on h⁻, relative to h_top (accuracy of the skin's cubic solve).
H_SLACK = 1e-3


def skin_cells(skin, lo, hi):
    """(meets, h⁻) per box [lo, hi] (mi.Point3f per lane): whether the box may meet a
    prism of ``skin`` and a lower bound of h over that intersection (module docstring)."""
    grid = skin.grid
    g_lo, g_hi = grid.box
    overlap = dr.all((hi >= g_lo) & (lo <= g_hi))
    to_cell = lambda p: mi.Vector3i(dr.floor((dr.clip(p, g_lo, g_hi) - grid.origin)
                                             * grid.inv_cell))
    i0, i1 = to_cell(lo), to_cell(hi)
    n = dr.maximum(i1 - i0 + 1, 1)
    total = mi.Float(n.x) * mi.Float(n.y) * mi.Float(n.z)     # (no integer overflow)
    many = overlap & (total > MAX_CELLS)     # too many to visit: assume h⁻ = 0 there
    count = dr.select(overlap & ~many, mi.UInt32(n.x * n.y * n.z), 0)
    a, e1, e2, na, d1, d2 = skin.face_arrays
    h_top = skin.h_top
    dh = h_top * (1.0 / SLABS)

    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)

    def lowest_height(f, best):
        """h⁻ of face ``f`` on [lo, hi] (inf if no slab's grown box meets it), min with
        ``best``: the larger of its lowest slab's base and the face-normal bound."""
        p0 = dr.gather(mi.Point3f, a, f)
        n0 = dr.gather(mi.Vector3f, na, f)
        p1, p2 = p0 + dr.gather(mi.Vector3f, e1, f), p0 + dr.gather(mi.Vector3f, e2, f)
        n1, n2 = n0 + dr.gather(mi.Vector3f, d1, f), n0 + dr.gather(mi.Vector3f, d2, f)
        found = mi.Float(SLABS)
        for s in reversed(range(SLABS)):         # the last assignment is the lowest
            h0, h1 = dh * s, dh * (s + 1)
            corners = [dr.fma(nv, h, pv) for pv, nv in ((p0, n0), (p1, n1), (p2, n2))
                       for h in (h0, h1)]
            b_lo, b_hi = corners[0], corners[0]
            for x in corners[1:]:
                b_lo, b_hi = dr.minimum(b_lo, x), dr.maximum(b_hi, x)
            pad = PAD * dr.norm(b_hi - b_lo) + 1e-6 * (dr.max(dr.abs(b_lo)) + dr.max(dr.abs(b_hi)))
            meets = dr.all((hi >= b_lo - pad) & (lo <= b_hi + pad))
            found = dr.select(meets, mi.Float(s), found)
        # along the face normal k0: k0·(P − a) = h·k0·N(u, v) ≤ h·k_hi (the bracket of
        # the skin's solve), so h ≥ min over the box of k0·(P − a), over k_hi
        q, k0, _, k_hi = _packet0(skin.packed, f)
        d_min = dr.dot(k0, centre - q) - dr.dot(dr.abs(k0), half)
        h_n = dr.select(k_hi > 0, dr.maximum(d_min, 0.0) / k_hi, 0.0)
        h_f = dr.select(found < SLABS, dr.maximum(found * dh, h_n), dr.inf)
        return dr.minimum(best, h_f)

    def cond(j, best):
        return j < count

    def body(j, best):
        ijk = i0 + mi.Vector3i(mi.Int32(j % mi.UInt32(n.x)),
                               mi.Int32((j // mi.UInt32(n.x)) % mi.UInt32(n.y)),
                               mi.Int32(j // mi.UInt32(n.x * n.y)))
        start, end = grid.ijk_range(ijk)

        def cond_e(i, best):
            return i < end

        def body_e(i, best):
            f = dr.gather(mi.UInt32, grid.entries, i)
            return i + 1, lowest_height(f, best)

        _, best = dr.while_loop((mi.UInt32(start), best), cond_e, body_e,
                                label="skin_majorant_faces")
        return j + 1, best

    _, best = dr.while_loop((mi.UInt32(0), mi.Float(dr.inf)), cond, body,
                            label="skin_majorant_cells")
    meets = many | dr.isfinite(best)
    h_lo = dr.select(many, 0.0, dr.maximum(best - H_SLACK * h_top, 0.0))
    return meets, dr.select(meets, h_lo, 0.0)
