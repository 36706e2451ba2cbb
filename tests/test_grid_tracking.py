"""Majorant grids inside hypertexture_volpath (issue 6 §3, §4): grid tracking against
the global majorant (same image, same derivatives), soundness under a deformation, and
a deliberately low grid detected (dense sampling, the debug mode, biased images)."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import (SIDE, assert_mean_agrees, block_z, check_z, fur_ball, grad_backward, grid_of, grid_scene, medium_of,
                     seeds, sphere_medium, turbulent)

from mi_hypertex.field.majorant import MajorantGrid, verify_majorant
from mi_hypertex.plugins.medium import CHECK_MAJORANT_ENV

INTEGRATOR = "hypertexture_volpath"
SPRING = {"type": "particle_deformation", "stiffness": 10.0, "friction": 2.0,
          "gravity": [0.0, -2.0, 0.0], "wind_strength": 3.0, "spacing": 0.25,
          "cutoff": 0.8, "time": 0.5}
BURNING = {"type": "particle_deformation", "mode": "burning", "time": 0.5}


def _fire(**kw):
    """A small emissive, scattering turbulent sphere (the fire's ingredients)."""
    return turbulent(albedo=0.3,
                     emission_skeleton={"type": "rgb", "value": [4.0, 2.0, 0.5]},
                     emission_boundary={"type": "rgb", "value": [1.0, 0.1, 0.0]}, **kw)


@pytest.mark.parametrize("name, medium", [("fur_ball", fur_ball(majorant_resolution=16)),
                                          ("fire", _fire(majorant_resolution=16))])
def test_grid_and_global_majorant_render_the_same_image(name, medium):
    on, off = grid_scene(medium, True), grid_scene(medium, False)
    a, b = seeds(on, 6), seeds(off, 6, side=1)          # independent samples
    assert np.all(np.isfinite(a))
    check_z(block_z(a, None, b=b))
    assert abs(a.mean() / b.mean() - 1) < 0.03, name
    # the grid was used: it is far below the global majorant on most cells
    grid = medium_of(on).majorant_grid()
    assert np.mean(np.array(grid.values.array)) < 0.5 * float(medium_of(on).density[0])


def test_density_and_alpha_gradients_with_and_without_the_grid_agree():
    # 12 seeds a side: with 8 the density power guard sat at its limit (se 0.000556
    # against 0.00056, with or without derivative_nee)
    med = fur_ball(majorant_resolution=16, albedo=0.5)
    grads = {}
    for side, grid in enumerate((True, False)):        # independent seeds per side
        scene = grid_scene(med, grid, res=8, spp=16)
        for key in ("density", "alpha"):
            grads[grid, key] = [grad_backward(scene, f"container.interior_medium.{key}",
                                              side * SIDE + s, 16) for s in range(12)]
    for key in ("density", "alpha"):
        assert_mean_agrees(grads[True, key], b=grads[False, key], rel=0.03)


@pytest.mark.parametrize("deformation", [SPRING, BURNING], ids=["spring", "burning"])
def test_grid_of_a_deformed_medium_is_a_majorant_and_follows_time(deformation):
    medium = mi.load_dict(fur_ball(deformation=deformation))
    grid = grid_of(medium, 12)
    assert grid is not None
    check = verify_majorant(medium, grid, n=24, seed=1)
    assert check.valid and check.mean_sigma_t > 0, check
    assert check.tightness > 2 * check.mean_sigma_t / 30.0      # still far below density
    assert np.allclose(grid.bbox_arrays[0], medium.bbox_arrays[0])   # the deformed box
    params = mi.traverse(medium)
    params[next(k for k in params.keys() if k.endswith("deformation.time"))] = 1.2
    params.update()
    moved = medium.majorant_grid()
    assert moved is not grid
    assert verify_majorant(medium, moved, n=24, seed=2).valid
    assert medium.majorant_grid() is moved                    # cached until the next change


def test_deformed_medium_renders_the_same_with_and_without_the_grid():
    med = fur_ball(majorant_resolution=16, deformation=SPRING)
    check_z(block_z(seeds(grid_scene(med, True), 6), None,
                    b=seeds(grid_scene(med, False), 6, side=1)))


def _halve(medium):
    """Replace the medium's cached grid by one at half its values (a wrong majorant)."""
    grid = medium.majorant_grid()
    key = medium._majorant[0]
    low = MajorantGrid(mi.TensorXf(grid.values.array * 0.5, grid.values.shape),
                       *grid.bbox_arrays, grid.subdivision)
    medium._majorant = (key, low)
    return low


def test_low_grid_is_caught_by_sampling_and_biases_images():
    medium = mi.load_dict(fur_ball(majorant_resolution=16))
    assert not verify_majorant(medium, _halve(medium), n=8).valid
    # an absorbing hard ball: the halved grid halves the optical depth it tracks
    ball = sphere_medium(profile="hard", density=2.0, albedo=0.0, majorant_resolution=16)
    scene_on = grid_scene(ball, True)
    low = _halve(medium_of(scene_on))
    assert not verify_majorant(medium_of(scene_on), low, n=8).valid
    biased = seeds(scene_on, 6)              # the render reuses the (low) cached grid
    assert medium_of(scene_on).majorant_grid() is low
    ref = seeds(grid_scene(ball, False), 6, side=1)
    z = block_z(biased, None, b=ref)
    assert np.mean(z[np.isfinite(z)] ** 2) > 10
    assert biased.mean() > 1.03 * ref.mean()          # the ball looks thinner


def test_debug_mode_checks_every_new_grid(monkeypatch):
    from mi_hypertex.field.majorant import WUpperGrid
    medium = mi.load_dict(fur_ball(majorant_resolution=8))
    monkeypatch.setenv(CHECK_MAJORANT_ENV, "4")
    assert medium.majorant_grid() is not None            # a sound grid passes
    build = WUpperGrid.majorant

    def low(self, *args):
        grid = build(self, *args)
        return MajorantGrid(mi.TensorXf(grid.values.array * 0.5, grid.values.shape),
                            *grid.bbox_arrays, grid.subdivision)

    monkeypatch.setattr(WUpperGrid, "majorant", low)
    medium.density = dr.opaque(mi.Float, 31.0)            # a new grid is built: caught
    with pytest.raises(RuntimeError, match="majorant grid below"):
        medium.majorant_grid()


def test_majorant_grid_parameter_is_checked():
    with pytest.raises(Exception, match="hypertexture_volpath: 'majorant_grid' must be"):
        mi.load_dict({"type": INTEGRATOR, "majorant_grid": 3})
    assert "majorant_grid = False" in str(mi.load_dict({"type": INTEGRATOR,
                                                        "majorant_grid": False}))


def test_zero_resolution_uses_the_global_majorant():
    medium = mi.load_dict(sphere_medium(majorant_resolution=0, density=2.0))
    assert medium.majorant_grid() is None
    scene = grid_scene(sphere_medium(majorant_resolution=0, density=2.0, albedo=0.0), True)
    assert np.all(np.isfinite(seeds(scene, 1)))
