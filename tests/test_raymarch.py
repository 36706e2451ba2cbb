"""The ``hypertexture_raymarch`` integrator: the paper's ray-marcher (§2.1) as the exact
reference for hard hypertextures."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import block_means, points, sphere_medium
from mi_hypertex.field.lipschitz import lipschitz_bound

DIFFUSE = {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.5}}


def lit_scene(integrator, obj=None, res=32, spp=16, sky=0.2):
    """Perspective view of the origin over a ground plane, sun + sky."""
    d = {"type": "scene", "integrator": integrator,
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": mi.ScalarTransform4f().look_at(origin=[0, 1, 5],
                                                               target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": res, "height": res,
                             "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                    "sampler": {"type": "independent", "sample_count": spp}},
         "sun": {"type": "directional", "direction": [-1, -1, -0.5], "irradiance": 3.0},
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": sky}},
         "ground": {"type": "rectangle", "bsdf": {"type": "diffuse"},
                    "to_world": mi.ScalarTransform4f().translate([0, -1, 0])
                    @ mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(4)}}
    if obj is not None:
        d["obj"] = obj
    return mi.load_dict(d)


def marcher(medium=None, **kw):
    return mi.load_dict({"type": "hypertexture_raymarch",
                         "field": medium or sphere_medium(alpha=0.0), **kw})


def down_rays(b):
    """Rays from z = 5 straight down -z at impact parameters b along x."""
    b = np.asarray(b, dtype=np.float64)
    o = np.stack([b, np.zeros_like(b), np.full_like(b, 5.0)], axis=1)
    d = np.tile([0.0, 0.0, -1.0], (len(b), 1))
    return points(o), mi.Vector3f(points(d))


@pytest.mark.parametrize("max_depth, sky", [(2, 0.0), (2, 0.2), (3, 0.2)])
def test_sphere_renders_like_mitsuba_sphere(max_depth, sky):
    ref = np.array(mi.render(lit_scene({"type": "path", "max_depth": max_depth},
                                       {"type": "sphere", "bsdf": DIFFUSE}, sky=sky), seed=3))
    integ = {"type": "hypertexture_raymarch", "max_depth": max_depth, "bsdf": DIFFUSE,
             "field": sphere_medium(alpha=0.0)}
    img = np.array(mi.render(lit_scene(integ, sky=sky), seed=3))
    assert np.all(np.isfinite(img))
    # same seed, same camera rays; BSDF samples differ (another tangent frame), so
    # compare means of the whole image and of 8×8 blocks
    assert abs(img.mean() - ref.mean()) < 0.01 * ref.mean()
    assert np.max(np.abs(block_means(img - ref, 8))) < 0.02
    if sky == 0.0:   # the sun alone is deterministic: pixel by pixel, up to silhouettes
        bad = np.abs(img - ref).max(axis=-1) > 1e-3
        assert bad.mean() < 0.03, bad.mean()


def test_hit_depth_is_the_exact_implicit_surface():
    # constant Φ at R: W = 0 on the sphere r = σρ, σ = 1 − α/2(Φ − 1) = 1.45
    medium = sphere_medium(alpha=0.6, phi_at="boundary",
                           perturbation={"type": "uniform", "value": -0.5})
    sigma = 1.0 - 0.5 * 0.6 * (-0.5 - 1.0)
    b = np.linspace(0.0, 1.4, 57)
    for kw in ({}, {"step": 0.05, "bisection": 20}):
        t, hit = marcher(medium, **kw).first_hit(*down_rays(b))
        assert np.all(np.array(hit))
        exact = 5.0 - np.sqrt(sigma ** 2 - b ** 2)
        assert np.max(np.abs(np.array(t) - exact)) < 2e-4
    # outside the perturbed ball: no hit
    t, hit = marcher(medium).first_hit(*down_rays([1.46, 1.6, 2.0]))
    assert not np.any(np.array(hit)) and np.all(np.isinf(np.array(t)))


def test_safe_finds_thin_features_a_coarse_step_misses():
    # grazing rays cross only a thin cap of the unit sphere (chord 2√(1 − b²) < step):
    # samples at z = 1, 0.6, 0.2, … miss it where √(1 − b²) < 0.2
    b = np.linspace(0.95, 0.995, 46)
    _, coarse = marcher(step=0.4).first_hit(*down_rays(b))
    t, safe = marcher(step=0.4, safe=True, tolerance=1e-3).first_hit(*down_rays(b))
    coarse, safe = np.array(coarse), np.array(safe)
    assert not coarse.all()
    assert safe.all()
    assert np.max(np.abs(np.array(t) - (5.0 - np.sqrt(1.0 - b ** 2)))) < 2e-4


def test_safe_with_noise_matches_a_fine_march():
    medium = sphere_medium(alpha=0.5, phi_at="boundary",
                           perturbation={"type": "noise", "frequency": 6.0,
                                         "fractal": "turbulence", "octaves": 2})
    rng = np.random.default_rng(1)
    xy = rng.uniform(-1.6, 1.6, (4096, 2))
    o = points(np.column_stack([xy, np.full(len(xy), 5.0)]))
    d = mi.Vector3f(points(np.tile([0.0, 0.0, -1.0], (len(xy), 1))))
    t_fine, fine = marcher(medium, step=2e-3).first_hit(o, d)
    _, coarse = marcher(medium, step=0.4).first_hit(o, d)
    t_safe, safe = marcher(medium, safe=True, step=0.4, tolerance=1e-3).first_hit(o, d)
    fine, coarse, safe = np.array(fine), np.array(coarse), np.array(safe)
    assert (fine & ~coarse).sum() > 20                # the coarse march misses features
    assert (fine & ~safe).sum() <= 2                  # the safe one does not (≤ tolerance)
    both = fine & safe
    assert np.median(np.abs(np.array(t_fine)[both] - np.array(t_safe)[both])) < 1e-4


def test_lipschitz_bound_holds():
    medium = mi.load_dict(sphere_medium(
        boundary={"type": "sphere", "radius": 1.2, "center": [0.1, 0, 0]},
        skeleton="point 0.3 0.2 0", alpha=0.7, perturbation={"type": "noise",
                                                             "frequency": 3.0}))
    bound = lipschitz_bound(medium.field, medium.perturbation.noise)
    lo, hi = medium.field.bbox()
    p = np.random.default_rng(0).uniform(lo, hi, (20000, 3))
    _, g = medium.field.grad(points(p))
    assert np.max(np.linalg.norm(np.array(g), axis=0)) <= bound


@pytest.mark.parametrize("kw, name", [
    ({"step": -1.0}, "step"), ({"step": 0.0}, "step"), ({"tolerance": 0.0}, "tolerance"),
    ({"bisection": 2.5}, "bisection"), ({"bisection": -1}, "bisection"),
    ({"max_depth": 0}, "max_depth"), ({"safe": 1}, "safe"),
])
def test_bad_parameters_name_the_parameter(kw, name):
    with pytest.raises(Exception, match=f"'{name}'"):
        marcher(**kw)


def test_missing_field_and_unsupported_safe():
    with pytest.raises(Exception, match="'field'"):
        mi.load_dict({"type": "hypertexture_raymarch"})
    with pytest.raises(Exception, match="'safe' needs a 'sphere'"):
        marcher(sphere_medium(boundary={"type": "cube"}), safe=True)
    with pytest.raises(Exception, match="'safe' needs a skeleton of exactly one point"):
        marcher(sphere_medium(skeleton="segment -0.3 0 0 0.3 0 0"), safe=True)
    with pytest.raises(Exception, match="'safe' needs the perturbation"):
        marcher(sphere_medium(perturbation={"type": "uniform", "value": 0.1}), safe=True)
