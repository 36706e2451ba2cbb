"""hypertexture_volpath: agreement with Mitsuba's volpath and prbvolpath, energy
conservation, closed forms of absorption, and derivatives (reverse and forward mode)."""

import mitsuba as mi
import numpy as np
import pytest

from helpers import (SIDE, assert_mean_agrees, block_z, check_z, grad_backward, grad_forward,
                     linear_ball_depth, ortho_scene, pixel_impact, seeds, sphere_medium)

T = mi.ScalarTransform4f
INTEGRATOR = "hypertexture_volpath"


def mixed_scene(integrator, res=16, spp=32, **medium):
    """A noisy scattering hypertexture, a chromatic homogeneous box, a diffuse floor, a
    rough metal sphere, a point light and an environment: no emission."""
    med = sphere_medium(profile="linear", density=6.0, alpha=0.5,
                        albedo={"type": "rgb", "value": [0.9, 0.7, 0.5]},
                        perturbation={"type": "noise", "frequency": 3.0},
                        phase={"type": "hg", "g": 0.4})
    med.update(medium)
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": integrator, "max_depth": 8},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, 1, 5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.3}},
        "light": {"type": "point", "position": [2, 3, 2],
                  "intensity": {"type": "rgb", "value": [15, 12, 10]}},
        "ball": {"type": "sphere", "radius": 1.6, "bsdf": {"type": "null"}, "interior": med},
        "box": {"type": "cube", "to_world": T().translate([1.8, -0.5, -1]).scale(0.5),
                "bsdf": {"type": "null"},
                "interior": {"type": "homogeneous", "scale": 3.0, "albedo": 0.7,
                             "sigma_t": {"type": "rgb", "value": [0.3, 0.6, 0.9]}}},
        "floor": {"type": "rectangle",
                  "to_world": T().translate([0, -1.7, 0]).rotate([1, 0, 0], -90).scale(5),
                  "bsdf": {"type": "diffuse",
                           "reflectance": {"type": "rgb", "value": [0.5, 0.4, 0.3]}}},
        "metal": {"type": "sphere", "radius": 0.4, "center": [-1.6, -1.2, 0.5],
                  "bsdf": {"type": "roughconductor"}},
    })


def test_agrees_with_volpath_without_emission():
    ours = seeds(mixed_scene(INTEGRATOR), 6)
    ref = seeds(mixed_scene("volpath"), 6, side=1)         # independent samples
    assert np.all(np.isfinite(ours))
    check_z(block_z(ours, None, b=ref))
    assert abs(ours.mean() / ref.mean() - 1) < 0.03


def test_white_furnace():
    """Albedo 1 in a uniform environment of radiance 1: every pixel sees 1."""
    med = sphere_medium(profile="linear", density=8.0, albedo=1.0, alpha=0.6,
                        perturbation={"type": "noise", "frequency": 4.0})
    scene = ortho_scene(med, res=16, spp=16, integrator=INTEGRATOR, max_depth=-1)
    imgs = seeds(scene, 8)
    check_z(block_z(imgs, np.ones((16, 16, 3))))
    assert abs(imgs.mean() - 1.0) < 0.01


def test_absorbing_linear_ball_transmittance():
    """Albedo 0: the environment seen through the ball, exp(−τ) per line (closed form)."""
    rho, density, res = 1.0, 3.0, 16
    scene = ortho_scene(sphere_medium(profile="linear", density=density, albedo=0.0),
                        res=res, spp=16, integrator=INTEGRATOR)
    ref = np.exp(-linear_ball_depth(pixel_impact(res, 1.6), rho, density)).mean(-1)
    check_z(block_z(seeds(scene, 8), np.repeat(ref[..., None], 3, -1)))


def test_forward_mode_equals_reverse_mode():
    """The same replayed paths give dL/dθ = ⟨1, J⟩ in both modes (to float rounding)."""
    scene = mixed_scene(INTEGRATOR, res=8, spp=16)
    for key in ("alpha", "density"):
        k = f"ball.interior_medium.{key}"
        back = grad_backward(scene, k, 0, 16)
        fwd = grad_forward(scene, k, 0, 16)
        assert back != 0.0
        assert fwd == pytest.approx(back, rel=2e-3, abs=1e-7)


def test_reverse_mode_agrees_with_prbvolpath():
    """Parameters that leave the majorant alone: the same estimator as prbvolpath.
    (Not ``density``: prbvolpath's ratio tracking drops the majorant's derivative.)"""
    ours, ref = mixed_scene(INTEGRATOR, res=8), mixed_scene("prbvolpath", res=8)
    for key in ("alpha", "albedo.value"):
        k = f"ball.interior_medium.{key}"
        a = [grad_backward(ours, k, s, 32) for s in range(4)]
        b = [grad_backward(ref, k, SIDE + s, 32) for s in range(4)]      # independent
        assert_mean_agrees(a, b=b)


def _shadowed_plane(profile, density, res=16, spp=64):
    """An absorbing ball between an orthographic camera and a diffuse plane lit by a
    directional light along the view: the plane shows R·E/π·exp(−2τ) (view ray and
    shadow ray cross the same optical depth τ)."""
    scene = ortho_scene(sphere_medium(profile=profile, density=density, albedo=0.0),
                        res=res, spp=spp, integrator=INTEGRATOR, emitter=0.0)
    d = mi.traverse(scene)   # noqa: F841 (make sure it loads)
    return mi.load_dict({
        "type": "scene", "integrator": {"type": INTEGRATOR, "max_depth": 4},
        "sensor": scene.sensors()[0],
        "sun": {"type": "directional", "direction": [0, 0, -1],
                "irradiance": {"type": "rgb", "value": np.pi}},
        "container": {"type": "sphere", "radius": 1.5, "bsdf": {"type": "null"},
                      "interior": sphere_medium(profile=profile, density=density,
                                                albedo=0.0)},
        "plane": {"type": "rectangle", "to_world": T().translate([0, 0, -3]).scale(3),
                  "bsdf": {"type": "diffuse", "reflectance": 0.5}},
    })


def test_density_gradient_of_shadowed_plane_matches_closed_form():
    """d/dρ of 0.5·exp(−2τ), τ = ρ·f(b) (linear profile, null collisions on both the
    camera path and the ratio-tracked shadow ray)."""
    rho, res = 2.0, 16
    scene = _shadowed_plane("linear", rho, res=res)
    tau = linear_ball_depth(pixel_impact(res, 1.6), 1.0, rho)
    ref_img = (0.5 * np.exp(-2 * tau)).mean(-1)
    ref_grad = (0.5 * np.exp(-2 * tau) * (-2 * tau / rho)).mean()
    img = seeds(scene, 8)       # n ≥ 6 seeds (check_z's t statistics), as elsewhere
    check_z(block_z(img, np.repeat(ref_img[..., None], 3, -1)))
    g = [grad_backward(scene, "container.interior_medium.density", s, 64) for s in range(4)]
    assert_mean_agrees(g, ref_grad)


def test_no_nan_at_extreme_parameters():
    scene = mixed_scene(INTEGRATOR, res=8, spp=4)
    params = mi.traverse(scene)
    for density, alpha in ((1e4, 1.0), (1e-6, 0.0), (0.0, 0.5)):
        params["ball.interior_medium.density"] = density
        params["ball.interior_medium.alpha"] = alpha
        params.update()
        assert np.all(np.isfinite(np.array(mi.render(scene))))


def _camera_in_fog(integrator, hide):
    """A perspective camera inside a scattering hypertexture (the sensor's medium) facing
    a small area light."""
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": integrator, "max_depth": 6, "hide_emitters": hide},
        "fog": sphere_medium(profile="linear", density=2.0, albedo=0.7,
                             boundary={"type": "sphere", "radius": 2.0}),
        "sensor": {"type": "perspective", "fov": 60, "medium": {"type": "ref", "id": "fog"},
                   "to_world": T().look_at(origin=[0, 0, 1], target=[0, 0, -1], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": 32}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.5}},
        "lamp": {"type": "rectangle", "to_world": T().translate([0.3, 0, -0.8]).scale(0.3),
                 "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 5.0}}},
        "container": {"type": "sphere", "radius": 2.1, "bsdf": {"type": "null"},
                      "interior": {"type": "ref", "id": "fog"}},
    })


@pytest.mark.parametrize("hide", [False, True])
def test_sensor_medium_and_hide_emitters_agree_with_volpath(hide):
    check_z(block_z(seeds(_camera_in_fog(INTEGRATOR, hide), 6), None,
                    b=seeds(_camera_in_fog("volpath", hide), 6, side=1)))
