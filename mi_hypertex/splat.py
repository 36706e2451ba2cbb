"""A film's image block filled in a fixed summation order (bitwise reproducible renders).

Mitsuba's ``ImageBlock.put`` accumulates every sample into its filter footprint with
``dr.scatter_reduce(Add)``: floating-point atomics.  Where two threads' samples reach one
pixel (a Gaussian filter's 5 × 5 footprint crosses the LLVM backend's work blocks; on a
GPU any two samples of one pixel), the order of the additions, and so the last bits of
the pixel, depends on thread timing: two renders of the fur ball (Gaussian filter) at one
seed differed by up to 1.5e-7 (about 1 ulp) in a few hundred of 32² pixels, which was
enough to send Levenberg–Marquardt down another path (issue 12; the fuzzy ball, box
filter at 4 spp, happened to be reproducible).

:func:`deterministic_block` computes the same block by gathering instead: one kernel
over the block's pixels, each summing the samples whose footprint covers it in a fixed
order (candidate source pixels, then the samples of each).  The weights are Mitsuba's own
(the coalesced ``put``: ``rfilter.eval`` at the pixel centres ``floor(pos) − n + ½ + i −
pos``, n = ⌈radius − ½⌉, the offsets advanced by repeated ``+ 1`` as there), so the result
equals ``ImageBlock.put``'s up to the order of the additions.  It needs the wavefront
laid out as ``ADIntegrator.sample_rays`` lays it out: ``spp`` consecutive samples per
pixel of the sampled grid.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi


def _sample_grid(film):
    """(origin, size) of the pixel grid ``sample_rays`` draws its samples on."""
    size = [int(v) for v in film.crop_size()]
    origin = [int(v) for v in film.crop_offset()]
    if film.sample_border():
        b = int(film.rfilter().border_size())
        size = [s + 2 * b for s in size]
        origin = [o - b for o in origin]
    return origin, size


def deterministic_block(block, film, pos, values, spp: int, group: int = 0,
                        groups: int = 1):
    """A new ``mi.ImageBlock`` like ``block`` (size, offset, border, filter) holding
    ``values`` (one ``mi.Float`` per channel, as ``ImageBlock.put`` takes them) splatted
    at ``pos`` (film coordinates), summed in an order that does not depend on threads.

    ``groups`` > 1: only sample group ``group`` of each pixel — its samples
    group·spp/groups … (group + 1)·spp/groups − 1 — is splatted (``spp`` divisible by
    ``groups``): one wavefront at spp developed as ``groups`` images at spp/groups, each
    the image a render of its samples alone gives (with an independent sampler, the
    groups are independent renders)."""
    rf = block.rfilter()
    box = rf is None or rf.is_box_filter()
    n = 0 if box else int(dr.ceil(rf.radius() - 0.5))
    count = 2 * n + 1
    border = int(block.border_size())
    offset = [int(v) for v in block.offset()]
    bw, bh = (int(v) + 2 * border for v in block.size())
    C = len(values)
    origin, (gw, gh) = _sample_grid(film)
    N = dr.width(pos)
    if N != gw * gh * spp:
        raise ValueError(f"deterministic_block: {N} samples for a {gw}×{gh} grid at "
                         f"{spp} spp")
    if groups < 1 or spp % groups or not 0 <= group < groups:
        raise ValueError(f"deterministic_block: group {group} of {groups} at {spp} spp")

    # nothing per sample is stored but its position and values (the footprint and the
    # weights are recomputed where a pixel gathers the sample: 4·(2 + C) bytes a sample)
    px, py = mi.Float(pos.x), mi.Float(pos.y)
    dr.eval(px, py, *values)
    geo = (rf, box, n, count, border - offset[0], border - offset[1], px, py)

    # per block pixel t: the samples whose footprint covers it.  A sample of grid pixel
    # q has floor(pos) ∈ {q, q + 1} per axis (pos = q + u, u < 1, may round up), so its
    # footprint's corner is q − n (+1) and t is covered from q ∈ t + n − count … t + n.
    t = dr.arange(mi.UInt32, bw * bh)
    tx = mi.Int32(t % bw)
    ty = mi.Int32(t // bw)
    acc = [mi.Float(0.0) for _ in range(C)]
    # opaque: one kernel for every spp of a fit's schedule (tests/test_fit_spp_kernels.py)
    n_spp = dr.opaque(mi.UInt32, spp)
    n_group = dr.opaque(mi.UInt32, spp // groups)          # samples of the group
    start = dr.opaque(mi.UInt32, group * (spp // groups))  # its first, per pixel
    shift = [origin[0] + border - offset[0], origin[1] + border - offset[1]]
    for dy in range(count + 1):
        for dx in range(count + 1):
            # candidate grid pixel (grid-local coordinates)
            qx = tx + n - dx - shift[0]
            qy = ty + n - dy - shift[1]
            ok = (qx >= 0) & (qx < gw) & (qy >= 0) & (qy < gh)
            first = mi.UInt32(dr.select(ok, qy * gw + qx, 0)) * n_spp + start
            acc = _loop_samples(acc, first, ok, tx, ty, geo, values, n_group)
    tensor = mi.TensorXf(dr.ravel(_interleave(acc)), shape=(bh, bw, C)) if C else \
        mi.TensorXf(dr.zeros(mi.Float, 0), shape=(bh, bw, 0))
    return mi.ImageBlock(tensor, block.offset(), rf, border > 0, block.normalize(),
                         block.coalesce(), block.warn_negative(), block.warn_invalid())


def _axis(rf, box, n, count, shift, p, t):
    """(offset of pixel t in the footprint along one axis, its filter weight) for a
    sample at p: Mitsuba's coalesced put (footprint from floor(p) − n, the weight
    rfilter.eval((floor(p) − n + ½ − p) + 1 + … + 1))."""
    corner = mi.Int32(dr.floor(p)) - n
    i = t - (corner + shift)
    if box:
        return i, mi.Float(1.0)
    r = mi.Float(corner) + 0.5 - p
    rel = mi.Float(r)
    for k in range(1, count):
        r = r + 1.0
        rel = dr.select(i == k, r, rel)
    return i, rf.eval(rel)


def _add_sample(acc, s, ok, tx, ty, geo, values):
    """acc + sample s's contribution to pixel (tx, ty), where its footprint covers it."""
    rf, box, n, count, sx, sy, px, py = geo
    xs, wx = _axis(rf, box, n, count, sx, dr.gather(mi.Float, px, s, ok), tx)
    ys, wy = _axis(rf, box, n, count, sy, dr.gather(mi.Float, py, s, ok), ty)
    hit = ok & (xs >= 0) & (xs < count) & (ys >= 0) & (ys < count)
    w = wy * wx
    return [a + dr.select(hit, dr.gather(mi.Float, v, s, hit) * w, 0.0)
            for a, v in zip(acc, values)]


def _loop_samples(acc, first, ok, tx, ty, geo, values, spp):
    """:func:`_add_sample` over samples first … first + spp − 1 in order (one symbolic
    loop)."""
    def body(j, *acc):
        return (j + 1, *_add_sample(list(acc), first + j, ok, tx, ty, geo, values))
    out = dr.while_loop((mi.UInt32(0), *acc), lambda j, *a: j < spp, body)
    return list(out[1:])


def _interleave(acc):
    """Channels-last layout of per-pixel channel arrays: [c0[0], c1[0], …, c0[1], …]."""
    C = len(acc)
    P = dr.width(acc[0])
    out = dr.zeros(mi.Float, P * C)
    idx = dr.arange(mi.UInt32, P) * C
    for c, a in enumerate(acc):
        dr.scatter(out, a, idx + c)
    return out


def channel_values(film, block, value, weight, alpha, aovs, wavelengths):
    """The per-channel values ``ADIntegrator._splat_to_block`` hands ``ImageBlock.put``
    (``None`` for a film with the ``Special`` flag, whose own ``prepare_sample`` decides)."""
    if dr.all(mi.has_flag(film.flags(), mi.FilmFlags.Special)):
        return None
    if mi.is_polarized:
        value = mi.unpolarized_spectrum(value)
    if mi.is_spectral:
        rgb = mi.spectrum_to_srgb(value, wavelengths)
    elif mi.is_monochromatic:
        rgb = mi.Color3f(value.x)
    else:
        rgb = value
    w = mi.Float(weight)
    if mi.has_flag(film.flags(), mi.FilmFlags.Alpha):
        return [rgb.x, rgb.y, rgb.z, mi.Float(alpha), w] + list(aovs)
    return [rgb.x, rgb.y, rgb.z, w] + list(aovs)


def _channels(film, pos, value, valid, aovs, wavelengths):
    """(a new block of the film, alpha, the samples' channel values as wide as ``pos``
    or None for a film with the ``Special`` flag): what :func:`block_of` and
    :func:`develop` fill a block from."""
    block = film.create_block()
    alpha = dr.select(valid, mi.Float(1), mi.Float(0))
    vals = channel_values(film, block, value, 1.0, alpha, aovs, wavelengths)
    if vals is not None:
        zero = dr.zeros(mi.Float, dr.width(pos))
        vals = [mi.Float(v) + zero for v in vals]
    return block, alpha, vals


def block_of(film, pos, value, valid, aovs, wavelengths, spp: int):
    """The film's image block of the samples (value = L · weight) filled by
    :func:`deterministic_block`, not yet put into the film: blocks of several passes put
    one after another into a cleared film sum in the order they are put
    (``film.put_block`` adds each pixel once), so their ``film.develop()`` is as
    reproducible as one pass's (mi_hypertex.fit.render_reference).  A film with the
    ``Special`` flag has no such block (ValueError)."""
    block, _, vals = _channels(film, pos, value, valid, aovs, wavelengths)
    if vals is None:
        raise ValueError("block_of: a film with the Special flag develops its own samples")
    return deterministic_block(block, film, pos, vals, spp)


def develop(film, pos, value, valid, aovs, wavelengths, spp: int, groups: int = 1):
    """``film.develop()`` of the samples (value = L · weight), its block filled by
    :func:`deterministic_block`; Mitsuba's ``ImageBlock.put`` for a ``Special`` film.
    ``groups`` > 1: the list of the ``groups`` sample groups' developed images (the film
    cleared before each), their channel values evaluated once — by the same kernel as
    one image's, so that grouping compiles nothing new (tests/test_fit_spp_kernels.py)."""
    block, alpha, vals = _channels(film, pos, value, valid, aovs, wavelengths)
    if vals is None:
        if groups != 1:
            raise ValueError("develop: sample groups need a film without the Special flag")
        block.set_coalesce(block.coalesce() and spp >= 4)
        mi.ad.integrators.common.ADIntegrator._splat_to_block(
            block, film, pos, value=value, weight=1.0, alpha=alpha, aovs=aovs,
            wavelengths=wavelengths)
        film.put_block(block)
        return film.develop()
    out = []
    for k in range(groups):
        if k:
            film.clear()
            block = film.create_block()
        film.put_block(deterministic_block(block, film, pos, vals, spp, k, groups))
        out.append(film.develop())
    return out if groups > 1 else out[0]
