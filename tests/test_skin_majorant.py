"""Majorant grids of texel skins (projection 'skin'): W = 1 − h/(σ·span) in the prisms,
W_MISS outside them, bounded per cell through the skin's prism grid and height slabs
(:mod:`mi_hypertex.field.majorant._skin`)."""

import mitsuba as mi
import numpy as np
import pytest

from helpers import (PERLIN, block_z, check_z, grid_of, grid_plane, grid_scene, medium_of, seeds,
                     skin_medium, sphere_mesh, torus_mesh)
from mi_hypertex.field.majorant import MajorantGrid, verify_majorant

WORLEY = {"type": "noise", "basis": "worley", "fractal": "none", "frequency": 5.0,
          "amplitude": 1.5, "seed": 2}


CASES = {
    "sphere": (skin_medium(sphere_mesh(), alpha=0.0), 20),
    "sphere_perlin": (skin_medium(sphere_mesh(), perturbation=PERLIN, alpha=1.0), 16),
    "sphere_worley_boundary": (skin_medium(sphere_mesh(), perturbation=WORLEY, alpha=0.7,
                                    phi_at="boundary", profile="hard"), 16),
    "open_plane_perlin": (skin_medium(grid_plane(), span=0.2, perturbation=PERLIN, alpha=0.8), 20),
    "cotton_torus": (skin_medium(torus_mesh(), span=0.2, perturbation={**PERLIN, "octaves": 4,
                                                                "frequency": 6.0},
                          alpha=1.0), 24),
}


@pytest.mark.parametrize("name", list(CASES))
def test_dense_sampling_never_exceeds_the_skin_grid(name):
    d, res = CASES[name]
    medium = mi.load_dict(d)
    grid = grid_of(medium, res)
    assert grid is not None                                  # no fallback for skins
    check = verify_majorant(medium, grid, n=48, seed=3)
    assert check.valid, (name, check)
    assert check.mean_sigma_t > 0
    values = np.array(grid.values.array)
    assert values.max() <= float(medium.density[0]) * (1 + 1e-3)
    # cells beside a closed shell are proved empty (the plane's skin fills its box), and
    # the slabs' heights lower W⁺: the grid beats the global majorant
    if "plane" not in name:
        assert np.mean(values == 0) > 0.2, name
    gain = 1.2 if "plane" in name else 1.5
    assert check.tightness > gain * check.mean_sigma_t / float(medium.density[0]), name


def test_slab_heights_bound_w_below_one():
    # α = 0 on a plane: W = 1 − z/span, so a cell of the top half has W⁺ ≤ ~1/2 + a slab
    d = skin_medium(grid_plane(), span=0.4, alpha=0.0)
    medium = mi.load_dict(d)
    grid = grid_of(medium, 8)                               # (8, 8, 2) cells: z halves
    assert grid.resolution[2] == 2
    top = np.array(grid.values.array).reshape(2, 8, 8)[1]
    assert np.all(top[2:6, 2:6] <= 10.0 * (0.5 + 1 / 8 + 1e-2))
    assert verify_majorant(medium, grid, n=64).valid


def test_halved_skin_grid_is_caught():
    d, res = CASES["sphere_perlin"]
    medium = mi.load_dict(d)
    grid = grid_of(medium, res)
    lo, hi = grid.bbox_arrays
    low = MajorantGrid(mi.TensorXf(grid.values.array * 0.5, grid.values.shape), lo, hi)
    check = verify_majorant(medium, low, n=16)
    assert not check.valid and check.max_ratio > 1.2


def test_skin_grid_is_rebuilt_for_a_new_span_and_alpha():
    medium = mi.load_dict(skin_medium(sphere_mesh(), span=0.1, perturbation=PERLIN, alpha=0.5,
                               majorant_resolution=16))
    params = mi.traverse(medium)
    g1 = medium.majorant_grid()
    assert medium.majorant_grid() is g1
    for key, value in (("span", 0.2), ("alpha", 1.0)):
        params[key] = value
        params.update()
        g2 = medium.majorant_grid()
        assert g2 is not g1
        assert not np.allclose(g2.bbox_arrays[1], g1.bbox_arrays[1])   # taller prisms
        assert verify_majorant(medium, g2, n=16).valid, key
        g1 = g2


def test_skin_renders_the_same_with_and_without_the_grid():
    medium = skin_medium(sphere_mesh(), span=0.3, perturbation=PERLIN, alpha=0.8, albedo=0.6,
                  majorant_resolution=16)
    on, off = grid_scene(medium, True), grid_scene(medium, False)
    a, b = seeds(on, 6), seeds(off, 6, side=1)          # independent samples
    assert np.all(np.isfinite(a))
    check_z(block_z(a, None, b=b))
    assert abs(a.mean() / b.mean() - 1) < 0.03
    grid = medium_of(on).majorant_grid()
    assert np.mean(np.array(grid.values.array)) < 0.5 * float(medium_of(on).density[0])


def test_coarse_grid_on_a_fine_mesh_stays_valid():
    # one cell overlapping more prism-grid cells than are visited: the trivial bound
    medium = mi.load_dict(skin_medium(sphere_mesh(), perturbation=PERLIN, alpha=0.5))
    grid = grid_of(medium, 1)
    assert np.isclose(float(grid.values.array[0]), 10.0, rtol=1e-3)
    assert verify_majorant(medium, grid, n=256).valid
