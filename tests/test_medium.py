"""The ``hypertexture`` medium inside Mitsuba's integrators, against closed forms and
Mitsuba's own homogeneous medium."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import (assert_mean_agrees, block_means, block_z, check_z, jit_kernels,
                     linear_ball_depth, ortho_scene, pixel_impact, points, render, seeds,
                     sphere_medium)

INTEGRATORS = ["volpath", "volpathmis", "prbvolpath"]
RES, HW = 16, 1.6


def binomial_z(img, expected, spp, block=4):
    """z-scores of block means of a transmittance image whose per-sample estimates are
    0/1 (delta tracking in an absorbing medium) against the expected transmittance."""
    m = block_means(img.mean(axis=-1), block)
    e = block_means(expected, block)
    n = spp * block * block
    se = np.sqrt(np.maximum(e * (1 - e), 1e-4) / n)
    return (m - e) / se


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_absorbing_hard_ball_transmittance(integrator):
    # α = 0, hard profile: a ball of constant σt, T = exp(−σt·2·sqrt(1 − b²)).
    density, spp = 1.5, 128
    scene = ortho_scene(sphere_medium(profile="hard", density=density, albedo=0.0),
                        res=RES, spp=spp, integrator=integrator, half_width=HW)
    b = pixel_impact(RES, HW)
    expected = np.exp(-2 * density * np.sqrt(np.maximum(1 - b * b, 0))).mean(-1)
    z = binomial_z(render(scene), expected, spp)
    assert np.max(np.abs(z)) < 4.5, z


@pytest.mark.parametrize("phi", [-0.4, 0.6])
def test_absorbing_linear_ball_with_perturbation(phi):
    # Constant Φ through a generic texture: the linear-profile ball of radius σ.
    alpha, density, spp = 0.5, 3.0, 128
    medium = sphere_medium(profile="linear", density=density, albedo=0.0, alpha=alpha,
                           perturbation={"type": "uniform", "value": phi})
    scene = ortho_scene(medium, res=RES, spp=spp, half_width=HW)
    rho = 1 + alpha * (1 - phi) / 2
    expected = np.exp(-linear_ball_depth(pixel_impact(RES, HW), rho, density)).mean(-1)
    z = binomial_z(render(scene), expected, spp)
    assert np.max(np.abs(z)) < 4.5, z


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_white_furnace(integrator):
    # Albedo 1 under a unit environment: every pixel is 1 in expectation, however the
    # medium scatters.  Tolerances from the spread over independent renders.
    medium = sphere_medium(profile="linear", density=8.0, albedo=1.0, alpha=0.6,
                           perturbation={"type": "noise", "frequency": 3.0})
    imgs = seeds(ortho_scene(medium, res=RES, spp=32, integrator=integrator,
                             half_width=HW, max_depth=-1), 10)
    assert np.all(np.isfinite(imgs))
    check_z(block_z(imgs, np.ones(imgs.shape[1:])), dof=9)
    assert abs(imgs.mean() - 1.0) < 0.02


def test_matches_homogeneous_medium_at_alpha_zero():
    # α = 0, hard profile, point skeleton at the centre: exactly a homogeneous ball.
    kw = dict(res=RES, spp=64, half_width=HW, max_depth=16)
    ours = ortho_scene(sphere_medium(profile="hard", density=2.0, albedo=0.7, alpha=0.0,
                                     perturbation={"type": "noise"}), **kw)
    ref = ortho_scene({"type": "homogeneous", "sigma_t": 2.0, "albedo": 0.7},
                      container={"type": "sphere"}, **kw)
    a, b = seeds(ours, 6), seeds(ref, 6, side=1)        # independent samples
    check_z(block_z(a, None, b=b))
    assert abs(a.mean() - b.mean()) < 0.01


def test_dl_dalpha_prbvolpath_matches_closed_form():
    # L = mean pixel transmittance of the linear ball of radius ρ = 1 + α(1 − Φ)/2.
    phi, alpha, density, spp = -0.4, 0.5, 3.0, 256
    medium = sphere_medium(profile="linear", density=density, albedo=0.0, alpha=alpha,
                           perturbation={"type": "uniform", "value": phi})
    scene = ortho_scene(medium, res=RES, spp=spp, integrator="prbvolpath", half_width=HW)
    b = pixel_impact(RES, HW)

    def loss(a):
        return np.exp(-linear_ball_depth(b, 1 + a * (1 - phi) / 2, density)).mean()

    h = 1e-4
    exact = (loss(alpha + h) - loss(alpha - h)) / (2 * h)
    params = mi.traverse(scene)
    key = "container.interior_medium.alpha"
    grads = []
    for seed in range(4):
        dr.enable_grad(params[key])
        params.update()
        img = mi.render(scene, params, spp=spp, seed=seed)
        dr.backward(dr.mean(img, axis=None))
        grads.append(float(dr.grad(params[key])[0]))
        dr.set_grad(params[key], 0.0)
    assert_mean_agrees(grads, exact)


def test_parameters_change_without_recompiling():
    medium = sphere_medium(profile="linear", density=4.0, albedo=0.5, alpha=0.3,
                           perturbation={"type": "noise", "fractal": "fbm", "octaves": 3})
    scene = ortho_scene(medium, res=8, spp=4, half_width=HW)
    params = mi.traverse(scene)
    first, before = jit_kernels(scene)
    params["container.interior_medium.alpha"] = 0.8
    params["container.interior_medium.density"] = 6.0
    params["container.interior_medium.albedo.value"] = 0.9
    params["container.interior_medium.perturbation.offset"] = mi.Vector3f(1.0, 2.0, 3.0)
    params["container.interior_medium.perturbation.frequency"] = mi.Vector3f(2.0, 2.5, 3.0)
    params.update()
    second, after = jit_kernels(scene)
    big = {h for h, n in after.items() if n > 100}
    assert big and big <= set(before), "a parameter change recompiled the render kernel"
    assert not np.allclose(first, second)


def largest_kernel(scene):
    render(scene)  # warm-up, so the recorded launch is the render itself
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        render(scene, seed=1)
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    return max(k["operation_count"] for k in history if k["type"] == dr.KernelType.JIT)


def test_kernel_holds_only_what_the_scene_uses():
    plain = sphere_medium(profile="hard", density=2.0)
    full = sphere_medium(skeleton="point 0 0 0; segment -0.3 0 0 0.3 0 0; "
                                  "triangle 0 0.2 0 0.2 0.3 0 -0.2 0.3 0",
                         projection="smooth", smoothing=0.2, profile="power",
                         perturbation={"type": "noise", "fractal": "turbulence",
                                       "octaves": 4},
                         alpha=0.5,
                         albedo_skeleton={"type": "rgb", "value": [0.9, 0.2, 0.1]},
                         albedo_boundary={"type": "rgb", "value": [0.1, 0.2, 0.9]})
    kw = dict(res=8, spp=4, half_width=HW)
    n_plain = largest_kernel(ortho_scene(plain, **kw))
    n_full = largest_kernel(ortho_scene(full, **kw))
    noise_only = largest_kernel(ortho_scene(sphere_medium(
        profile="hard", perturbation={"type": "noise", "fractal": "turbulence",
                                      "octaves": 4}, alpha=0.5), **kw))
    assert n_plain < noise_only < n_full
    # the plain scene carries no noise code: at least a noise's worth smaller
    assert noise_only - n_plain > 200


def test_bbox_and_container_warning():
    import mi_hypertex
    medium = sphere_medium(alpha=0.5, perturbation={"type": "noise"})
    scene = ortho_scene(medium, res=4, spp=1, container={"type": "sphere"})
    m = scene.shapes()[0].interior_medium()
    bb = m.bbox()
    assert np.allclose(np.array(bb.min), -1.5) and np.allclose(np.array(bb.max), 1.5)
    with pytest.warns(UserWarning, match="clip"):
        mi_hypertex.check_scene(scene)


@pytest.mark.parametrize("kw", [
    dict(density=1e5, profile="hard"),                               # optically huge
    dict(density=1e-6),                                              # nearly vacuum
    dict(alpha=1.0, perturbation={"type": "noise", "amplitude": 1e3, "frequency": 1e4}),
    dict(projection="smooth", smoothing=1e-8, skeleton="point 0 0 0; point 0.3 0 0"),
    dict(profile="power", exponent=1e-3), dict(profile="power", exponent=50.0),
    dict(skeleton="point 0.9999 0 0"),                               # almost on H
])
def test_extreme_parameters_stay_finite(kw):
    img = render(ortho_scene(sphere_medium(**kw), res=8, spp=8, half_width=2.1,
                             integrator="prbvolpath"))
    assert np.all(np.isfinite(img)) and np.all(img >= 0)


NOISY = dict(perturbation={"type": "noise", "frequency": 3.0}, alpha=0.5, density=20.0)


@pytest.mark.parametrize("profile", ["hard", "linear"])
def test_phi_skip_leaves_the_render_unchanged(profile, monkeypatch):
    # σt reads W only where it can be > 0 (and the hard profile only its sign): the
    # field skips Φ elsewhere (issue 17 §0).  Same seed, Φ forced everywhere: the same
    # image (the same random numbers meet the same σt).
    from mi_hypertex.field.pseudo_implicit import Field
    scene = ortho_scene(sphere_medium(profile=profile, albedo=0.6, **NOISY), res=12, spp=8,
                        half_width=HW, max_depth=8)
    fast = render(scene, seed=5)
    plain = Field.eval
    monkeypatch.setattr(Field, "eval", lambda self, p, active=True, spatial_grad=False,
                        need="value": plain(self, p, active, spatial_grad))
    full = render(scene, seed=5)
    assert np.all(np.isfinite(fast)) and fast.std() > 0.01
    assert np.allclose(fast, full, rtol=1e-5, atol=1e-6)


def test_phi_skip_keeps_what_each_need_promises():
    # Inside a symbolic loop (where the skip applies): 'positive' is exact wherever W > 0
    # and ≤ 0 elsewhere; 'sign' has the sign of W.  Points fill all three zones.
    scene = ortho_scene(sphere_medium(profile="hard", **NOISY), res=4, spp=1)
    field = scene.shapes()[0].interior_medium().field
    rng = np.random.default_rng(11)
    d = rng.normal(size=(20000, 3))
    pts = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0, 1.8, (len(d), 1))

    def in_loop(need):
        def body(i, w):
            return i + 1, field.eval(points(pts), need=need).w
        _, w = dr.while_loop((mi.UInt32(0), mi.Float(dr.zeros(mi.Float, len(pts)))),
                             lambda i, w: i < 1, body)
        return np.array(w)

    exact, positive, sign = in_loop("value"), in_loop("positive"), in_loop("sign")
    r = np.linalg.norm(pts, axis=1)
    assert min(np.mean(r < 1), np.mean((r >= 1) & (r < 1.5)), np.mean(r >= 1.5)) > 0.1
    assert np.allclose(positive[exact > 0], exact[exact > 0], atol=1e-6)
    assert np.all(positive[exact <= 0] <= 0)
    assert np.array_equal(sign > 0, exact > 0)
    assert not np.allclose(positive, exact)          # Φ was skipped somewhere
