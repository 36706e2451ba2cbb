"""Integer hashing of lattice points: the only source of randomness of the solid noises.

A lattice point (i, j, k) ∈ Z³ and a seed are mapped to a 32-bit word

    h(i, j, k) = mix(i + mix(j + mix(k + key))),    key = mix(seed + octave · 0x9E3779B9)

with ``mix`` a bijective avalanche finaliser of UInt32 (xor-shift / odd multiply, the
structure of MurmurHash3's finaliser).  The nesting lets the 8 (Perlin) or 27 (Worley)
neighbouring cells share their partial hashes: 2 + 4 + 8 = 14 mixes instead of 24 for
Perlin's corners.  All arithmetic wraps modulo 2³², so negative cells and any seed work.

The seed is an opaque ``mi.UInt32``: a new seed changes a kernel input, not its code.
Types come from the active variant at call time.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

#: 2³² / golden ratio (odd): consecutive octaves get well separated keys.
OCTAVE_STRIDE = 0x9E3779B9

#: Largest |noise-space coordinate| we hash: keeps ``Int32(floor(q))`` far from overflow
#: (float32 has no fractional bits left beyond 2²³ anyway).
COORD_LIMIT = float(2 ** 22)


def mix32(x):
    """Bijective avalanche of a UInt32 array (every input bit flips ~half the output bits)."""
    x = x ^ (x >> 16)
    x = x * 0x85EBCA6B
    x = x ^ (x >> 13)
    x = x * 0xC2B2AE35
    return x ^ (x >> 16)


def octave_key(seed, octave: int):
    """Hash key of one octave: decorrelates octaves that share the user's seed."""
    return mix32(seed + ((octave * OCTAVE_STRIDE) & 0xFFFFFFFF))


def split_cell(q):
    """Cell index (three UInt32, two's complement of floor(q)) and the local coordinates
    t = q − floor(q) ∈ [0, 1)³ (dt/dq = 1, so AD through ``t`` is AD through ``q``)."""
    base = dr.floor(q)
    cell = [dr.reinterpret_array(mi.UInt32, mi.Int32(base[i])) for i in range(3)]
    return cell, q - base


def lattice_hashes(cell, offsets, key) -> dict:
    """Hashes of the cells ``cell + (dx, dy, dz)`` for dx, dy, dz in ``offsets``.

    Returns ``{(dx, dy, dz): UInt32}``; the partial hashes of k and (j, k) are shared.
    """
    def shifted(c, d):
        # Adding 2³² + d wraps to c + d, also for negative d.
        return c + (d & 0xFFFFFFFF) if d else c

    hz = {dz: mix32(shifted(cell[2], dz) + key) for dz in offsets}
    hyz = {(dy, dz): mix32(shifted(cell[1], dy) + hz[dz]) for dy in offsets for dz in offsets}
    return {(dx, dy, dz): mix32(shifted(cell[0], dx) + hyz[dy, dz])
            for dx in offsets for dy in offsets for dz in offsets}


def unit_interval(bits, count: int):
    """``bits`` (UInt32 holding ``count`` random bits) as a Float in (0, 1): bin centres,
    so neither end is ever reached."""
    return (mi.Float(bits) + 0.5) * (1.0 / (1 << count))


def unit_vector(h):
    """A direction uniformly distributed on the sphere from one hash word (Archimedes:
    z uniform in (−1, 1) from the high 16 bits, azimuth φ = 2π(j + ½)/2¹⁶ from the low
    16 bits j)."""
    z = 2.0 * unit_interval(h >> 16, 16) - 1.0
    r = dr.safe_sqrt(1.0 - z * z)
    cos_phi, sin_phi = _bin_sincos(h & 0xFFFF)
    return mi.Vector3f(r * cos_phi, r * sin_phi, z)


#: Taylor coefficients of sin x / x and cos x in x² (|x| ≤ π/4: truncation below
#: x¹¹/11! ≈ 2e-9 and x¹²/12! ≈ 1e-10, under float32's half ulp).
_SIN = (1.0, -1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0)
_COS = (1.0, -0.5, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0, -1.0 / 3628800.0)


def _bin_sincos(j):
    """(cos φ, sin φ) of φ = 2π(j + ½)/2¹⁶ for UInt32 j < 2¹⁶ (the azimuth of
    :func:`unit_vector`), equal to ``dr.sincos`` of that angle up to float32 rounding
    and about half its cost: the quadrant is j's top two bits and the bin's mirror in
    its octant (k → 2¹⁴ − 1 − k is φ → π/2 − φ, exactly) leaves |x| < π/4, where two
    short Taylor polynomials suffice — no range reduction in floating point."""
    k = j & 0x3FFF
    mirror = k >= 0x2000
    k = dr.select(mirror, 0x3FFF - k, k)
    x = (mi.Float(k) + 0.5) * (2.0 * math.pi / 65536.0)
    x2 = x * x

    def horner(coefficients):
        out = mi.Float(coefficients[-1])
        for c in reversed(coefficients[:-1]):
            out = dr.fma(out, x2, c)
        return out
    s, c = x * horner(_SIN), horner(_COS)
    s, c = dr.select(mirror, c, s), dr.select(mirror, s, c)
    quadrant = j >> 14                 # φ = quadrant·π/2 + (the angle of (c, s))
    odd = (quadrant & 1) != 0
    cos_phi, sin_phi = dr.select(odd, -s, c), dr.select(odd, c, s)
    flip = quadrant >= 2
    return dr.select(flip, -cos_phi, cos_phi), dr.select(flip, -sin_phi, sin_phi)


def cube_point(h):
    """A point uniform in (0, 1)³ from one hash word (10 bits per axis)."""
    return mi.Vector3f(unit_interval(h & 0x3FF, 10),
                       unit_interval((h >> 10) & 0x3FF, 10),
                       unit_interval((h >> 20) & 0x3FF, 10))
