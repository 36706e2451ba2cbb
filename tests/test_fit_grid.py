"""The majorant grid during fits (issue 12 §3): grids proved over a box of parameter
values (``FieldMedium.set_majorant_slack``, ``noise.box_interval(ranges=…)``), rebuilt
only when a value leaves the box, and fit()'s grid policy.

Oracles: the medium's own σt sampled densely (``verify_majorant``) at parameter values
drawn over the whole box (corners included), and the noise evaluated at random points and
parameter values inside the boxes it encloses.  Power: the exact grid of the box's centre
is caught below σt at the box's top corner, so the sampling does find a grid that is not
proved over the box."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import block_z, check_z, grid_scene, medium_of, sphere_medium

from mi_hypertex.field.majorant import (box_holds, parameter_box, verify_majorant)
from mi_hypertex.fit import FitError, resolve
from mi_hypertex.noise import SolidNoise, box_interval
from mi_hypertex.scene_params import resolve_key

NOISE = {"type": "noise", "basis": "perlin", "fractal": "fbm", "octaves": 3,
         "frequency": 2.0, "amplitude": 1.0, "seed": 4}
SLACK = {"alpha": 0.2, "frequency": 0.1, "offset": 0.1, "amplitude": 0.1}


def _scene(**kw):
    medium = sphere_medium(profile="linear", density=6.0, alpha=0.6, perturbation=dict(NOISE),
                           majorant_resolution=12, **kw)
    return grid_scene(medium, grid=True, res=8, spp=2)


def _key(params, name):
    return resolve_key(list(params.keys()), name)


def _write(params, values):
    for name, v in values.items():
        key = _key(params, name)
        old = params[key]
        params[key] = type(old)(*[float(x) for x in v]) if len(v) > 1 else float(v[0])
    params.update()


def _draw(ranges, rng, corner=None):
    """Values inside the box: a random point, or a corner (0: all lows, 1: all highs)."""
    out = {}
    for name, (lo, hi) in ranges.items():
        t = rng.random(lo.shape) if corner is None else np.full(lo.shape, float(corner))
        out[name] = lo + t * (hi - lo)
    return out


def test_interval_grid_bounds_sigma_t_over_its_box():
    scene = _scene()
    medium, params = medium_of(scene), mi.traverse(scene)
    medium.set_majorant_slack(SLACK)
    grid = medium.majorant_grid()
    ranges = medium._majorant_w[1].ranges
    assert set(ranges) == set(SLACK) and medium.majorant_builds == 1
    rng = np.random.default_rng(11)
    for trial in range(8):
        values = _draw(ranges, rng, corner=trial if trial < 2 else None)
        _write(params, values)
        assert medium.majorant_grid() is grid, "a value inside the box rebuilt the grid"
        check = verify_majorant(medium, grid, n=3, seed=trial)
        assert check.valid, (f"σt above the interval grid at {values}: {check.violations} "
                             f"samples, max σt/μ̄ {check.max_ratio:.4f}")
    assert medium.majorant_builds == 1
    # power: the exact grid at the box's centre is below σt at the box's top corner
    medium.set_majorant_slack(None)
    _write(params, {"alpha": [0.6], "frequency": [2.0] * 3, "offset": [0.0] * 3,
                    "amplitude": [1.0]})
    exact = medium.majorant_grid()
    assert medium._majorant_w[1].ranges is None and medium.majorant_builds == 2
    _write(params, _draw(ranges, rng, corner=1))
    medium._majorant = medium._majorant_w = None            # look up the old grid
    shrunk = verify_majorant(medium, exact, n=3, seed=99)
    assert not shrunk.valid and shrunk.max_ratio > 1.01, \
        "the sampling cannot tell a grid proved over the box from the exact one"


def test_grid_rebuilt_only_when_a_value_leaves_its_box():
    scene = _scene()
    medium, params = medium_of(scene), mi.traverse(scene)
    medium.set_majorant_slack({"alpha": 0.1})
    first = medium.majorant_grid()
    lo, hi = medium._majorant_w[1].ranges["alpha"]
    assert lo[0] < 0.6 < hi[0] and np.isclose(hi[0] - lo[0], 0.12, rtol=1e-4)
    _write(params, {"alpha": [0.65]})
    assert medium.majorant_grid() is first and medium.majorant_builds == 1
    _write(params, {"density": [7.0]})        # only the cheap density·profile step
    assert medium.majorant_builds == 1
    _write(params, {"alpha": [0.7]})          # outside [0.54, 0.66]: a new box around 0.7
    medium.majorant_grid()
    lo, hi = medium._majorant_w[1].ranges["alpha"]
    assert medium.majorant_builds == 2 and lo[0] < 0.7 < hi[0]
    _write(params, {"frequency": [2.1] * 3})  # not boxed: its fingerprint rebuilds
    medium.majorant_grid()
    assert medium.majorant_builds == 3
    medium.set_majorant_slack(None)           # exact grids again
    medium.majorant_grid()
    assert medium.majorant_builds == 4 and medium._majorant_w[1].ranges is None


def test_box_interval_encloses_noise_over_parameter_ranges():
    noise = SolidNoise(basis="perlin", fractal="fbm", octaves=3, frequency=2.0,
                       amplitude=1.0, seed=4)
    base = {k: np.ravel(np.array(noise.params[k], np.float64)) for k in
            ("frequency", "offset", "amplitude")}
    ranges = parameter_box(base, {"frequency": 0.1, "offset": 0.2, "amplitude": 0.2})
    rng = np.random.default_rng(5)
    boxes = 256
    c = rng.uniform(-1.5, 1.5, (boxes, 3))
    h = rng.uniform(0.01, 0.15, (boxes, 1)) * np.ones((1, 3))
    lo_b, hi_b = c - h, c + h
    pl = lambda a: mi.Point3f(*[mi.Float(a[:, i]) for i in range(3)])  # noqa: E731
    to = lambda v: tuple(mi.Vector3f(*[float(a) for a in x]) if len(x) == 3  # noqa: E731
                         else mi.Float(float(x[0])) for x in v)
    e_lo, e_hi = box_interval(noise, pl(lo_b), pl(hi_b),
                              ranges={k: to(v) for k, v in ranges.items()})
    e_lo, e_hi = np.array(e_lo), np.array(e_hi)
    exact_lo = np.array(box_interval(noise, pl(lo_b), pl(hi_b))[0])
    assert np.all(e_lo <= exact_lo + 1e-6) and np.mean(e_lo < exact_lo - 1e-3) > 0.3
    worst = np.inf
    for trial in range(12):                       # parameter values over the whole box
        values = _draw(ranges, rng, corner=trial if trial < 2 else None)
        for k, v in values.items():
            noise.params[k] = dr.opaque(type(noise.params[k]), v.tolist() if len(v) > 1
                                        else float(v[0]))
        u = rng.random((boxes * 8, 3))
        p = np.repeat(lo_b, 8, 0) + u * np.repeat(hi_b - lo_b, 8, 0)
        phi = np.clip(np.array(noise.eval(pl(p))), -1, 1)
        worst = min(worst, float(np.min(phi - np.repeat(e_lo, 8))),
                    float(np.min(np.repeat(e_hi, 8) - phi)))
    assert worst >= -1e-4, f"the noise left its enclosure by {-worst:g}"


def test_slack_and_mode_validation():
    scene = _scene()
    medium = medium_of(scene)
    assert set(medium.majorant_interval_params()) >= {"alpha", "frequency", "offset"}
    with pytest.raises(ValueError, match="lacunarity.*allowed: alpha"):
        medium.set_majorant_slack({"lacunarity": 0.1})
    for bad in (0.0, -0.1, 2.0, float("nan"), "wide"):
        with pytest.raises(ValueError, match="'alpha' must be a number in \\(0, 1\\]"):
            medium.set_majorant_slack({"alpha": bad})
    assert medium.majorant_slack is None
    from mi_hypertex.fit import fit
    with pytest.raises(FitError, match="'majorant_grid' must be one of auto, interval"):
        fit(scene, np.zeros((8, 8, 3)), "alpha", majorant_grid="sometimes")
    assert not box_holds({"alpha": (np.array([0.5]), np.array([0.7]))}, {"alpha": [0.71]})


def test_fit_policy_sets_box_and_restores():
    import sys
    F = sys.modules["mi_hypertex.fit.fit"]
    scene = _scene()
    medium, params = medium_of(scene), mi.traverse(scene)
    integ = scene.integrator()
    cases = [("alpha", "auto", True, {"alpha": F.FIT_GRID_SLACK}),
             ("alpha,frequency", "interval", True, {"alpha": F.FIT_GRID_SLACK,
                                                    "frequency": F.FIT_GRID_SLACK}),
             ("lacunarity", "auto", False, None),         # no interval bound: grid off
             ("density", "auto", True, None),             # no geometry unknown
             ("alpha", "rebuild", True, None), ("alpha", False, False, None)]
    for names, mode, grid_on, slack in cases:
        unknowns = resolve(params, names)
        saved = F._grid_policy([integ], unknowns, mode, [params])
        assert integ.use_majorant_grid is grid_on, (names, mode)
        assert medium.majorant_slack == slack, (names, mode)
        for obj, attr, was in saved:
            setattr(obj, attr, was)
        assert integ.use_majorant_grid is True and medium.majorant_slack is None
    integ.use_majorant_grid = False              # 'auto' keeps a scene's grid off
    F._grid_policy([integ], resolve(params, "alpha"), "auto", [params])
    assert integ.use_majorant_grid is False and medium.majorant_slack is None


def test_interval_grid_renders_the_same_image():
    """A render through the interval grid agrees with one without any grid (the grid
    only moves null collisions), at a value inside the box away from its centre."""
    scene = _scene()
    medium, params = medium_of(scene), mi.traverse(scene)
    medium.set_majorant_slack({"alpha": 0.25})
    medium.majorant_grid()
    _write(params, {"alpha": [0.7]})
    integ = scene.integrator()
    a = np.array([np.array(integ.render(scene, seed=s, spp=8)) for s in range(6)])
    assert medium.majorant_builds == 1          # 0.7 lies in the box around 0.6
    integ.use_majorant_grid = False
    b = np.array([np.array(integ.render(scene, seed=100 + s, spp=8)) for s in range(6)])
    check_z(block_z(a[..., :3], b=b[..., :3], block=2))
