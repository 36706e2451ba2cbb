"""Emission sampling of emissive media in hypertexture_volpath (issue 16): closed-form
irradiance from a thin emissive ball, the same expectation with and without sampling,
the MIS density, σa·Le with scattering, derivatives of a fire-lit floor, extremes, and
nothing traced for scenes without emission."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import (block_z, check_z, grad_backward, grad_forward, jit_kernels,
                     ortho_scene, pixel_impact, seeds, sphere_medium)

T = mi.ScalarTransform4f
INTEGRATOR = "hypertexture_volpath"
LE = [4.0, 2.0, 1.0]


def fire_floor(sampling, res=16, spp=16, albedo=0.5, max_depth=4, **medium):
    """A scattering, emissive, noisy ball above a diffuse floor, seen from above."""
    med = sphere_medium(profile="linear", density=4.0, albedo=albedo, alpha=0.5,
                        perturbation={"type": "noise", "frequency": 3.0},
                        boundary={"type": "sphere", "radius": 0.5, "center": [0, 0.6, 0]},
                        skeleton="point 0 0.6 0", emission={"type": "rgb", "value": LE})
    med.update(medium)
    med = {k: v for k, v in med.items() if v is not None}
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": INTEGRATOR, "max_depth": max_depth,
                       "emission_sampling": sampling},
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(origin=[0, 1.5, 4], target=[0, 0.3, 0],
                                           up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "fire": {"type": "sphere", "radius": 0.8, "center": [0, 0.6, 0],
                 "bsdf": {"type": "null"}, "interior": med},
        "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(3),
                  "bsdf": {"type": "diffuse", "reflectance": 0.5}},
    })


def test_same_expectation_with_and_without_emission_sampling():
    """Fire + floor, albedo 0.5 (the fire lights itself, the floor, and is seen lit):
    block z-tests between independent seeds of both estimators."""
    on = seeds(fire_floor(True), 8)
    off = seeds(fire_floor(False), 8, spp=32)
    assert np.all(np.isfinite(on))
    check_z(block_z(on, None, b=off))


def _thin_ball_patch(sampling, sigma_t, albedo, radius=0.5, height=1.0, spp=256):
    """A uniform emissive ball (hard profile: σt constant inside) of ``radius`` centred
    ``height`` above a small diffuse patch facing it, the camera filled by the patch."""
    med = sphere_medium(profile="hard", density=sigma_t, albedo=albedo,
                        boundary={"type": "sphere", "radius": radius,
                                  "center": [0, height, 0]},
                        skeleton=f"point 0 {height} 0", emission=1.0)
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": INTEGRATOR, "max_depth": 2, "emission_sampling": sampling},
        "sensor": {"type": "perspective", "fov": 1,
                   "to_world": T().look_at(origin=[1.5, 0.6, 0], target=[0, 0, 0],
                                           up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "fire": {"type": "sphere", "radius": radius * 1.05, "center": [0, height, 0],
                 "bsdf": {"type": "null"}, "interior": med},
        "patch": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(0.5),
                  "bsdf": {"type": "diffuse", "reflectance": 1.0}},
    })


def _ball_irradiance(sigma_t, albedo, radius, height):
    """E at the patch centre: ∫ cos θ (σa/σt)(1 − exp(−σt·chord(θ))) dω over the ball's
    cone, chord(θ) = 2·sqrt(R² − h² sin² θ) (1-D quadrature of the closed form; for
    σt·chord → 0 it tends to σa·V/h², Gauss's theorem)."""
    theta_max = np.arcsin(radius / height)
    th = (np.arange(20000) + 0.5) / 20000 * theta_max
    chord = 2 * np.sqrt(np.maximum(radius ** 2 - height ** 2 * np.sin(th) ** 2, 0))
    f = np.cos(th) * np.sin(th) * (1 - albedo) * -np.expm1(-sigma_t * chord)
    return 2 * np.pi * f.sum() * theta_max / 20000


@pytest.mark.parametrize("sampling", [True, False])
def test_thin_emissive_ball_lights_patch_like_closed_form(sampling):
    sigma_t, albedo, radius, height = 0.2, 0.3, 0.5, 1.0
    e = _ball_irradiance(sigma_t, albedo, radius, height)
    volume = 4 / 3 * np.pi * radius ** 3
    assert e == pytest.approx((1 - albedo) * sigma_t * volume / height ** 2, rel=0.1)
    imgs = seeds(_thin_ball_patch(sampling, sigma_t, albedo, radius, height), 6)
    means = imgs.mean(axis=(1, 2, 3))          # the patch fills the film: L = E/π
    z = (means.mean() - e / np.pi) / (means.std(ddof=1) / np.sqrt(len(means)))
    assert abs(z) < 5, (means.mean(), e / np.pi, z)
    assert abs(means.mean() / (e / np.pi) - 1) < 0.05


def test_emission_with_scattering_is_sigma_a_le():
    """max_depth 1 (emission seen directly): L = (1 − a)·Le·(1 − exp(−σt·d)) for the
    uniform ball with albedo a = 0.6 — σt·Le would be 2.5× brighter."""
    res, albedo, density = 16, 0.6, 2.0
    med = sphere_medium(profile="hard", density=density, albedo=albedo,
                        emission={"type": "rgb", "value": LE})
    scene = ortho_scene(med, res=res, spp=16, integrator=INTEGRATOR, emitter=0.0,
                        max_depth=1)
    b = pixel_impact(res, 1.6)
    ref = ((1 - albedo) * (1 - np.exp(-density * 2 * np.sqrt(np.maximum(1 - b * b, 0)))))
    check_z(block_z(seeds(scene, 8), ref.mean(-1)[..., None] * np.array(LE)))


def test_cone_pdf_is_the_sampling_density():
    """The MIS uses ``_cone_pdf`` on both sides: it must be the density of the sampled
    directions (integrates to 1, equals the sampling pdf at the samples), from outside
    and from inside the emitters' bounding sphere."""
    scene = fire_floor(True, res=4, spp=1)
    integrator = scene.integrator()
    mi.render(scene)                       # collects the media and the sphere
    centre, radius = integrator._sphere
    n = 200_000
    rng = np.random.default_rng(1)
    for p in ([0.0, 0.0, 0.0], [2.0, 3.0, -1.0], [centre.x[0], centre.y[0], centre.z[0]]):
        p = mi.Point3f(*p)
        u = mi.Point2f(*(mi.Float(rng.random(n).astype(np.float32)) for _ in range(2)))
        w = mi.warp.square_to_uniform_sphere(u)
        integral = float(np.mean(np.array(integrator._cone_pdf(p, w))) * 4 * np.pi)
        assert integral == pytest.approx(1.0, abs=0.02)
        axis, cos_max, inside, pdf = integrator._cone(p)
        local = dr.select(inside, w, mi.warp.square_to_uniform_cone(u, cos_max))
        wo = dr.select(inside, local, mi.Frame3f(axis).to_world(local))
        ratio = np.array(integrator._cone_pdf(p, wo) / pdf)
        assert np.mean(np.abs(ratio - 1) < 1e-4) > 0.999


def test_mis_weights_sum_to_one_no_double_count():
    """Both strategies find the emission on the floor: with the weights summing to one
    the floor matches the unsampled estimator; the collected side's weight forced to 1
    (double counting) is caught by the same comparison (the test's power)."""
    off = seeds(fire_floor(False), 6, spp=32)[:, 10:].mean(axis=(1, 2, 3))
    on = seeds(fire_floor(True), 6)[:, 10:].mean(axis=(1, 2, 3))
    scene = fire_floor(True)
    scene.integrator()._collected_weight = lambda *args: mi.Float(1.0)
    doubled = seeds(scene, 6)[:, 10:].mean(axis=(1, 2, 3))

    def z(a):
        return (a.mean() - off.mean()) / np.sqrt(a.var(ddof=1) / 6 + off.var(ddof=1) / 6)
    assert abs(z(on)) < 5
    assert z(doubled) > 5 and doubled.mean() > 1.1 * off.mean()


@pytest.mark.parametrize("key, medium", [
    ("emission_scale", {"emission_scale": 1.5}),
    ("temperature_skeleton", {"emission": None, "temperature_skeleton": 1900.0,
                              "temperature_boundary": 900.0}),
])
def test_lit_floor_gradients_match_finite_differences(key, medium):
    """d mean(image)/dθ of the fire-lit floor in reverse and forward mode against central
    differences with common random numbers (the paths do not depend on the emission
    parameters, so the difference is smooth)."""
    scene = fire_floor(True, res=8, spp=8, **medium)
    k = f"fire.interior_medium.{key}"
    params = mi.traverse(scene)
    value = float(params[k][0])
    h = 1e-2 * value

    def mean_at(v):
        params[k] = v
        params.update()
        return float(np.mean(np.array(scene.integrator().render(scene, seed=5, spp=8))))
    fd = (mean_at(value + h) - mean_at(value - h)) / (2 * h)
    mean_at(value)
    back = grad_backward(scene, k, 5, 8)
    fwd = grad_forward(scene, k, 5, 8)
    assert fd != 0.0
    assert back == pytest.approx(fd, rel=2e-2)
    assert fwd == pytest.approx(back, rel=2e-3)


@pytest.mark.parametrize("medium", [
    {"density": 0.0},
    {"emission": None, "temperature_skeleton": 1e5, "temperature_boundary": 1e5},
    {"emission": 0.0},
    {"density": 1e4, "profile": "hard"},
])
def test_no_nan_at_extremes_with_emission_sampling(medium):
    img = np.array(mi.render(fire_floor(True, res=8, spp=4, **medium)))
    assert np.all(np.isfinite(img)) and np.all(img >= 0)
    if medium.get("emission", 1) == 0.0 or medium.get("density", 1) == 0.0:
        assert img.max() == 0.0


def largest_kernel(scene):
    """Operation count of the largest JIT kernel of a render (after a warm-up)."""
    jit_kernels(scene)
    return max(jit_kernels(scene, seed=1)[1].values())


def test_scene_without_emission_traces_no_emission_sampling():
    """No emissive medium: the sampling code is not traced (a probe that raises is never
    called) and the render kernel is the same size with the switch on and off; with an
    emissive medium it is traced (the kernel grows)."""
    def fail(*a, **k):
        raise AssertionError("emission sampling traced without emissive media")
    on, off = fire_floor(True, res=8, spp=4, emission=None), \
        fire_floor(False, res=8, spp=4, emission=None)
    on.integrator()._sample_emission = fail
    on.integrator()._cone = fail
    n_on, n_off = largest_kernel(on), largest_kernel(off)
    assert abs(n_on - n_off) < 20, (n_on, n_off)      # (a few literals may differ)
    grown = largest_kernel(fire_floor(True, res=8, spp=4)) \
        - largest_kernel(fire_floor(False, res=8, spp=4))
    assert grown > 200, grown


def test_cone_leaves_out_mass_only_where_points_find_it():
    """The scenes above exercise a cone narrower than the flame: for a thin flame the
    point chance c is large and the cone's sphere holds only most of the mass (the rest
    found by the points and the free flights, the MIS knowing the cone's range); for a
    dense core c ≈ 0 and the sphere is the emitter's proved ball."""
    from mi_hypertex.plugins._emission_sampling import MASS_SLACK, emitter_sphere
    from mi_hypertex.tracking import EmissionPoints
    thin = fire_floor(True).shapes()[0].interior_medium()
    c = EmissionPoints([thin]).chance_value
    assert c > 0.5
    full = emitter_sphere([thin])[1]
    assert emitter_sphere([thin], True, MASS_SLACK * c)[1] < 0.95 * full
    core = mi.load_dict(sphere_medium(profile="hard", density=2000.0, albedo=0.0,
                                      emission=4.0, alpha=0.0))
    c = EmissionPoints([core]).chance_value
    assert c < 1e-3
    assert emitter_sphere([core], True, MASS_SLACK * c)[1] == pytest.approx(1.0, abs=2e-3)
