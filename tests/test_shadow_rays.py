"""Issue 17 §1 (texel skins fast): the shadow rays of ``hypertexture_volpath``'s plain
renders — Russian roulette on the ratio-tracking transmittance
(tracking.track_transmittance, ``roulette``) and no tracking of a segment that ends on
an opaque surface — against oracles: the closed-form transmittance of the linear ball
and Mitsuba's own ``volpath`` on an opaque core inside a heterogeneous medium."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from helpers import (assert_mean_agrees, axis_rays, block_z, check_z, linear_ball_depth,
                     seeded_sampler, seeds, sphere_medium)
from mi_hypertex.tracking import ROULETTE, track_transmittance

T = mi.ScalarTransform4f


def test_roulette_keeps_the_linear_ball_transmittance():
    # σt = density·(1 − r): T = exp(−τ(b)) ≈ 0.01, far below the roulette's threshold;
    # with the roulette a share of the walks ends at T = 0 exactly (without it, ratio
    # tracking in the linear ball never reaches 0), and the mean stays exp(−τ)
    density, b, n = 6.0, 0.3, 1 << 17
    tau = float(linear_ball_depth(b, 1.0, density))
    assert np.exp(-tau) < ROULETTE / 2
    medium = mi.load_dict(sphere_medium(profile="linear", density=density,
                                        majorant_resolution=8))
    medium.majorant_grid()
    for roulette in (0.0, ROULETTE, 0.5):
        for grid in (True, False):
            tr = np.array(track_transmittance(medium, axis_rays(n, b), mi.Float(dr.inf),
                                              seeded_sampler(n), True, grid, roulette)[0])
            assert_mean_agrees(tr, np.exp(-tau), rel=0.0)
            if roulette > 0:
                assert np.mean(tr == 0.0) > 0.5
            else:
                assert np.mean(tr == 0.0) < 1e-3


def _core_scene(integrator, res=16, spp=32):
    """A noisy linear-profile ball (σt up to 6) around an opaque diffuse core whose
    exterior is the same medium (as the cotton torus's core), a sun and an environment:
    half of the shadow rays from the medium end on the core."""
    med = sphere_medium(profile="linear", density=6.0, alpha=0.5,
                        albedo={"type": "rgb", "value": [0.9, 0.8, 0.7]},
                        perturbation={"type": "noise", "frequency": 3.0},
                        phase={"type": "hg", "g": 0.3})
    med["id"] = "fog"
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": integrator, "max_depth": 8},
        "fog": med,
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, 1, 4.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.3}},
        "sun": {"type": "directional", "direction": [-0.4, -0.8, -0.3],
                "irradiance": {"type": "rgb", "value": [3.0, 2.8, 2.5]}},
        "container": {"type": "cube", "to_world": T().scale(1.1), "bsdf": {"type": "null"},
                      "interior": {"type": "ref", "id": "fog"}},
        "core": {"type": "sphere", "radius": 0.55,
                 "bsdf": {"type": "diffuse",
                          "reflectance": {"type": "rgb", "value": [0.6, 0.2, 0.1]}},
                 "exterior": {"type": "ref", "id": "fog"}},
    })


def test_opaque_core_inside_a_medium_agrees_with_volpath():
    ours = seeds(_core_scene("hypertexture_volpath"), 6)
    ref = seeds(_core_scene("volpath"), 6, side=1)          # independent samples
    assert np.all(np.isfinite(ours))
    check_z(block_z(ours, None, b=ref))
    assert abs(ours.mean() / ref.mean() - 1) < 0.03
