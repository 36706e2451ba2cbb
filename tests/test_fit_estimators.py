"""The derivative estimators of hypertexture_volpath that fits use (forward mode, the
Jacobian columns) at ``null_margin`` 0.2, the differential-tracking majorant that
``fit()`` sets (mi_hypertex.tracking.field_step): unbiased, and it cuts the variance of
the density derivative.

Oracle: an absorbing noisy ball seen by an orthographic camera against a constant sky
shows exp(−∫σt) per ray; the integral is taken by a fine midpoint rule through the
medium's own ``get_scattering_coefficients`` and differentiated by Dr.Jit's AD (no Monte
Carlo noise), as in tests/test_gradients.py.  With scattering: α against Mitsuba's
prbvolpath, and density through ratio-tracked shadow rays against a closed form (as
test_volpath.py checks at the default 0).
"""

from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_hypertex
from helpers import SIDE, assert_mean_agrees, forward_image, ortho_scene, sphere_medium

RES, HW, SUB, STEPS = 8, 1.6, 3, 256
FUZZY = str(Path(__file__).resolve().parents[1] / "scenes" / "fuzzy_ball.xml")


def _marched(medium):
    """exp(−∫σt dz) for SUB×SUB rays per pixel of the film (row-major)."""
    n = RES * SUB
    c = ((np.arange(n) + 0.5) / n * 2 - 1) * HW
    xx, yy = np.meshgrid(c, c[::-1])
    zs = ((np.arange(STEPS) + 0.5) / STEPS * 2 - 1) * HW
    mei = dr.zeros(mi.MediumInteraction3f, n * n * STEPS)
    mei.p = mi.Point3f(np.repeat(xx.ravel(), STEPS).astype(np.float32),
                       np.repeat(yy.ravel(), STEPS).astype(np.float32),
                       np.tile(zs, n * n).astype(np.float32))
    _, _, sigma_t = medium.get_scattering_coefficients(mei)
    return dr.exp(-dr.block_sum(sigma_t[0], STEPS) * (2 * HW / STEPS))


def _weights():
    """A fixed random image direction (pixels) and its per-ray expansion."""
    w = np.random.default_rng(11).uniform(0.0, 2.0, (RES, RES))
    return w, np.repeat(np.repeat(w, SUB, 0), SUB, 1).ravel() / SUB ** 2


def _scene(margin):
    med = sphere_medium(profile="linear", density=6.0, albedo=0.0, alpha=0.6,
                        perturbation={"type": "noise", "frequency": 1.5, "fractal": "fbm",
                                      "octaves": 2, "seed": 5})
    scene = ortho_scene(med, res=RES, spp=64, integrator="hypertexture_volpath",
                        half_width=HW, max_depth=8)
    scene.integrator().null_margin = margin
    return scene


def _forward(scene, key, w_img, seed, spp):
    """⟨w, ∂image/∂key⟩ by render_forward (the fit's Jacobian column)."""
    img = forward_image(scene, key, seed, spp)
    return float((img[..., :3].mean(-1) * w_img).mean())


def _exact(scene, key, w_rays):
    params = mi.traverse(scene)
    value = params[key]
    dr.enable_grad(value)
    params.update()
    m = scene.shapes()[0].interior_medium()
    dr.backward(dr.sum(_marched(m) * mi.Float(w_rays.astype(np.float32))) / RES ** 2)
    g = float(np.array(dr.grad(value)).ravel()[0])
    dr.disable_grad(value)
    params.update()
    return g


@pytest.mark.parametrize("name", ["alpha", "density", "perturbation.amplitude"])
def test_differential_tracking_is_unbiased(name):
    """Mean of 8 independent forward-mode estimates at null_margin 0.2 against the
    marched oracle: |Δ| < 5.4 SE (t, 7 dof, 99.9 %) + 3 % (the oracle's quadrature and
    float32), with the power guard SE < 25 % of the derivative."""
    scene = _scene(0.2)
    key = f"container.interior_medium.{name}"
    w_img, w_rays = _weights()
    exact = _exact(scene, key, w_rays)
    est = [_forward(scene, key, w_img, seed, 64) for seed in range(8)]
    mean, se = np.mean(est), np.std(est, ddof=1) / np.sqrt(len(est))
    assert abs(exact) > 1e-3, "the test needs a visible derivative"
    assert se < 0.25 * abs(exact), ("power guard", se, exact)
    assert abs(mean - exact) < 5.4 * se + 0.03 * abs(exact), (name, mean, se, exact)


def test_density_derivative_variance_falls():
    """On the fitting benchmark's fuzzy ball (scenes/fuzzy_ball.xml, 12², scattering),
    the tight attached majorant (null_margin 0) carries density's derivative as a score
    term (collisions − ∫σ̄)/density over the whole majorant region; the detached raised
    majorant does not: the per-pixel variance of the density column over 6 seeds, summed
    over the image, is at least 4× lower (measured 33× at 48², see the README).  (Not in
    every scene: on an absorbing ball whose core sits at the majorant, 0 is 2× better.)"""
    from mi_hypertex.fit import Objective, l2, resolve
    var = {}
    for margin in (0.0, 0.2):
        scene = mi_hypertex.load_file(FUZZY, {"resx": "12", "resy": "12"})
        scene.integrator().null_margin = margin
        obj = Objective(scene, resolve(mi.traverse(scene), ["density"]),
                        [(scene.sensors()[0], np.zeros((12, 12, 3)))], scene.integrator(),
                        8, l2())
        cols = np.array([obj.residual_jacobian(obj.start, 1000 + s)[1] for s in range(6)])
        var[margin] = float(np.var(cols, axis=0, ddof=1).sum())
    assert var[0.2] * 4.0 < var[0.0], var


def test_null_margin_is_validated():
    assert "null_margin = 0.3" in str(mi.load_dict({"type": "hypertexture_volpath",
                                                      "null_margin": 0.3}))
    with pytest.raises(Exception, match="null_margin"):
        mi.load_dict({"type": "hypertexture_volpath", "null_margin": 0.95})


def test_fit_sets_the_margin_unless_the_scene_did():
    """Plain renders keep the tight majorant (0: noise-free thick emitters); a fit uses
    0.2 while it runs and restores the integrator's value; a scene's own choice stays."""
    from mi_hypertex.fit.fit import FIT_NULL_MARGIN, _margin_policy
    default = mi.load_dict({"type": "hypertexture_volpath"})
    given = mi.load_dict({"type": "hypertexture_volpath", "null_margin": 0.0})
    assert default.null_margin == 0.0
    restore = _margin_policy([default, given, default])
    assert default.null_margin == FIT_NULL_MARGIN and given.null_margin == 0.0
    assert restore == [(default, "null_margin", 0.0)]


def _shadowed_plane(rho, res=16, spp=64):
    """An absorbing linear ball between an orthographic camera and a diffuse plane lit
    along the view: the plane shows 0.5·exp(−2τ) (view ray and shadow ray cross the same
    optical depth τ; test_volpath.py's closed form)."""
    T = mi.ScalarTransform4f
    med = sphere_medium(profile="linear", density=rho, albedo=0.0)
    cam = ortho_scene(med, res=res, spp=spp, integrator="hypertexture_volpath",
                      emitter=0.0).sensors()[0]
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "hypertexture_volpath", "max_depth": 4,
                                        "null_margin": 0.2},
        "sensor": cam,
        "sun": {"type": "directional", "direction": [0, 0, -1],
                "irradiance": {"type": "rgb", "value": np.pi}},
        "container": {"type": "sphere", "radius": 1.5, "bsdf": {"type": "null"},
                      "interior": sphere_medium(profile="linear", density=rho, albedo=0.0)},
        "plane": {"type": "rectangle", "to_world": T().translate([0, 0, -3]).scale(3),
                  "bsdf": {"type": "diffuse", "reflectance": 0.5}},
    })


def test_scattering_and_shadow_ray_derivatives_at_the_margin():
    """With scattering (albedo 0.8, max_depth 8): α's gradient at 0.2 against Mitsuba's
    prbvolpath at independent seeds; density through ratio-tracked shadow rays against
    the closed form d/dρ mean(0.5·exp(−2τ))."""
    from helpers import SIDE, assert_mean_agrees, grad_backward, linear_ball_depth, \
        pixel_impact
    med = sphere_medium(profile="linear", density=6.0, alpha=0.5, albedo=0.8,
                        perturbation={"type": "noise", "frequency": 3.0})
    ours = ortho_scene(med, res=8, spp=32, integrator="hypertexture_volpath", max_depth=8)
    ref = ortho_scene(med, res=8, spp=32, integrator="prbvolpath", max_depth=8)
    ours.integrator().null_margin = 0.2
    k = "container.interior_medium.alpha"
    a = [grad_backward(ours, k, s, 32) for s in range(4)]
    b = [grad_backward(ref, k, SIDE + s, 32) for s in range(4)]         # independent
    print("STATS", np.mean(a), np.std(a, ddof=1), np.mean(b), np.std(b, ddof=1))
    assert_mean_agrees(a, b=b)
    rho, res = 2.0, 16
    scene = _shadowed_plane(rho, res=res)
    tau = linear_ball_depth(pixel_impact(res, 1.6), 1.0, rho)
    ref_grad = (0.5 * np.exp(-2 * tau) * (-2 * tau / rho)).mean()
    g = [grad_backward(scene, "container.interior_medium.density", s, 64) for s in range(4)]
    assert_mean_agrees(g, ref_grad)


# ---- derivative_nee: the direct part of ∂σs·Ls at every tentative collision -----------

def _fuzzy(res, integrator="hypertexture_volpath", derivative_nee=True, tmp=None):
    """The fitting benchmark's fuzzy ball (sun + sky, scattering, max_depth 4) at res²;
    ours at null_margin 0.2 (what fit() uses)."""
    d = {"resx": str(res), "resy": str(res)}
    if integrator != "hypertexture_volpath":
        d["integrator"] = integrator
    path = FUZZY
    if integrator == "prbvolpath":                   # prbvolpath has no majorant_grid
        text = Path(FUZZY).read_text().replace(
            '<boolean name="majorant_grid" value="$majorant_grid"/>', "")
        path = str(tmp / "fuzzy_prb.xml")
        Path(path).write_text(text)
    scene = mi_hypertex.load_file(path, d)
    if integrator == "hypertexture_volpath":
        scene.integrator().null_margin = 0.2
        scene.integrator().derivative_nee = derivative_nee
    return scene


def _key(scene, name):
    return next(k for k in mi.traverse(scene).keys() if k.endswith("interior_medium." + name))


def _backward_projection(scene, key, weights, seed, spp):
    """⟨weights, ∂image/∂key⟩ by render_backward (prbvolpath's only mode)."""
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    grad_in = mi.TensorXf(np.repeat(weights[..., None], 3, -1).astype(np.float32) / 3)
    scene.integrator().render_backward(scene, params, grad_in, seed=seed, spp=spp)
    g = float(np.array(dr.grad(params[key])).ravel()[0])
    dr.disable_grad(params[key])
    params.update()
    return g


def _forward_projection(scene, key, weights, seed, spp):
    return float((forward_image(scene, key, seed, spp)[..., :3].mean(-1) * weights).sum())


def test_derivative_nee_is_unbiased(tmp_path):
    """α on the fuzzy ball (sun: delta NEE; sky: MIS NEE + the phase ray's hit) by
    render_forward with derivative_nee, against the estimator without it (checked
    against prbvolpath and the marched oracle above) and against Mitsuba's prbvolpath
    (reverse mode), at independent seeds and more samples (their variance is 7× and 45×
    ours), projected on the sign of a pilot estimate (seeds of their own: fixed weights
    that keep the edge's signal from cancelling): |Δ| < 4 SE + 2 %, power guards SE <
    30 % / 35 %.  (The first version, whose extra term consumed the AD graph of σs that
    the collision's own weight still needed, was 60 % off.)"""
    res, spp = 10, 16
    ours, old = _fuzzy(res), _fuzzy(res, derivative_nee=False)
    ref = _fuzzy(res, "prbvolpath", tmp=tmp_path)
    k = _key(ours, "alpha")
    pilot = sum(forward_image(ours, k, 900 + s, spp)[..., :3].mean(-1) for s in range(3))
    weights = np.sign(pilot)
    a = [_forward_projection(ours, k, weights, s, spp) for s in range(6)]
    b = [_forward_projection(old, _key(old, "alpha"), weights, SIDE + s, 4 * spp)
         for s in range(6)]
    c = [_backward_projection(ref, _key(ref, "alpha"), weights, 2 * SIDE + s, 8 * spp)
         for s in range(8)]
    assert_mean_agrees(a, b=b)
    assert_mean_agrees(a, b=c, power=0.35)


def test_derivative_nee_cuts_the_edge_variance_and_keeps_the_primal():
    """The fit's Jacobian columns (Objective.residual_jacobian: one primal, one replay
    per unknown) on the fuzzy ball at 10², 6 seeds each, with and without
    derivative_nee: the residuals (the primal) are identical, the summed per-pixel
    variance of the α and noise-amplitude columns is ≥ 3× lower (measured 11× at 12²,
    ≈ 5× at 48², RESULTS.md) and density's is not higher (measured 2× lower)."""
    from mi_hypertex.fit import Objective, l2, resolve
    from mi_hypertex.fit.gauss_newton import tea
    names, res, var, rs = ["alpha", "amplitude", "density"], 10, {}, {}
    for on in (False, True):
        scene = _fuzzy(res, derivative_nee=on)
        obj = Objective(scene, resolve(mi.traverse(scene), names),
                        [(scene.sensors()[0], np.zeros((res, res, 3)))], scene.integrator(),
                        8, l2())
        out = [obj.residual_jacobian(obj.start, tea(3, s)) for s in range(6)]
        rs[on] = np.array([r for r, _ in out])
        var[on] = np.var(np.array([j for _, j in out]), axis=0, ddof=1).sum(0)
    assert np.array_equal(rs[False], rs[True])
    assert np.all(var[True][:2] * 3.0 < var[False][:2]), var
    assert var[True][2] < 1.2 * var[False][2], var



def test_derivative_nee_is_validated_and_plain_renders_do_not_trace_it():
    from helpers import jit_kernels
    assert "derivative_nee = False" in str(mi.load_dict({"type": "hypertexture_volpath",
                                                          "derivative_nee": False}))
    with pytest.raises(Exception, match="derivative_nee"):
        mi.load_dict({"type": "hypertexture_volpath", "derivative_nee": 2})
    # (a scene's kernel alternates between two hashes from one load to the next,
    # whatever the flag: compare against both)
    runs = []
    for on in (False, True, True, False):
        scene = _fuzzy(6, derivative_nee=on)
        scene.integrator().null_margin = 0.0
        img, kernels = jit_kernels(scene)
        runs.append((on, img, frozenset(kernels.items())))
    plain = {k for on, _, k in runs if not on}
    assert all(k in plain for on, _, k in runs if on), runs
    assert all(np.array_equal(runs[0][1], img) for _, img, _ in runs)
