"""Emission of the field media: the blackbody normalisation, validation, traversal, and
the emissive ball against L = Le·(1 − exp(−τ)) with hypertexture_volpath, including
derivatives of the emission parameters."""

import json
import os
import subprocess
import sys
import textwrap

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import (block_z, check_z, grad_backward, grad_forward, jit_kernels,
                     linear_ball_depth, ortho_scene, pixel_impact, seeds, sphere_medium)

from mi_hypertex.field.emission import blackbody, blackbody_upper_bound

INTEGRATOR = "hypertexture_volpath"
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])          # linear sRGB → Y


def _bb(temps):
    return np.array(blackbody(mi.Float(np.asarray(temps, dtype=np.float32)))).T


def test_blackbody_has_unit_luminance_and_warms_with_lower_temperature():
    temps = [2500, 3500, 5000, 6504, 9000, 15000]
    rgb = _bb(temps)
    assert rgb @ LUMINANCE == pytest.approx(np.ones(len(temps)), abs=0.02)
    assert np.all(np.diff(rgb[:, 0] / rgb[:, 2]) < 0)     # red/blue falls as T rises
    assert rgb[3] == pytest.approx([1.0, 1.0, 1.0], abs=0.06)   # 6504 K ≈ D65 white
    low = _bb([1000])[0]
    assert low[0] > 1 and low[2] == 0.0                   # out of gamut: clipped to 0


@pytest.mark.parametrize("lo, hi", [(900.0, 1900.0), (800.0, 2200.0), (1500.0, 1600.0),
                                    (1000.0, 1e5), (5000.0, 5000.0)])
def test_blackbody_upper_bound_is_proved_and_tight(lo, hi):
    """The interval bound (Planck monotone in T at every λ, the XYZ → sRGB matrix split
    into its positive and negative parts) is above the kernel's Le at 20 001 temperatures
    of the range (its ends included) in every channel, and within 5 % of their maximum
    in every channel that matters (not a padded sample: the old bound was max × 1.1)."""
    temps = np.concatenate([np.geomspace(lo, hi, 20001), [lo, hi]])
    le = np.array(blackbody(mi.Float(temps.astype(np.float32)))).reshape(3, -1)
    top = le.max(axis=1)
    bound = blackbody_upper_bound(lo, hi)
    assert bound.shape == (3,) and np.all(np.isfinite(bound))
    assert np.all(bound >= top), (bound, top)
    big = top > 0.05 * top.max()
    assert np.all(bound[big] <= 1.05 * top[big]), (bound, top)
    assert np.all(blackbody_upper_bound(hi, lo) == bound)          # either order


def test_blackbody_upper_bound_is_finite_at_extreme_temperatures():
    for lo, hi in [(1.0, 50.0), (1e-3, 1e8), (1e5, 1e5)]:
        bound = blackbody_upper_bound(lo, hi)
        temps = np.geomspace(max(lo, 1.0), max(hi, 1.0), 4001).astype(np.float32)
        le = np.array(blackbody(mi.Float(temps))).reshape(3, -1)
        assert np.all(np.isfinite(bound)) and np.all(bound >= le.max(axis=1))


def test_blackbody_is_finite_with_finite_derivative_at_extremes():
    t = mi.Float([1e-3, 1.0, 300.0, 1e5, 1e8])
    dr.enable_grad(t)
    c = blackbody(t)
    dr.backward(dr.sum(c[0] + c[1] + c[2]))
    assert np.all(np.isfinite(np.array(c))) and np.all(np.isfinite(np.array(dr.grad(t))))


def _ball(**emission):
    return sphere_medium(profile="hard", density=2.0, albedo=0.0, **emission)


@pytest.mark.parametrize("props, message", [
    ({"emission_scale": -1.0, "emission": 1.0}, "'emission_scale' must be"),
    ({"emission_scale": 2.0}, "without an emission"),
    ({"temperature_skeleton": 0.0, "temperature_boundary": 1000.0}, "'temperature_skeleton'"),
    ({"temperature_skeleton": 2000.0, "temperature_boundary": -5.0}, "'temperature_boundary'"),
    ({"temperature_skeleton": 2000.0}, "needs both"),
    ({"emission": 1.0, "emission_skeleton": 1.0, "emission_boundary": 0.5}, "only one kind"),
    ({"emission": 1.0, "temperature_skeleton": 2000.0, "temperature_boundary": 900.0},
     "only one kind"),
])
def test_invalid_emission_parameters(props, message):
    with pytest.raises(Exception, match=message) as info:
        mi.load_dict(_ball(**props))
    assert "hypertexture" in str(info.value)


def test_emission_parameters_are_traversed_and_checked_on_update():
    medium = mi.load_dict(_ball(temperature_skeleton=2500.0, temperature_boundary=1200.0,
                                emission_scale=2.0))
    params = mi.traverse(medium)
    for key in ("emission_scale", "temperature_skeleton", "temperature_boundary"):
        assert key in params
        assert not params.flags(key) & mi.ParamFlags.NonDifferentiable.value
    params["emission_scale"] = -1.0
    with pytest.raises(ValueError, match="emission_scale"):
        params.update()
    plain = mi.load_dict(_ball())
    assert not plain.has_emission and "emission_scale" not in mi.traverse(plain)


def _emissive_scene(medium, res=16, spp=16):
    return ortho_scene(medium, res=res, spp=spp, integrator=INTEGRATOR, emitter=0.0)


LE = [1.0, 0.5, 0.25]


def test_emissive_absorbing_ball_matches_closed_form():
    """Hard profile: L = Le·(1 − exp(−σt·d)), d the chord length."""
    res = 16
    imgs = seeds(_emissive_scene(_ball(emission={"type": "rgb", "value": LE})), 8)
    b = pixel_impact(res, 1.6)
    ref = (1 - np.exp(-2.0 * 2 * np.sqrt(np.maximum(1 - b * b, 0)))).mean(-1)
    check_z(block_z(imgs, ref[..., None] * np.array(LE)))


def test_emission_ramp_in_linear_ball_matches_closed_form():
    """Linear profile (null collisions collect emission too): L = Le(1 − exp(−τ)); a
    ramp with equal ends is a constant Le."""
    res, density = 16, 4.0
    med = sphere_medium(profile="linear", density=density, albedo=0.0,
                        emission_skeleton={"type": "rgb", "value": LE},
                        emission_boundary={"type": "rgb", "value": LE})
    imgs = seeds(_emissive_scene(med), 8)
    tau = linear_ball_depth(pixel_impact(res, 1.6), 1.0, density)
    check_z(block_z(imgs, (1 - np.exp(-tau)).mean(-1)[..., None] * np.array(LE)))


def test_mitsuba_volpath_ignores_emission():
    scene = ortho_scene(_ball(emission=5.0), res=8, spp=4, integrator="volpath", emitter=0.0)
    assert np.max(np.array(mi.render(scene))) == 0.0


def test_emission_scale_gradient_is_image_over_scale():
    """L is linear in emission_scale: the replayed derivative is L/scale exactly."""
    scale = 1.5
    scene = _emissive_scene(sphere_medium(profile="linear", density=4.0, albedo=0.3,
                                          emission={"type": "rgb", "value": LE},
                                          emission_scale=scale), spp=8)
    key = "container.interior_medium.emission_scale"
    primal = float(np.mean(np.array(scene.integrator().render(scene, seed=3, spp=8))))
    assert grad_backward(scene, key, 3, 8) == pytest.approx(primal / scale, rel=1e-3)
    assert grad_forward(scene, key, 3, 8) == pytest.approx(primal / scale, rel=1e-3)


def test_temperature_gradient_matches_blackbody_derivative():
    """Equal temperatures at both ends: L = B(T)·X with X independent of T, so
    d mean_c/dT_skeleton + d mean_c/dT_boundary = mean_c·B_c'(T)/B_c(T) (per channel;
    B' by central differences of the deterministic blackbody)."""
    temp = 4000.0
    scene = _emissive_scene(_ball(temperature_skeleton=temp, temperature_boundary=temp), spp=8)
    img = np.array(scene.integrator().render(scene, seed=1, spp=8))
    b0, b1 = _bb([temp - 5.0])[0], _bb([temp + 5.0])[0]
    ref = float(np.mean(img.mean((0, 1)) * (b1 - b0) / 10.0 / _bb([temp])[0]) )
    got = sum(grad_backward(scene, f"container.interior_medium.temperature_{end}", 1, 8)
              for end in ("skeleton", "boundary"))
    assert got == pytest.approx(ref, rel=0.02)


def test_blend_medium_emits():
    member = {"type": "hypertexture", "boundary": {"type": "sphere", "radius": 0.6},
              "skeleton": "point 0 0 0"}
    other = {"type": "hypertexture", "skeleton": "point 0.5 0 0",
             "boundary": {"type": "sphere", "radius": 0.6, "center": [0.5, 0, 0]}}
    blend = {"type": "hypertexture_blend", "a": member, "b": other, "density": 20.0,
             "albedo": 0.0, "profile": "hard", "emission": 2.0}
    img = np.array(mi.render(_emissive_scene(blend, res=8, spp=8)))
    assert np.isfinite(img).all() and img.max() == pytest.approx(2.0, rel=0.05)


def test_no_nan_at_extreme_emission():
    scene = _emissive_scene(_ball(temperature_skeleton=1e6, temperature_boundary=1.0,
                                  emission_scale=1e6), res=8, spp=4)
    params = mi.traverse(scene)
    assert np.all(np.isfinite(np.array(mi.render(scene))))
    params["container.interior_medium.emission_scale"] = 0.0
    params["container.interior_medium.density"] = 1e5
    params.update()
    assert np.max(np.array(mi.render(scene))) == 0.0


def test_blackbody_spectral_variant_matches_rgb_variant():
    """The same luminance-normalised blackbody in both variants: a thick emitter at
    4000 K renders the same colour through the spectral film as in RGB."""
    code = textwrap.dedent("""
        import json, numpy as np, mitsuba as mi, mi_hypertex, sys
        sys.path.insert(0, 'tests')
        from helpers import ortho_scene, sphere_medium
        out = []
        for variant in ('llvm_ad_rgb', 'llvm_ad_spectral'):
            mi.set_variant(variant)
            med = sphere_medium(profile='hard', density=50.0, albedo=0.0,
                                temperature_skeleton=4000.0, temperature_boundary=4000.0)
            scene = ortho_scene(med, res=8, spp=64, integrator='hypertexture_volpath',
                                emitter=1.0, half_width=0.5)   # opaque: unseen
            out.append(np.array(mi.render(scene))[..., :3].mean(axis=(0, 1)))
        print(json.dumps([o.tolist() for o in out]))
    """)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=600, cwd=root)
    assert r.returncode == 0, r.stderr[-3000:]
    rgb, spectral = np.array(json.loads(r.stdout.strip().splitlines()[-1]))
    assert rgb == pytest.approx(_bb([4000.0])[0], rel=0.01)
    assert spectral == pytest.approx(rgb, rel=0.05, abs=0.02)


def test_emission_parameters_change_without_recompiling():
    scene = _emissive_scene(sphere_medium(profile="linear", density=4.0, albedo=0.2,
                                          temperature_skeleton=3000.0,
                                          temperature_boundary=1200.0), res=8, spp=4)
    params = mi.traverse(scene)
    first, before = jit_kernels(scene)
    params["container.interior_medium.temperature_skeleton"] = 5000.0
    params["container.interior_medium.temperature_boundary"] = 2000.0
    params["container.interior_medium.emission_scale"] = 3.0
    params.update()
    second, after = jit_kernels(scene)
    big = {h for h, n in after.items() if n > 100}
    assert big and big <= set(before), "an emission parameter change recompiled"
    assert not np.allclose(first, second)


def test_medium_without_emission_traces_no_emission_code():
    scene = _emissive_scene(_ball(), res=8, spp=4)
    medium = scene.shapes()[0].interior_medium()
    assert not medium.has_emission

    def fail(*args, **kwargs):
        raise AssertionError("emission() traced for a medium without emission")
    medium.emission = medium.collision_coefficients = fail
    assert np.max(np.array(mi.render(scene))) == 0.0
    emissive = _emissive_scene(_ball(emission=1.0), res=8, spp=4)
    emissive.shapes()[0].interior_medium().collision_coefficients = fail   # the probe fires
    with pytest.raises(Exception) as info:
        mi.render(emissive)
    chain, e = [], info.value
    while e is not None:
        chain.append(str(e))
        e = e.__cause__ or e.__context__
    assert any("emission() traced" in m for m in chain)
