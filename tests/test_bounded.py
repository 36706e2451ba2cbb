"""Bounded work (issue 15 §4): inputs whose render or simulation would not finish are
refused before the work starts, with the limit named; thick media end shadow rays early."""

import math

import mitsuba as mi
import numpy as np
import pytest

from helpers import ortho_scene, render, sphere_medium
from mi_hypertex.deform import ParticleDeformation
from mi_hypertex.deform.model import MAX_FRAMES, MAX_PARTICLE_STEPS
from mi_hypertex.field.projection import Primitives
from mi_hypertex.geometry.boundary import Boundary
from mi_hypertex.geometry.skeleton import parse_skeleton
from mi_hypertex.plugins.medium import MAX_OPTICAL_DEPTH, WorkLimitError


def test_density_beyond_the_optical_depth_limit_is_refused_at_load():
    # unit sphere, point skeleton: bounds [-1, 1]³, diagonal 2√3 ≈ 3.46
    with pytest.raises(Exception, match=r"'density' 1e\+07 .*optical depth.*1e\+06.*"
                                        r"'density' <= 2\.89e\+05"):
        mi.load_dict(sphere_medium(density=1e7))
    with pytest.raises(Exception, match="'density' must be a finite number >= 0 and <= 1e"):
        mi.load_dict(sphere_medium(density=1e30))      # -D density=1e30 never ended
    mi.load_dict(sphere_medium(density=0.9 * MAX_OPTICAL_DEPTH / (2 * math.sqrt(3))))


def test_density_beyond_the_limit_through_traverse():
    medium = mi.load_dict(sphere_medium(density=10.0))
    params = mi.traverse(medium)
    params["density"] = 1e9
    with pytest.raises(WorkLimitError, match="optical depth"):
        params.update()
    params["density"] = 10.0
    params.update()


def test_a_deformation_that_blows_the_bounds_up_is_refused():
    """wind_strength = 1e9 (hung the majorant-grid walk): refused, the limit named."""
    deformation = {"type": "particle_deformation", "wind_strength": 1e9, "spacing": 0.4,
                   "time": 0.5}
    with pytest.raises(Exception, match=r"more than 1000 × its undeformed size.*"
                                        r"'wind_strength'"):
        mi.load_dict(sphere_medium(deformation=deformation))


def _bound(**kw):
    d = ParticleDeformation(**kw)
    d.bind(Boundary(mi.load_dict({"type": "sphere"})),
           Primitives(parse_skeleton("point 0 0 0")))
    return d


def test_time_far_ahead_fails_before_simulating():
    d = _bound(spacing=0.5)
    with pytest.raises(ValueError, match=f"at most {MAX_FRAMES} per change"):
        d.set_time(1e4)                        # 240000 frames at 24 fps: was > 180 s
    d.set_time(0.5)                            # a sensible change still works
    assert d.time == 0.5


def test_simulation_cost_is_bounded():
    d = _bound(spacing=0.1, substeps=100_000)
    steps = 24 * 100_000 * d.count
    assert steps > MAX_PARTICLE_STEPS
    with pytest.raises(ValueError, match=r"particle steps \(at most 5e\+09 per change\)"):
        d.set_time(1.0)


def test_thick_medium_shadow_rays_end_early_and_stay_unbiased():
    """A hard ball at the optical-depth limit: shadow rays through it end once T < e^-50,
    the image is finite, and the ball's silhouette is black against a white background
    (albedo 0: each pixel is exp(-τ), 0 inside the silhouette, 1 outside)."""
    density = 0.5 * MAX_OPTICAL_DEPTH / (2 * math.sqrt(3))
    medium = sphere_medium(density=density, profile="hard", albedo=0.0, alpha=0.0)
    scene = ortho_scene(medium, res=16, spp=4, integrator="hypertexture_volpath")
    img = render(scene, seed=3)
    assert np.all(np.isfinite(img))
    x = (np.arange(16) + 0.5) / 16 * 3.2 - 1.6
    r = np.hypot(*np.meshgrid(x, x))
    assert np.all(img[r < 0.9] == 0.0)
    assert np.allclose(img[r > 1.1], 1.0, atol=1e-6)
