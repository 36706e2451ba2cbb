"""A fit's renders are bitwise reproducible from their seed (issue 12).

The fur ball's film has a Gaussian filter: Mitsuba's ``ImageBlock.put`` adds each sample
into a 5 × 5 footprint with floating-point atomics, whose order across the LLVM
backend's threads varies, so two residuals at one seed differed by ~1 ulp in a few hundred
pixels and LM's accept/stop decisions (and a fit's result: 1.78 % vs 8.05 %) with them.
The fit now fills the film through :mod:`mi_hypertex.splat` (a gather in a fixed order);
the oracle for its values is Mitsuba's own ``ImageBlock.put``."""

from __future__ import annotations

import os

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_hypertex import splat
from mi_hypertex.fit import Objective, l2, resolve

SCENES = os.path.join(os.path.dirname(__file__), "..", "scenes")


def _fur_objective(res=32):
    scene = mi.load_file(os.path.join(SCENES, "fur_ball.xml"), resx=res, resy=res, spp=4,
                         integrator="hypertexture_volpath", alpha=0.7, density=24)
    assert scene.sensors()[0].film().rfilter().radius() > 0.5   # the Gaussian filter
    target = np.zeros((res, res, 3))
    return Objective(scene, resolve(mi.traverse(scene), "alpha,density"),
                     [(scene.sensors()[0], target)], scene.integrator(), 4, l2())


def test_fur_ball_residuals_and_jacobians_repeat_bitwise():
    obj = _fur_objective()
    theta = obj.start
    rs = [obj.residual(theta, 7) for _ in range(4)]
    for r in rs[1:]:
        assert np.array_equal(r, rs[0]), \
            f"residuals differ by up to {np.abs(r - rs[0]).max():.3g}"
    (r1, J1), (r2, J2) = obj.residual_jacobian(theta, 7), obj.residual_jacobian(theta, 7)
    assert np.array_equal(r1, r2) and np.array_equal(J1, J2)
    assert np.array_equal(r1, rs[0])          # the Jacobian's primal is the residual's


def _film(rfilter, res=(12, 9)):
    film = mi.load_dict({"type": "hdrfilm", "width": res[0], "height": res[1],
                         "rfilter": {"type": rfilter}, "pixel_format": "rgba"})
    film.prepare([])
    return film


def _samples(film, spp, seed=3):
    """Positions laid out as ``ADIntegrator.sample_rays`` lays them out (spp consecutive
    samples per pixel, the last offset on the pixel's far edge) and random values."""
    w, h = (int(v) for v in film.crop_size())
    rng = np.random.default_rng(seed)
    pix = np.repeat(np.arange(w * h), spp)
    u = rng.random((w * h * spp, 2)).astype(np.float32)
    u[::7] = np.float32(1.0) - np.float32(2.0 ** -24)        # may round to pixel + 1
    pos = mi.Point2f((pix % w + u[:, 0]).astype(np.float32),
                     (pix // w + u[:, 1]).astype(np.float32))
    vals = [mi.Float(rng.normal(size=w * h * spp).astype(np.float32)) for _ in range(4)]
    return pos, vals + [mi.Float(np.ones(w * h * spp, np.float32))]


@pytest.mark.parametrize("rfilter", ["gaussian", "box", "tent"])
@pytest.mark.parametrize("spp", [1, 4, 32])
def test_block_equals_imageblock_put(rfilter, spp):
    film = _film(rfilter)
    pos, vals = _samples(film, spp)
    ref = film.create_block()
    ref.set_coalesce(spp >= 4)
    ref.put(pos, vals)
    want = np.array(ref.tensor())
    got = [np.array(splat.deterministic_block(film.create_block(), film, pos, vals,
                                              spp).tensor()) for _ in range(2)]
    assert got[0].shape == want.shape
    assert np.array_equal(got[0], got[1])
    scale = np.abs(want).max()
    np.testing.assert_allclose(got[0], want, rtol=0, atol=4e-6 * scale)   # ≤ 20 ulps seen


def test_develop_equals_films_own():
    film = _film("gaussian")
    pos, vals = _samples(film, 4)
    rgb = mi.Color3f(vals[0], vals[1], vals[2])
    valid = vals[3] > 0
    img = np.array(splat.develop(film, pos, rgb, valid, [], mi.Color0f(), 4))
    block = film.create_block()
    mi.ad.integrators.common.ADIntegrator._splat_to_block(
        block, film, pos, value=rgb, weight=1.0,
        alpha=dr.select(valid, mi.Float(1), mi.Float(0)), aovs=[], wavelengths=mi.Color0f())
    film.put_block(block)
    want = np.array(film.develop())
    np.testing.assert_allclose(img, want, rtol=0, atol=1e-5 * np.abs(want).max())


@pytest.mark.parametrize("rfilter", ["gaussian", "box"])
@pytest.mark.parametrize("sample_border", [False, True])
def test_block_of_a_cropped_film_equals_imageblock_put(rfilter, sample_border):
    film = mi.load_dict({"type": "hdrfilm", "width": 16, "height": 12, "crop_offset_x": 3,
                         "crop_offset_y": 2, "crop_width": 9, "crop_height": 7,
                         "sample_border": sample_border, "rfilter": {"type": rfilter},
                         "pixel_format": "rgba"})
    film.prepare([])
    origin, (gw, gh) = splat._sample_grid(film)
    spp, rng = 4, np.random.default_rng(1)
    pix = np.repeat(np.arange(gw * gh), spp)
    u = rng.random((gw * gh * spp, 2)).astype(np.float32)
    pos = mi.Point2f((pix % gw + origin[0] + u[:, 0]).astype(np.float32),
                     (pix // gw + origin[1] + u[:, 1]).astype(np.float32))
    vals = [mi.Float(rng.normal(size=gw * gh * spp).astype(np.float32)) for _ in range(4)]
    vals.append(mi.Float(np.ones(gw * gh * spp, np.float32)))
    ref = film.create_block()
    ref.put(pos, vals)
    want = np.array(ref.tensor())
    got = np.array(splat.deterministic_block(film.create_block(), film, pos, vals,
                                             spp).tensor())
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=0, atol=4e-6 * np.abs(want).max())
