r"""Proved enclosures [Φ⁻, Φ⁺] of the solid noise over axis-aligned boxes.

For boxes B = [lo, hi] (world space, one per lane), :func:`box_interval` returns Φ⁻, Φ⁺
with Φ⁻ ≤ Φ(p) ≤ Φ⁺ for every p ∈ B, built octave by octave and composed exactly as
``_solid`` / ``_fractal`` evaluate Φ.

Octave boxes.  q = p ⊙ f + offset maps B onto a box (f > 0); octave o evaluates the basis
at q_o = R_o(λᵒ q) + s_o, so q_o ranges over a box with centre R_o(λᵒ q_c) + s_o and
half-widths |R_o|·(λᵒ f ⊙ h) (|R_o| the entrywise absolute matrix): the axis-aligned hull
of the rotated box, grown by a float32 rounding pad (the medium evaluates q_o in float32).

Per octave, a proved enclosure of the normalised basis n_o:

1. Worley: the Lipschitz enclosure n_o ∈ n_o(q_c,o) ± L_n·|half|, and n_o ∈ [−1, 1].
2. Perlin, when the octave box meets at most two lattice cells per axis: the box is cut
   along the lattice faces into ≤ 2×2×2 pieces, each inside one closed cell, where n is
   the single polynomial of ``_perlin`` (n is C¹, so the polynomial of a cell also holds
   on its faces), and the pieces' enclosures are joined (min of lows, max of highs).  On a
   piece with local coordinates t ∈ [ta, tb] ⊂ [0, 1]³, corners c ∈ {0, 1}³, fade s
   increasing: ω(1, t_i) = s(t_i) ∈ [s(ta_i), s(tb_i)], ω(0, t_i) = 1 − s(t_i) ∈
   [1 − s(tb_i), 1 − s(ta_i)], so w_c = Π ω(c_i, t_i) ∈ [Π lower, Π upper] (all factors
   ≥ 0) and g_c·(t − c) ∈ g_c·(t_m − c) ± Σ|g_ci|·hw_i (t_m the centre, hw the half-widths).
   Then, intersected:
   (a) vertex form: n = M(s(t), t), M(s, t) = Σ_c w_c(s)·a_c(t), a_c(t) = g_c·(t − c), is
       multilinear in s and affine in t; letting s range over its box independently of t
       encloses n, and then M's extremes lie at the 8 vertices v of the s-box, each with
       M(v, ·) affine in t: n ∈ ∪_v M(v, t_m) ± Σ_i |∂_t_i M(v)|·hw_i (tighter than the
       products of intervals Σ_c [w_c]·[a_c], which let every w_c reach its extremes at
       once);
   (b) mean-value form: n(t) = n(t_m) + ∇n(ξ)·(t − t_m) for some ξ in the piece, with
       ∂_i n = D_i(s) + s'(t_i)·E_i(s, t): D_i = Σ_c w_c(s)·g_ci (multilinear in s: its
       exact range from the 8 vertices) and E_i = ∂M/∂s_i = the bilinear blend over the
       other two axes of a_c's differences along i (affine in t: its range from the 4
       vertices of (s_j, s_k), each minimised over t as above), and
       s'(t) = 30t²(1 − t)² ∈ [min(s'(ta), s'(tb)), max(s'(ta), s'(tb)) or 15/8 if ½ ∈ [ta, tb]]
       (s' rises on [0, ½] and falls on [½, 1]), [s']·[E_i] with s' ≥ 0; so
       n ∈ n(t_m) ± Σ_i max|[∂_i n]|·hw_i.  This one is tight to first order in the box
       size: at a peak of n (∇n ≈ 0) its width is O(hw²), where the Lipschitz bound
       pays the worst slope 53/8 of the whole noise.
   Both are scaled by 2/√3 like the noise (the normalisation of ``_perlin``).  A box wider
   than that (an octave much finer than the box) keeps the trivial [−1, 1], which is also
   all a Lipschitz bound gives there (L_n·|half| > 2 once a half-width exceeds ½).

Composition (monotone maps of intervals; w_o = gainᵒ/G, G = Σ gainᵒ):
none, fbm: F ∈ Σ w_o [n_o⁻, n_o⁺];  turbulence: |n_o| ∈ [0 if 0 ∈ [n_o], else min|n_o|;
max|n_o|], t ∈ Σ w_o [|n_o|], F = 2t − 1;  squared turbulence: F = 2t² − 1 (increasing in
t ≥ 0);  Φ = clamp(a·F, ±1): the interval is swapped for a < 0, and clamp is monotone.
An octave whose box leaves the ±2²² coordinate clamp keeps the trivial [−1, 1].

Float32 rounding is covered by the caller's margin (``PHI_MARGIN`` of the majorant bounds):
n, s and the products are polynomials of small degree on [0, 1], each rounded to ~1e−6.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..numerics import safe_div
from ._fractal import _octave_frame, _rotate, octave_count
from ._lattice import COORD_LIMIT, lattice_hashes, octave_key, unit_vector
from ._perlin import PERLIN_SCALE, _fade, _fade_derivative
from ._worley import WORLEY_LIPSCHITZ

#: Relative float32 pad of an octave box (several ulps of the coordinate's magnitude).
COORD_PAD = 1e-5


#: Parameters :func:`box_interval` accepts as intervals (``ranges``).
INTERVAL_PARAMS = ("frequency", "offset", "amplitude")


def box_interval(noise, lo, hi, ranges=None):
    """(Φ⁻, Φ⁺), mi.Float, over the world boxes [lo, hi] (mi.Point3f per lane) of the
    :class:`SolidNoise` ``noise`` at its current parameters (module docstring).

    ``ranges``: {name: (low, high)} for names in :data:`INTERVAL_PARAMS` (per-axis
    vectors for frequency and offset, scalars for amplitude; opaque JIT values or
    floats): the enclosure then holds for every parameter value in those intervals too.
    With f ∈ f_c ± f_h and offset ∈ o_c ± o_h, q = p ⊙ f + offset satisfies
    |q − (c ⊙ f_c + o_c)| ≤ h ⊙ (|f_c| + f_h) + |c| ⊙ f_h + o_h (as (p − c)·f + c·(f − f_c)
    + (offset − o_c)), the octave boxes follow as before; a·F is bilinear, so its
    extremes over a ∈ [a⁻, a⁺] and F ∈ [F⁻, F⁺] are at the four corners."""
    prm = noise.params
    ranges = ranges or {}
    unknown = set(ranges) - set(INTERVAL_PARAMS)
    if unknown:
        raise ValueError(f"box_interval: no interval bound for {sorted(unknown)}; "
                         f"supported: {', '.join(INTERVAL_PARAMS)}")

    def centre_half(name):
        if name not in ranges:
            return mi.Vector3f(prm[name]), mi.Vector3f(0.0)
        a, b = (mi.Vector3f(x) for x in ranges[name])
        return 0.5 * (a + b), 0.5 * dr.abs(b - a)
    f, f_h = centre_half("frequency")
    o_c, o_h = centre_half("offset")
    c = 0.5 * (mi.Vector3f(lo) + mi.Vector3f(hi))
    h = 0.5 * dr.abs(mi.Vector3f(hi) - mi.Vector3f(lo))
    qc = c * f + o_c
    qh = h * (dr.abs(f) + f_h) + dr.abs(c) * f_h + o_h
    lacunarity, gain = mi.Float(prm["lacunarity"]), mi.Float(prm["gain"])
    count = octave_count(noise.fractal, noise.octaves)
    absolute = noise.fractal in ("turbulence", "squared_turbulence")
    s_lo, s_hi, weight_sum = mi.Float(0.0), mi.Float(0.0), mi.Float(0.0)
    weight, scale = mi.Float(1.0), mi.Float(1.0)
    for o in range(count):
        rotation, shift = _octave_frame(o)
        if o == 0:
            centre, half = qc, qh
        else:
            centre = _rotate(rotation, qc * scale) + mi.Vector3f(*shift)
            absr = tuple(tuple(abs(x) for x in row) for row in rotation)
            half = _rotate(absr, qh * scale)
        half = half + COORD_PAD * (1.0 + dr.abs(centre) + half)
        inside = dr.all(dr.abs(centre) + half < COORD_LIMIT)
        key = octave_key(noise.seed, o)
        if noise.basis == "perlin":
            n_lo, n_hi, ok = perlin_box(centre, half, key)
        else:                      # the Lipschitz enclosure about the centre's value
            n_c = noise._basis()(dr.clip(centre, -COORD_LIMIT, COORD_LIMIT), key, False)[0]
            spread = WORLEY_LIPSCHITZ[noise.worley_feature] * dr.norm(half)
            n_lo, n_hi, ok = dr.maximum(n_c - spread, -1.0), dr.minimum(n_c + spread, 1.0), True
        ok = inside & ok
        n_lo = dr.select(ok, n_lo, -1.0)
        n_hi = dr.select(ok, n_hi, 1.0)
        if absolute:
            a_hi = dr.maximum(dr.abs(n_lo), dr.abs(n_hi))
            a_lo = dr.select(n_lo > 0.0, n_lo, dr.select(n_hi < 0.0, -n_hi, 0.0))
            n_lo, n_hi = a_lo, a_hi
        s_lo += weight * n_lo
        s_hi += weight * n_hi
        weight_sum += weight
        if o + 1 < count:
            weight, scale = weight * gain, scale * lacunarity
    t_lo, t_hi = safe_div(s_lo, weight_sum), safe_div(s_hi, weight_sum)
    if noise.fractal == "turbulence":
        f_lo, f_hi = 2.0 * t_lo - 1.0, 2.0 * t_hi - 1.0
    elif noise.fractal == "squared_turbulence":
        t_lo, t_hi = dr.maximum(t_lo, 0.0), dr.maximum(t_hi, 0.0)
        f_lo, f_hi = 2.0 * t_lo * t_lo - 1.0, 2.0 * t_hi * t_hi - 1.0
    else:
        f_lo, f_hi = t_lo, t_hi
    a_lo, a_hi = (mi.Float(x) for x in ranges["amplitude"]) if "amplitude" in ranges \
        else (mi.Float(prm["amplitude"]),) * 2
    corners = (a_lo * f_lo, a_lo * f_hi, a_hi * f_lo, a_hi * f_hi)
    p_lo = dr.minimum(dr.minimum(corners[0], corners[1]), dr.minimum(corners[2], corners[3]))
    p_hi = dr.maximum(dr.maximum(corners[0], corners[1]), dr.maximum(corners[2], corners[3]))
    return dr.clip(p_lo, -1.0, 1.0), dr.clip(p_hi, -1.0, 1.0)


def perlin_box(centre, half, key):
    """Enclosure [n⁻, n⁺] of the normalised Perlin noise of one octave (hash ``key``) on
    the lattice-space boxes ``centre`` ± ``half``, and whether it holds (``ok``: the box
    meets at most two cells per axis).  The box is cut along the lattice faces into up to
    2×2×2 pieces, each inside one closed cell (n is C¹, so a cell's polynomial holds on
    its closed cell), and the pieces' enclosures (:func:`perlin_cell`) are joined."""
    a, b = centre - half, centre + half
    fa, fb = dr.floor(a), dr.floor(b)
    ok = dr.all(fb - fa <= 1.0)
    # cells met per axis (1 or 2); a symbolic loop over each lane's own pieces, so most
    # lanes of a coarse octave (no face inside the box) pay for one piece only.  The
    # piece's offsets are bits of j, without integer division: the LLVM backend divides
    # on masked lanes too, and a NaN box's divisor of 0 trapped (SIGFPE)
    two = [fb[i] > fa[i] for i in range(3)]
    one, pair = mi.UInt32(1), mi.UInt32(2)
    count = dr.select(ok, dr.select(two[0], pair, one) * dr.select(two[1], pair, one)
                      * dr.select(two[2], pair, one), mi.UInt32(0))

    def body(j, lo, hi):
        jx = dr.select(two[0], j & 1, mi.UInt32(0))
        r = dr.select(two[0], j >> 1, j)
        jy = dr.select(two[1], r & 1, mi.UInt32(0))
        jz = dr.select(two[1], r >> 1, r)
        d = mi.Vector3f(mi.Float(jx), mi.Float(jy), mi.Float(jz))
        base = fa + d
        p_lo, p_hi = perlin_cell(base, dr.clip(a - base, 0.0, 1.0),
                                 dr.clip(b - base, 0.0, 1.0), key)
        return j + 1, dr.minimum(lo, p_lo), dr.maximum(hi, p_hi)

    _, lo, hi = dr.while_loop((mi.UInt32(0), mi.Float(dr.inf), mi.Float(-dr.inf)),
                              lambda j, lo, hi: j < count, body,
                              labels=("piece", "lo", "hi"), label="perlin_box")
    return dr.maximum(lo, -1.0), dr.minimum(hi, 1.0), ok


def perlin_cell(base, ta, tb, key):
    """[n⁻, n⁺] of the normalised Perlin noise on the boxes base + [ta, tb] (0 ≤ ta ≤ tb
    ≤ 1 per axis, one lattice cell): the vertex and mean-value forms of the module
    docstring, intersected."""
    cell = [dr.reinterpret_array(mi.UInt32, mi.Int32(base[i])) for i in range(3)]
    tm = 0.5 * (ta + tb)
    half = 0.5 * (tb - ta)
    s_m = [_fade(tm[i]) for i in range(3)]
    s_e = [(_fade(ta[i]), _fade(tb[i])) for i in range(3)]     # the fade's range (rising)
    d_a = [_fade_derivative(ta[i]) for i in range(3)]
    d_b = [_fade_derivative(tb[i]) for i in range(3)]
    peak = [(ta[i] <= 0.5) & (tb[i] >= 0.5) for i in range(3)]
    ds_lo = [dr.minimum(d_a[i], d_b[i]) for i in range(3)]
    ds_hi = [dr.select(peak[i], 1.875, dr.maximum(d_a[i], d_b[i])) for i in range(3)]

    # per corner c: g_c and a_c = g_c·(t_m − c), as (a, gx, gy, gz)
    q = {}
    for corner, hsh in lattice_hashes(cell, (0, 1), key).items():
        g = unit_vector(hsh)
        q[corner] = (dr.dot(g, tm - mi.Vector3f(*corner)), g.x, g.y, g.z)

    def lerp(u, v, w):
        return tuple(dr.fma(w, b - a, a) for a, b in zip(u, v))

    def reach(vals):          # Σᵢ |∂/∂tᵢ| hᵢ of a quantity linear in t (a, ∇ = vals[1:])
        return dr.abs(vals[1]) * half[0] + dr.abs(vals[2]) * half[1] + dr.abs(vals[3]) * half[2]

    # n = M(s(t), t), M multilinear in s and linear in t: M's extremes over the box of
    # (s, t) are at the vertices of the s-box, each minimised over t in closed form
    value = None
    lo_a, hi_a = mi.Float(dr.inf), mi.Float(-dr.inf)
    d_lo = [mi.Float(dr.inf)] * 3
    d_hi = [mi.Float(-dr.inf)] * 3
    for vx in (0, 1, None):
        sx = s_m[0] if vx is None else s_e[0][vx]
        x = {(j, k): lerp(q[0, j, k], q[1, j, k], sx) for j in (0, 1) for k in (0, 1)}
        for vy in ((None,) if vx is None else (0, 1)):
            sy = s_m[1] if vy is None else s_e[1][vy]
            y = {k: lerp(x[0, k], x[1, k], sy) for k in (0, 1)}
            for vz in ((None,) if vx is None else (0, 1)):
                sz = s_m[2] if vz is None else s_e[2][vz]
                m = lerp(y[0], y[1], sz)
                if vx is None:                       # the centre: n(t_m)
                    value = m[0]
                    continue
                r = reach(m)
                lo_a = dr.minimum(lo_a, m[0] - r)
                hi_a = dr.maximum(hi_a, m[0] + r)
                for i in range(3):                   # ∂M/∂tᵢ = Dᵢ(s): its exact range
                    d_lo[i] = dr.minimum(d_lo[i], m[1 + i])
                    d_hi[i] = dr.maximum(d_hi[i], m[1 + i])

    # ∂n/∂tᵢ = Dᵢ(s) + s'(tᵢ)·Eᵢ(s, t), Eᵢ = ∂M/∂sᵢ: the bilinear blend over the other two
    # axes of a_c(t)'s differences along i, its range from the vertices of (s_j, s_k)
    g_lo, g_hi = [], []
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3

        def diff(cj, ck):
            c1, c0 = [0, 0, 0], [0, 0, 0]
            c1[i], c1[j], c1[k] = 1, cj, ck
            c0[j], c0[k] = cj, ck
            return tuple(b - a for a, b in zip(q[tuple(c0)], q[tuple(c1)]))
        dq = {(cj, ck): diff(cj, ck) for cj in (0, 1) for ck in (0, 1)}
        e_lo, e_hi = mi.Float(dr.inf), mi.Float(-dr.inf)
        for vj in (0, 1):
            row = {ck: lerp(dq[0, ck], dq[1, ck], s_e[j][vj]) for ck in (0, 1)}
            for vk in (0, 1):
                e = lerp(row[0], row[1], s_e[k][vk])
                r = reach(e)
                e_lo = dr.minimum(e_lo, e[0] - r)
                e_hi = dr.maximum(e_hi, e[0] + r)
        # [s'] ≥ 0 times [E]
        p_lo = dr.minimum(ds_lo[i] * e_lo, ds_hi[i] * e_lo)
        p_hi = dr.maximum(ds_lo[i] * e_hi, ds_hi[i] * e_hi)
        g_lo.append(d_lo[i] + p_lo)
        g_hi.append(d_hi[i] + p_hi)
    slope = sum(dr.maximum(dr.abs(g_lo[i]), dr.abs(g_hi[i])) * half[i] for i in range(3))
    lo = dr.maximum(lo_a, value - slope)
    hi = dr.minimum(hi_a, value + slope)
    return PERLIN_SCALE * lo, PERLIN_SCALE * hi
