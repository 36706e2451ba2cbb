"""``noise_volume`` (the noise as a Mitsuba volume), volumes as the field media's albedo and
emission, and the check that finds a texture Mitsuba turned into a constant volume."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import points, sphere_medium
from mi_hypertex.plugins._spatial import constant_volume_traps

NOISE = {"fractal": "turbulence", "octaves": 3, "frequency": 2.5, "seed": 7}


def _it(p, kind=mi.Interaction3f):
    it = dr.zeros(kind, len(p))
    it.p = points(p)
    return it


def _si(p):
    return _it(p, mi.SurfaceInteraction3f)


def test_noise_volume_is_the_remapped_noise_texture():
    rng = np.random.default_rng(1)
    p = rng.uniform(-2, 2, (500, 3))
    tex = mi.load_dict({"type": "noise", **NOISE, "remap": True})
    vol = mi.load_dict({"type": "noise_volume", **NOISE})
    ref = np.array(tex.eval_1(_si(p)))
    assert np.allclose(np.array(vol.eval_1(_it(p))), ref, atol=1e-6)
    assert np.allclose(np.array(vol.eval(_it(p)))[0], ref, atol=1e-6)
    assert ref.std() > 0.05                               # a varying field
    # remap off, scale and to_world
    raw = np.array(mi.load_dict({"type": "noise", **NOISE}).eval_1(_si(p - [0.5, 0, -1])))
    moved = mi.load_dict({"type": "noise_volume", **NOISE, "remap": False, "scale": 2.0,
                          "to_world": mi.ScalarTransform4f().translate([0.5, 0, -1])})
    assert np.allclose(np.array(moved.eval_1(_it(p))), 2 * raw, atol=1e-5)
    assert moved.max() == pytest.approx(2.0) and vol.max() == pytest.approx(1.0)
    with pytest.raises(Exception, match="scale"):
        mi.load_dict({"type": "noise_volume", "scale": -1.0})
    params = mi.traverse(vol)
    assert "frequency" in params and "seed" in params


DEPTH = 0.25


def test_heterogeneous_with_noise_volume_matches_quadrature():
    # Absorbing heterogeneous medium, σt = 6·(Φ+1)/2, in a slab 2 × 2 × 0.5, seen
    # orthographically under a unit environment: pixel = mean over the pixel of
    # exp(−∫σt dz).  Reference: 4×4 sub-pixel rays, 400-step midpoint rule (error
    # ~1e-5, far below the standard errors ~4e-3).  16 independent renders give per-pixel
    # t statistics with 15 degrees of freedom: P(|t| > 5.5) ≈ 6e-5 per pixel.
    res, spp, scale = 8, 256, 6.0
    vol = {"type": "noise_volume", "frequency": 2.0, "octaves": 2, "seed": 3}
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "volpath", "max_depth": 4},
        "sensor": {"type": "orthographic",
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0],
                                                              up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "emitter": {"type": "constant"},
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "to_world": mi.ScalarTransform4f().scale([1, 1, DEPTH]),
                "interior": {"type": "heterogeneous", "sigma_t": vol, "albedo": 0.0,
                             "scale": scale}}})
    imgs = np.stack([np.array(mi.render(scene, seed=s))[..., 0] for s in range(16)])
    sub = 4
    c = ((np.arange(res * sub) + 0.5) / (res * sub)) * 2 - 1
    xx, yy = np.meshgrid(c, c[::-1])
    z = DEPTH * (-1 + (np.arange(400) + 0.5) / 400 * 2)
    pts = np.stack(np.broadcast_arrays(xx[..., None], yy[..., None], z), -1).reshape(-1, 3)
    sig = scale * np.array(mi.load_dict(vol).eval_1(_it(pts))).reshape(res * sub, res * sub, 400)
    tau = sig.mean(-1) * 2 * DEPTH
    ref = np.exp(-tau).reshape(res, sub, res, sub).mean((1, 3))
    mean = imgs.mean(0)
    se = np.sqrt(imgs.var(0, ddof=1) / len(imgs))
    assert np.max(np.abs(mean - ref) / se) < 5.5, (mean, ref)
    z = (mean.mean() - ref.mean()) / np.sqrt(imgs.mean((1, 2)).var(ddof=1) / len(imgs))
    assert abs(z) < 4.5, z
    # the noise shows: the reference varies by far more than the standard errors
    assert ref.std() > 5 * se.mean(), (ref.std(), se.mean())


def test_constant_volume_trap_is_reported():
    def scene(sigma_t):
        return mi.load_dict({"type": "scene", "c": {
            "type": "cube", "bsdf": {"type": "null"},
            "interior": {"type": "heterogeneous", "id": "smoke", "sigma_t": sigma_t}}})
    found = constant_volume_traps(scene({"type": "noise"}))
    assert len(found) == 1 and "smoke" in found[0] and "'sigma_t'" in found[0] \
        and "noise_volume" in found[0]
    assert constant_volume_traps(scene({"type": "noise_volume"})) == []
    assert constant_volume_traps(scene(2.0)) == []


def _grid(values):
    return {"type": "gridvolume", "grid": mi.VolumeGrid(np.asarray(values, np.float32)),
            "to_world": mi.ScalarTransform4f().translate([-1, -1, -1])
            @ mi.ScalarTransform4f().scale(2.0)}


def test_field_media_take_volumes_for_albedo_and_emission():
    n = 4
    g = np.zeros((n, n, n, 3), np.float32)
    g[..., 0] = (np.arange(n) / n)[None, None, :]          # red = x index / n
    g[..., 1] = 0.5
    g[..., 2] = (np.arange(n) / n)[:, None, None]          # blue = z index / n
    medium = mi.load_dict(sphere_medium(
        albedo=_grid(g), emission=_grid(2 * g), density=2.0))
    centres = -1 + (np.array([[1, 2, 3], [2, 1, 0], [0, 0, 2]]) + 0.5) * 2 / n
    centres *= 0.5                                         # inside the sphere: σt > 0
    mei = _it(centres, mi.MediumInteraction3f)
    sigma_s, _, sigma_t = medium.get_scattering_coefficients(mei)
    albedo = np.array(sigma_s) / np.array(sigma_t)
    expected = np.array(mi.load_dict(_grid(g)).eval(_it(centres)))
    assert np.allclose(albedo, expected, atol=1e-5)
    assert np.allclose(np.array(medium.emission(mei)), 2 * expected, atol=1e-5)
    assert albedo[0].std() > 0.05                           # varies: not a constant
    # a noise_volume as the albedo ramp's ends
    ramp = mi.load_dict(sphere_medium(albedo_skeleton={"type": "noise_volume", **NOISE},
                                      albedo_boundary={"type": "noise_volume", **NOISE}))
    s2, _, t2 = ramp.get_scattering_coefficients(mei)
    ref = np.array(mi.load_dict({"type": "noise_volume", **NOISE}).eval_1(_it(centres)))
    assert np.allclose(np.array(s2)[0] / np.array(t2)[0], ref, atol=1e-5)
