"""``mi_hypertex.bake.bake_medium``: the field baked into Mitsuba's ``heterogeneous`` medium.

Mitsuba's ``gridvolume`` puts value [k, j, i] (numpy order z, y, x) at the *voxel centre*
((i, j, k) + ½)/res of its unit cube and clamps beyond the outermost centres (checked
below on a grid whose values are their own indices), so the bake samples the field at
the voxel centres of ``medium.bbox()``.
"""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import block_means, ortho_scene, points, renders, sphere_medium
from mi_hypertex.bake import bake_medium, voxel_centres
from mi_hypertex.field.profile import density_profile


def _interaction(p):
    it = dr.zeros(mi.Interaction3f, len(p))
    it.p = points(p)
    return it


def test_gridvolume_samples_sit_at_voxel_centres():
    # Values = x index: at local x = (i + ½)/n the volume returns exactly i, and halfway
    # between two centres the mean; below the first centre it clamps to 0.
    n = 4
    grid = np.zeros((n, n, n, 1), np.float32)
    grid[..., 0] = np.arange(n)[None, None, :]
    vol = mi.load_dict({"type": "gridvolume", "grid": mi.VolumeGrid(grid)})
    x = np.array([0.0, 0.125, 0.25, 0.375, 0.875, 1.0])
    p = np.stack([x, np.full_like(x, 0.5), np.full_like(x, 0.5)], -1)
    got = np.array(vol.eval_1(_interaction(p)))
    assert np.allclose(got, [0.0, 0.0, 0.5, 1.0, 3.0, 3.0], atol=1e-6), got


@pytest.fixture(scope="module")
def box_medium():
    # A box boundary (not centred, not cubic) and a non-cubic grid: any mix-up of the
    # axes, of the numpy order or of centres vs corners shows.
    to_world = mi.ScalarTransform4f().translate([0.3, -0.2, 0.1]) @ \
        mi.ScalarTransform4f().scale([1.2, 0.8, 0.6])
    return mi.load_dict({
        "type": "hypertexture", "boundary": {"type": "cube", "to_world": to_world},
        "skeleton": "segment 0 -0.2 0.1 0.6 -0.2 0.1", "profile": "power",
        "exponent": 1.5, "density": 4.0, "alpha": 0.6,
        "perturbation": {"type": "uniform", "value": 0.0},     # σ = 1.3 < 1 + α: zeros
        "albedo_skeleton": {"type": "rgb", "value": [0.9, 0.1, 0.3]},
        "albedo_boundary": {"type": "rgb", "value": [0.2, 0.7, 0.5]}})


def test_baked_values_are_the_field_at_voxel_centres(box_medium):
    res = (9, 7, 5)
    baked = bake_medium(box_medium, res)
    sigma = np.array(baked["sigma_t"]["grid"]).reshape(5, 7, 9)
    albedo = np.array(baked["albedo"]["grid"]).reshape(5, 7, 9, 3)
    assert baked["type"] == "heterogeneous" and baked["scale"] == pytest.approx(4.0)

    centres = voxel_centres(box_medium.bbox(), res)
    lo, hi = np.array(box_medium.bbox().min), np.array(box_medium.bbox().max)
    k, j, i = 3, 5, 2
    expected = lo + (np.array([i, j, k]) + 0.5) / np.array(res) * (hi - lo)
    assert np.allclose(centres[k, j, i], expected, atol=1e-6)

    flat = centres.reshape(-1, 3)
    w = box_medium.field.eval(points(flat)).w
    ref = np.array(density_profile("power", w, box_medium.exponent)).reshape(sigma.shape)
    assert np.allclose(sigma, ref, atol=1e-6)
    assert sigma.max() > 0.5 and (sigma == 0).sum() > 20        # a real, non-trivial field
    t = np.clip(np.array(w), 0, 1).reshape(sigma.shape)[..., None]
    ramp = (1 - t) * np.array([0.2, 0.7, 0.5]) + t * np.array([0.9, 0.1, 0.3])
    assert np.allclose(albedo, ramp, atol=1e-5)

    # Mitsuba's own gridvolume, with the baked to_world, returns the baked values at
    # the world voxel centres: the grid lies where the bake sampled the field.
    vol = mi.load_dict(baked["sigma_t"])
    got = np.array(vol.eval_1(_interaction(flat))).reshape(sigma.shape)
    assert np.allclose(got, sigma, atol=1e-5)


def test_baked_sphere_matches_closed_form():
    # Unperturbed sphere with a point skeleton at the centre: W = 1 − r.
    medium = mi.load_dict(sphere_medium(profile="linear", density=2.0))
    baked = bake_medium(medium, 16)
    r = np.linalg.norm(voxel_centres(medium.bbox(), 16), axis=-1)
    assert np.allclose(np.array(baked["sigma_t"]["grid"]), np.clip(1 - r, 0, 1), atol=1e-6)


def _block_stats(imgs, block=4):
    """Block means of the grey image over independent renders (n, H, W, 3) and their
    standard errors from the per-pixel variance across renders, pooled over the block
    (box-filtered pixels are independent: n·block² − block² degrees of freedom)."""
    g = imgs.mean(-1)
    var = g.var(0, ddof=1)
    return (block_means(g.mean(0), block),
            np.sqrt(block_means(var, block) / (len(g) * block * block)),
            np.sqrt(var.mean() / (len(g) * var.size)))


def test_baked_64_renders_like_the_procedural_medium():
    # Smooth field (linear profile, no noise), scattering and absorbing, 16×16 pixels.
    # The only bias of the bake is trilinear interpolation of 1 − r on voxels of
    # h = 2/64: exact where the field is linear, off by O(h) only within one voxel of
    # the kinks at r = 0 and r = 1, which changes a chord's optical depth by about
    # density·h² ≈ 3e-3 — a pixel change of ~0.1 %, far below the standard errors here
    # (~1e-3 per block, ~2.5e-4 for the image mean).  A density (scale) wrong by 5 %
    # moves the image mean by ~10 standard errors, so the z-tests below have teeth.
    kw = dict(res=16, spp=128, half_width=1.3, max_depth=16)
    medium = sphere_medium(profile="linear", density=3.0, albedo=0.6)
    procedural = ortho_scene(medium, **kw)
    grid = bake_medium(mi.load_dict(medium), 64)
    baked = ortho_scene(grid, **kw)
    a, b = renders(procedural, 8), renders(baked, 8)
    (ma, sa, ta), (mb, sb, tb) = _block_stats(a), _block_stats(b)
    z = (ma - mb) / np.sqrt(sa ** 2 + sb ** 2 + 1e-10)   # corners: both exactly 1
    assert np.max(np.abs(z)) < 4.5, z
    z_mean = (a.mean(-1).mean() - b.mean(-1).mean()) / np.sqrt(ta ** 2 + tb ** 2)
    assert abs(z_mean) < 4.5, z_mean
    # and the medium is visible at all: the centre is much darker than the corners
    assert ma[1:3, 1:3].mean() < 0.8 * ma[0, 0]


def test_rejects_bad_input():
    with pytest.raises(ValueError, match="resolution"):
        bake_medium(mi.load_dict(sphere_medium()), 1)
    with pytest.raises(TypeError, match="hypertexture"):
        bake_medium(mi.load_dict({"type": "homogeneous"}), 8)
