"""Derivatives of rendered images through prbvolpath, in α and the noise parameters,
against the AD derivative of a deterministic ray-marched reference of the same image.

The reference integrates σt along each orthographic ray with a fine midpoint rule,
calling the medium's own ``get_scattering_coefficients`` (so both sides use one field),
and is differentiated by Dr.Jit's AD: an oracle with no Monte Carlo noise.
"""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import ortho_scene, sphere_medium

RES, HW, SUB, STEPS = 12, 1.6, 4, 384  # 4×4 rays a pixel: the reference converged


def marched_image(medium):
    """exp(−∫σt dz) for SUB×SUB rays per pixel of ``ortho_scene``'s film, pixel means."""
    n = RES * SUB
    c = ((np.arange(n) + 0.5) / n * 2 - 1) * HW
    xx, yy = np.meshgrid(c, c[::-1])
    zs = ((np.arange(STEPS) + 0.5) / STEPS * 2 - 1) * HW
    x = np.repeat(xx.ravel(), STEPS)
    y = np.repeat(yy.ravel(), STEPS)
    z = np.tile(zs, n * n)
    mei = dr.zeros(mi.MediumInteraction3f, len(x))
    mei.p = mi.Point3f(x.astype(np.float32), y.astype(np.float32), z.astype(np.float32))
    _, _, sigma_t = medium.get_scattering_coefficients(mei)
    depth = dr.block_sum(sigma_t[0], STEPS) * (2 * HW / STEPS)
    return dr.exp(-depth)  # width n*n, row-major like the film


def pixel_weights():
    w = np.random.default_rng(3).uniform(0.0, 2.0, (RES, RES))
    return w, np.repeat(np.repeat(w, SUB, 0), SUB, 1).ravel() / SUB ** 2


PARAMS = ["alpha", "perturbation.amplitude", "perturbation.offset",
          "perturbation.frequency"]


@pytest.mark.parametrize("name", PARAMS)
def test_prbvolpath_gradient_matches_marched_reference(name):
    medium = sphere_medium(profile="linear", density=3.0, albedo=0.0, alpha=0.6,
                           perturbation={"type": "noise", "frequency": 1.5,
                                         "fractal": "fbm", "octaves": 2, "seed": 5})
    scene = ortho_scene(medium, res=RES, spp=256, integrator="prbvolpath", half_width=HW)
    params = mi.traverse(scene)
    key = f"container.interior_medium.{name}"
    w_img, w_rays = pixel_weights()
    m = scene.shapes()[0].interior_medium()

    # reference: AD through the marched image (every component of a vector)
    value = params[key]
    dr.enable_grad(value)
    ref_img = marched_image(m)
    dr.backward(dr.sum(ref_img * mi.Float(w_rays.astype(np.float32))) / RES ** 2)
    exact = np.array(dr.grad(value), dtype=np.float64).ravel()
    dr.disable_grad(value)

    grads = []
    seeds = 8  # independent estimates; t-quantile 5.4 at 7 dof for 99.9 %
    for seed in range(seeds):
        dr.enable_grad(params[key])
        params.update()
        img = mi.render(scene, params, spp=128, seed=seed)
        weight = mi.TensorXf(np.repeat(w_img[..., None], 3, -1).astype(np.float32) / 3)
        dr.backward(dr.sum(img * weight, axis=None) / RES ** 2)
        grads.append(np.array(dr.grad(params[key]), dtype=np.float64).ravel())
        dr.set_grad(params[key], 0.0)
    mean, se = np.mean(grads, 0), np.std(grads, 0, ddof=1) / np.sqrt(seeds)
    assert np.all(np.isfinite(mean))
    assert np.max(np.abs(exact)) > 1e-3, "the test needs a visible derivative"
    assert np.all(np.abs(mean - exact) < 5.4 * se + 0.05 * np.abs(exact) + 1e-5), \
        (name, mean, se, exact)
