"""Proved enclosures of the solid noise over boxes (``noise.box_interval``) and their use
by the majorant grid (issue 6 §3): dense samples never leave the enclosure, and on the
fire it is tighter than the Lipschitz bound it refines."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import sphere_medium
from mi_hypertex.field.majorant import build_majorant_grid, verify_majorant
from mi_hypertex.field.majorant._bounds import NoiseSpread
from mi_hypertex.noise import SolidNoise, box_interval
from mi_hypertex.noise._interval import perlin_box
from mi_hypertex.noise._lattice import octave_key
from mi_hypertex.noise._perlin import perlin

SAMPLES = 48          # per box


def _point(a):
    return mi.Point3f(np.ascontiguousarray(a.T, dtype=np.float32))


def _random_boxes(rng, count, spread=2.0, lattice=False):
    """Boxes of many sizes (10⁻³…1 per axis, anisotropic); ``lattice``: centred near
    integer lattice faces, so most of them straddle cell borders."""
    c = rng.uniform(-spread, spread, (count, 3))
    if lattice:
        c = np.round(c) + rng.normal(0.0, 0.05, (count, 3))
    size = 10.0 ** rng.uniform(-3.0, 0.0, (count, 1)) * rng.uniform(0.2, 1.0, (count, 3))
    return c - size / 2, c + size / 2


def _sample(rng, lo, hi, fn):
    """fn at SAMPLES points per box (uniform, plus the 8 corners): (min, max) per box."""
    u = rng.uniform(0.0, 1.0, (len(lo), SAMPLES, 3))
    u[:, :8] = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])
    pts = (lo[:, None, :] + u * (hi - lo)[:, None, :]).reshape(-1, 3)
    v = np.array(fn(pts)).reshape(len(lo), SAMPLES)
    return v.min(axis=1), v.max(axis=1)


def test_perlin_octave_enclosure_contains_samples_across_cell_borders():
    rng = np.random.default_rng(0)
    lo, hi = _random_boxes(rng, 3000, spread=6.0, lattice=True)
    key = octave_key(dr.opaque(mi.UInt32, 11), 0)
    c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    n_lo, n_hi, ok = perlin_box(mi.Vector3f(_point(c)), mi.Vector3f(_point(h)), key)
    n_lo, n_hi, ok = (np.array(x) for x in (n_lo, n_hi, ok))
    v_lo, v_hi = _sample(rng, lo, hi, lambda p: perlin(mi.Vector3f(_point(p)), key, False)[0])
    assert ok.mean() > 0.5                      # most boxes meet ≤ 2 cells per axis
    straddle = np.any(np.floor(lo) != np.floor(hi), axis=1) & ok
    assert straddle.sum() > 500                 # the cut into pieces is exercised
    assert np.all(v_lo[ok] >= n_lo[ok] - 1e-5)
    assert np.all(v_hi[ok] <= n_hi[ok] + 1e-5)
    assert np.all((n_lo >= -1.0) & (n_hi <= 1.0) & (n_lo <= n_hi))
    # small boxes: the enclosure is nearly the sampled range (first-order tight)
    small = np.max(hi - lo, axis=1) < 0.01
    assert np.mean((n_hi - n_lo)[small]) < 3.0 * np.mean((v_hi - v_lo)[small]) + 1e-3
    # every size: the vertex form keeps it within 30 % of the sampled range on average
    # (1.22 measured; the products of intervals it replaced gave 1.41)
    assert np.mean((n_hi - n_lo)[ok]) < 1.3 * np.mean((v_hi - v_lo)[ok])


@pytest.mark.parametrize("fractal, amplitude", [("none", 1.0), ("fbm", -1.2), ("fbm", 0.4),
                                                ("turbulence", -1.2), ("turbulence", 2.0),
                                                ("squared_turbulence", -0.8)])
def test_fractal_enclosure_contains_samples(fractal, amplitude):
    rng = np.random.default_rng(int(100 * abs(amplitude)) + len(fractal))
    noise = SolidNoise(basis="perlin", fractal=fractal, octaves=4, frequency=(2.5, 1.5, 4.0),
                       offset=(0.3, -1.7, 12.0), amplitude=amplitude, lacunarity=2.1,
                       gain=0.55, seed=7)
    lo, hi = _random_boxes(rng, 1500)
    p_lo, p_hi = (np.array(x) for x in box_interval(noise, _point(lo), _point(hi)))
    v_lo, v_hi = _sample(rng, lo, hi, lambda p: noise.eval(_point(p)))
    assert np.all(v_lo >= p_lo - 1e-5) and np.all(v_hi <= p_hi + 1e-5)
    assert np.all((p_lo >= -1.0) & (p_hi <= 1.0))
    small = np.max(hi - lo, axis=1) < 0.01      # not the trivial [−1, 1]
    assert np.mean((p_hi - p_lo)[small]) < 0.5


def test_worley_enclosure_contains_samples():
    rng = np.random.default_rng(5)
    noise = SolidNoise(basis="worley", fractal="turbulence", octaves=2, frequency=3.0,
                       amplitude=-1.5, worley_feature="f2_minus_f1", seed=2)
    lo, hi = _random_boxes(rng, 800)
    p_lo, p_hi = (np.array(x) for x in box_interval(noise, _point(lo), _point(hi)))
    v_lo, v_hi = _sample(rng, lo, hi, lambda p: noise.eval(_point(p)))
    assert np.all(v_lo >= p_lo - 1e-5) and np.all(v_hi <= p_hi + 1e-5)


def test_fire_enclosure_is_tighter_than_the_lipschitz_bound():
    """On the fireball's noise and the sub-box size of a 32³ grid, Φ⁻ from the
    enclosure is never below the Lipschitz bound's Φ(c) − ω(h) and far above on average."""
    rng = np.random.default_rng(3)
    noise = SolidNoise(basis="perlin", fractal="turbulence", octaves=5, frequency=2.5,
                       amplitude=-1.2, seed=7)
    c = rng.uniform(-2.0, 2.0, (20000, 3))
    size = 4.1 / 160
    lo, hi = c - size / 2, c + size / 2
    new = np.array(box_interval(noise, _point(lo), _point(hi))[0])
    spread = NoiseSpread(noise)(mi.Float(0.5 * size * np.sqrt(3.0)))
    old = np.array(dr.maximum(noise.eval(_point(c)) - spread, -1.0))
    v_lo, _ = _sample(rng, lo[:2000], hi[:2000], lambda p: noise.eval(_point(p)))
    assert np.all(v_lo >= new[:2000] - 1e-5)
    assert np.all(new >= old - 1e-4)
    assert np.mean(v_lo[:2000] - new[:2000]) < 0.7 * np.mean(v_lo[:2000] - old[:2000])


def fire_like(fractal="turbulence", **kw):
    """The fireball (scenes/fireball.xml): Perlin turbulence, 5 octaves, negative
    amplitude, Φ at P, power profile."""
    return sphere_medium(perturbation={"type": "noise", "basis": "perlin",
                                       "fractal": fractal, "octaves": 5,
                                       "frequency": 2.5, "amplitude": -1.2, "seed": 7},
                         alpha=1.0, phi_at="point", profile="power", exponent=1.5,
                         density=6.0, **kw)


@pytest.mark.parametrize("fractal", ["turbulence", "squared_turbulence", "fbm"])
def test_grid_with_the_enclosure_bounds_the_fire(fractal):
    medium = mi.load_dict(fire_like(fractal))
    grid = build_majorant_grid(medium.field, 12, medium.density, medium.profile,
                               medium.exponent, noise_of=medium._noise_of, budget=1 << 17)
    check = verify_majorant(medium, grid, n=24)
    assert check.valid, (check.max_ratio, check.worst_point)
    assert check.max_ratio > 0.5                # not trivially loose


@pytest.mark.parametrize("mode", ["spring", "burning"])
def test_grid_with_the_enclosure_bounds_the_deformed_fire(mode):
    """Spring: the enclosure on the preimage box; burning: on the box grown by Ω⁻¹'s
    offset range (only Φ's argument moves)."""
    deformation = {"type": "particle_deformation", "mode": mode, "time": 0.5,
                   "wind_strength": 3.0, "spacing": 0.3}
    medium = mi.load_dict(fire_like(deformation=deformation))
    grid = build_majorant_grid(medium.field, 10, medium.density, medium.profile,
                               medium.exponent, noise_of=medium._noise_of, budget=1 << 16)
    check = verify_majorant(medium, grid, n=24, seed=4)
    assert check.valid and check.mean_sigma_t > 0, (check.max_ratio, check.worst_point)
