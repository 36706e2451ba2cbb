"""Majorant grids of a moved hypertexture (``to_world``, mi_hypertex.field.transform):
the grid in world space over the moved box, each cell bounded on a local box holding its
preimage (mi_hypertex.field.majorant._bounds.MovedBound), rebuilt when to_world changes."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import (PERLIN, blend, block_z, check_z, fur_ball, grid_of, grid_scene, medium_of,
                     seeds, skin_medium, teapot, torus_mesh)
from mi_hypertex.anim.keys import transform_matrix
from mi_hypertex.field.majorant import MajorantGrid, verify_majorant

MOVE = {"scale": 0.7, "rotate": [1, 2, 0.5, 37], "translate": [0.3, -0.2, 0.1]}


def moved(d, move=MOVE):
    return {**d, "to_world": mi.ScalarTransform4f(transform_matrix(move).tolist())}


def blend_one_moved():
    d = blend()
    d["a"] = moved(d["a"])                       # one member moved, one not
    return d


CASES = {"fur_ball": (moved(fur_ball()), 12, 30.0),
         "teapot_mesh": (moved(teapot()), 10, 10.0),
         "blend_one_moved": (blend_one_moved(), 10, 5.0)}


@pytest.mark.parametrize("name", list(CASES))
def test_moved_grid_bounds_dense_samples_and_is_useful(name):
    d, res, density = CASES[name]
    medium = mi.load_dict(d)
    grid = grid_of(medium, res)
    assert grid is not None
    # the grid covers the moved field's box (world space)
    np.testing.assert_allclose(grid.bbox_arrays[0], medium.field.bbox()[0])
    check = verify_majorant(medium, grid, n=48, seed=1)
    assert check.valid, (name, check)
    assert check.mean_sigma_t > 0
    assert grid.max_value() <= density * (1 + 1e-3)
    # far tighter than the global majorant (fur ball ~12x, teapot ~3.7x, blend ~7x)
    assert check.tightness > 2.0 * check.mean_sigma_t / density, (name, check)


def test_halved_moved_grid_is_caught():
    medium = mi.load_dict(CASES["fur_ball"][0])
    grid = grid_of(medium, 12)
    lo, hi = grid.bbox_arrays
    low = MajorantGrid(mi.TensorXf(grid.values.array * 0.5, grid.values.shape), lo, hi)
    check = verify_majorant(medium, low, n=16)
    assert not check.valid and check.max_ratio > 1.5


def test_grid_follows_to_world_through_traverse():
    medium = mi.load_dict({**CASES["fur_ball"][0], "majorant_resolution": 12})
    g1 = medium.majorant_grid()
    assert medium.majorant_grid() is g1                       # cached
    params = mi.traverse(medium)
    # a translation only: same cell counts, so the rebuild reuses the compiled kernels
    shifted = transform_matrix({**MOVE, "translate": [-0.4, 0.25, 0.0]})
    params["to_world"] = mi.Transform4f(shifted.tolist())
    params.update()
    dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        g2 = medium.majorant_grid()
        dr.sync_thread()
        history = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert g2 is not g1
    assert history and all(k.get("cache_hit") for k in history)
    np.testing.assert_allclose(g2.bbox_arrays[0] - g1.bbox_arrays[0], [-0.7, 0.45, -0.1],
                               atol=1e-5)
    assert verify_majorant(medium, g2, n=16).valid
    # the old grid does not bound the moved medium: staleness would be caught
    assert not verify_majorant(medium, g1, n=16).valid
    # a new rotation and scale: rebuilt and still sound
    params["to_world"] = mi.Transform4f(transform_matrix(
        {"scale": 1.1, "rotate": [0, 1, 1, 70], "translate": [0.1, 0, 0]}).tolist())
    params.update()
    g3 = medium.majorant_grid()
    assert g3 is not g2 and verify_majorant(medium, g3, n=16).valid


def test_moved_images_with_and_without_the_grid_agree():
    medium = moved(fur_ball(majorant_resolution=16))
    on, off = grid_scene(medium, True), grid_scene(medium, False)
    a, b = seeds(on, 6), seeds(off, 6, side=1)          # independent samples
    assert np.all(np.isfinite(a))
    check_z(block_z(a, None, b=b))
    assert abs(a.mean() / b.mean() - 1) < 0.03
    grid = medium_of(on).majorant_grid()
    assert grid is not None
    assert np.mean(np.array(grid.values.array)) < 0.5 * float(medium_of(on).density[0])


def test_moved_skin_grid_bounds_dense_samples():
    # a texel skin moved by to_world: the skin's own cells mapped like the others
    d = skin_medium(torus_mesh(), perturbation=PERLIN, alpha=1.0)
    axis = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
    d["to_world"] = (mi.ScalarTransform4f().translate([0.3, -0.2, 0.1])
                     .rotate(axis.tolist(), 37).scale([0.8, 0.8, 0.8]))
    medium = mi.load_dict(d)
    medium.majorant_resolution = 16
    report = verify_majorant(medium, medium.majorant_grid(), n=8)
    assert report.max_ratio <= 1.0
    assert report.tightness > 0.1
