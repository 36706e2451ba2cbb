"""Shape derivatives of ``hypertexture_surface`` (issue 3 §2): vertex positions carry
dv/dθ = −(∂W/∂θ)·∇W/|∇W|², checked against closed forms and finite differences, and a
rendered loss through ``prb_projective`` against its closed form and finite differences.

Oracle: sphere H (radius 1), point skeleton at 0, Φ at R (phi_at='boundary').  Then GR = 1
along every direction d and W = 0 at GP = σ(d), so the surface is exactly
r(d) = σ(d) = 1 − α/2·(Φ(d) − 1): ∂r/∂α = (1 − Φ(d))/2, ∂r/∂θ = −α/2·∂Φ(d)/∂θ.  A vertex's
normal velocity is ∂r/∂θ·(d·n), n the outward normal.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

pytest.importorskip("skimage")


def _shape(alpha=0.3, amplitude=0.8, res=32, **extra):
    return {"type": "hypertexture_surface", "resolution": res,
            "field": {"type": "hypertexture", "boundary": {"type": "sphere"},
                      "skeleton": "point 0 0 0", "alpha": alpha, "phi_at": "boundary",
                      "perturbation": {"type": "noise", "frequency": 2.0,
                                       "amplitude": amplitude}},
            **extra}


def _phi(noise, d):
    return np.asarray(noise.eval(mi.Point3f(d[:, 0], d[:, 1], d[:, 2])).numpy(), np.float64)


def _state(shape):
    params = mi.traverse(shape)
    v = params["vertex_positions"]
    n = params["vertex_normals"].numpy().reshape(-1, 3).astype(np.float64)
    return v, dr.detach(v).numpy().reshape(-1, 3).astype(np.float64), n


@pytest.fixture(scope="module")
def shape():
    return mi.load_dict(_shape())


def test_keys_and_no_graph_without_gradients(shape):
    params = mi.traverse(shape)
    for key in ("field.alpha", "field.perturbation.offset", "field.perturbation.frequency",
                "field.perturbation.amplitude", "field.perturbation.lacunarity",
                "field.perturbation.gain", "vertex_positions"):
        assert key in params
    assert not dr.grad_enabled(params["vertex_positions"])


def test_alpha_derivative_matches_closed_form(shape):
    params = mi.traverse(shape)
    alpha = params["field.alpha"]
    dr.enable_grad(alpha)
    params.update()
    v, v0, n = _state(shape)
    assert dr.grad_enabled(v)
    # the value did not move (only the AD graph was attached; no re-extraction)
    d = v0 / np.linalg.norm(v0, axis=1, keepdims=True)
    dr.forward(alpha, flags=dr.ADFlag.ClearNone)
    dv = dr.grad(v).numpy().reshape(-1, 3)
    ad = np.sum(dv * n, axis=1)
    noise = shape.field_medium.perturbation.noise
    oracle = 0.5 * (1 - np.clip(_phi(noise, d), -1, 1)) * np.sum(d * n, axis=1)
    err = np.abs(ad - oracle)
    assert np.median(err) < 1e-4 and np.percentile(err, 99) < 2e-3, \
        (np.median(err), np.percentile(err, 99), err.max())
    assert np.abs(oracle).mean() > 0.1                       # a real test
    dr.disable_grad(params["field.alpha"])        # (re-read: marks it as a candidate)
    params.update()
    assert not dr.grad_enabled(mi.traverse(shape)["vertex_positions"])


def test_offset_derivative_matches_finite_differences(shape):
    params = mi.traverse(shape)
    offset = params["field.perturbation.offset"]
    dr.enable_grad(offset)
    params.update()
    v, v0, n = _state(shape)
    dr.forward(offset, flags=dr.ADFlag.ClearNone)       # tangent (1, 1, 1)
    ad = np.sum(dr.grad(v).numpy().reshape(-1, 3) * n, axis=1)
    dr.disable_grad(params["field.perturbation.offset"])
    params.update()
    # FD of Φ(d) along offset (1, 1, 1), then the closed form −α/2·∂Φ/∂θ·(d·n)
    noise = shape.field_medium.perturbation.noise
    d = v0 / np.linalg.norm(v0, axis=1, keepdims=True)
    o = np.asarray(dr.detach(noise.params["offset"]).numpy()).reshape(-1)
    h = 1e-3
    vals = []
    for s in (1, -1):
        noise.params["offset"] = mi.Vector3f(*[float(x) for x in o + s * h])
        vals.append(_phi(noise, d))
    noise.params["offset"] = mi.Vector3f(*[float(x) for x in o])
    alpha = float(params["field.alpha"][0])
    fd = -0.5 * alpha * (vals[0] - vals[1]) / (2 * h) * np.sum(d * n, axis=1)
    err = np.abs(ad - fd)
    scale = np.abs(fd).mean()
    assert scale > 0.05
    assert np.median(err) < 0.01 * scale and np.percentile(err, 95) < 0.05 * scale, \
        (scale, np.median(err), np.percentile(err, 95))


def test_new_value_re_extracts(shape):
    params = mi.traverse(shape)
    noise = shape.field_medium.perturbation.noise
    try:
        for alpha in (0.45, 0.3):
            params["field.alpha"] = alpha
            params.update()
            _, v0, _ = _state(shape)
            r = np.linalg.norm(v0, axis=1)
            phi = np.clip(_phi(noise, v0 / r[:, None]), -1, 1)
            assert np.abs(r - (1 - 0.5 * alpha * (phi - 1))).max() < 1e-3
    finally:
        params["field.alpha"] = 0.3
        params.update()


# -- a rendered loss through prb_projective -------------------------------------------
# Amplitude 0: Φ ≡ 0, so the surface is the sphere r = 1 + α/2 (dr/dα = 1/2).  Diffuse ρ
# under a unit constant emitter: every pixel sample is ρ on the (convex) sphere, 1 off
# it, so with a box filter the mean pixel is L = 1 − (1 − ρ)·c, c the covered fraction,
# c = π·t²/(2·tan(fov/2))², t = r/√(D² − r²): dL/dα is pure silhouette (boundary) term.
_D, _FOV, _RHO = 4.0, 45.0, 0.3


def _scene(alpha):
    shape = _shape(alpha, amplitude=0.0, res=24,
                   bsdf={"type": "diffuse", "reflectance": {"type": "rgb", "value": _RHO}})
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "prb_projective", "max_depth": 2, "sppc": 4, "sppp": 4,
                       "sppi": 0},
        "sensor": {"type": "perspective", "fov": _FOV,
                   "to_world": mi.ScalarTransform4f().look_at([0, 0, _D], [0, 0, 0],
                                                              [0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb",
                            "sample_border": True}},
        "emitter": {"type": "constant"}, "s": shape})


def _dl_dalpha_closed_form(alpha):
    r, t2 = 1 + alpha / 2, np.tan(np.radians(_FOV) / 2) ** 2
    dc_dr = np.pi / (4 * t2) * 2 * r * _D ** 2 / (_D ** 2 - r ** 2) ** 2
    return -(1 - _RHO) * dc_dr * 0.5


def test_rendered_loss_derivative_prb_projective():
    alpha, key = 0.4, "s.field.alpha"
    scene = _scene(alpha)
    params = mi.traverse(scene)
    ad = []
    for seed in range(4):
        dr.enable_grad(params[key])
        params.update()
        image = mi.render(scene, params, spp=16, seed=seed)
        dr.backward(dr.mean(image, axis=None))
        ad.append(float(dr.grad(params[key])[0]))
        dr.disable_grad(params[key])
        params.update()
    # finite differences, common random numbers per seed; each side re-extracts the mesh
    step, fd = 0.05, []
    for seed in range(4):
        losses = []
        for a in (alpha + step, alpha - step):
            params[key] = a
            params.update()
            losses.append(float(np.mean(mi.render(scene, params, spp=256, seed=seed).numpy())))
        fd.append((losses[0] - losses[1]) / (2 * step))
    ad, fd, oracle = np.mean(ad), np.mean(fd), _dl_dalpha_closed_form(alpha)
    # measured (16x16, mesh resolution 24): AD −0.2872…−0.2909 over 4 seeds (oracle
    # −0.2902), FD −0.2857…−0.2969 (the re-extracted meshes differ at each α): 2 % / 5 %.
    assert ad == pytest.approx(oracle, rel=0.02), (ad, fd, oracle)
    assert fd == pytest.approx(ad, rel=0.05), (ad, fd, oracle)
