"""The deformation inside the consumers of the field: the medium (bounds, renders, no
recompiles), ``hypertexture_surface`` and ``hypertexture_raymarch``."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import (block_z, check_z, ortho_scene, points, seeds, skin_medium, sphere_medium,
                     sphere_mesh)

GRAVITY_ONLY = {"type": "particle_deformation", "stiffness": 10.0, "friction": 2.0,
                "gravity": [0.0, -2.0, 0.0], "spacing": 0.25, "cutoff": 0.8, "time": 0.5}


def _time_key(params):
    return next(k for k in params.keys() if k.endswith("deformation.time"))


def test_bounds_cover_the_motion_and_follow_time():
    medium = mi.load_dict(sphere_medium(alpha=0.4, perturbation={"type": "noise"},
                                        deformation=dict(GRAVITY_ONLY, time=0.0)))
    lo0, hi0 = medium.bbox_arrays
    assert np.allclose(hi0, 1.4) and np.allclose(lo0, -1.4)
    params = mi.traverse(medium)
    params["deformation.time"] = 0.5
    params.update()
    model = medium.field.deformation
    u = np.array(model.u).T
    lo, hi = medium.bbox_arrays
    assert np.abs(u).max() > 0.05 and np.all(u[:, 1] <= 0)       # sagging
    d = -u                                                          # xᵢ(0) − xᵢ(t)
    assert np.allclose(lo, lo0 - np.maximum(d.max(0), 0), atol=1e-6)
    assert np.allclose(hi, hi0 - np.minimum(d.min(0), 0), atol=1e-6)
    assert lo[1] < lo0[1] - 0.05 and np.allclose(hi, hi0)        # grows downwards only
    # the bound holds: W ≤ 0 outside the box, W > 0 inside it somewhere
    rng = np.random.default_rng(4)
    p = rng.uniform(lo - 0.5, hi + 0.5, (20000, 3))
    w = np.array(medium.field.w(points(p)))
    outside = np.any((p < lo) | (p > hi), axis=1)
    assert np.all(w[outside] <= 0) and np.any(w[~outside] > 0)
    moved = model.positions()
    assert np.all(moved >= lo) and np.all(moved <= hi)
    # intersect_aabb reads the new box: a ray just below the old box now hits it
    ray = mi.Ray3f(mi.Point3f(0, -1.42, 5), mi.Vector3f(0, 0, -1))
    hit, _, _ = medium.intersect_aabb(ray)
    assert bool(hit[0])


@pytest.mark.parametrize("lookup", ["baked", "particles"])
def test_the_field_is_evaluated_at_the_inverse_deformation(lookup):
    plain = mi.load_dict(sphere_medium(alpha=0.5, perturbation={"type": "noise",
                                                                "frequency": 3.0}))
    moved = mi.load_dict(sphere_medium(alpha=0.5, perturbation={"type": "noise",
                                                                "frequency": 3.0},
                                       deformation=dict(GRAVITY_ONLY, lookup=lookup)))
    u = np.array(moved.field.deformation.u).T[0]            # every particle alike
    assert abs(u[1]) > 0.05
    p = np.random.default_rng(0).uniform(-0.7, 0.7, (2000, 3))
    w = np.array(moved.field.w(points(p)))
    ref = np.array(plain.field.w(points(p - u)))
    assert np.abs(w - ref).max() < 1e-4
    # burning: the object stays (same support), only Φ moves
    burn = mi.load_dict(sphere_medium(alpha=0.5, perturbation={"type": "noise",
                                                               "frequency": 3.0},
                                      deformation={"type": "particle_deformation",
                                                   "mode": "burning", "time": 0.5}))
    assert np.allclose(burn.bbox_arrays[1], plain.bbox_arrays[1])
    wb = np.array(burn.field.w(points(p)))
    assert np.abs(wb - np.array(plain.field.w(points(p)))).max() > 0.05
    q = np.array([[0.0, 0.0, 0.0]])                           # W = 1 on the skeleton
    assert np.allclose(np.array(burn.field.w(points(q))), 1.0)


def test_time_change_does_not_recompile():
    # Mitsuba may build the medium (seeding, first simulation) on a loader thread, whose
    # kernels the history of this thread need not show: so the reference set is what one
    # time change on this thread runs (a simulation step, the Ω⁻¹ lattice, the render),
    # and every later change, forwards or back into the cache, must reuse those kernels.
    medium = sphere_medium(density=10.0, perturbation={"type": "noise", "frequency": 4.0},
                           deformation={"type": "particle_deformation", "stiffness": 20.0,
                                        "wind_strength": 3.0, "time": 0.25})
    scene = ortho_scene(medium, res=16, spp=4, half_width=2.0)   # simulates to 0.25
    params = mi.traverse(scene)
    dr.eval(mi.render(scene, seed=1))
    dr.sync_thread()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        params[_time_key(params)] = 0.5
        params.update()
        dr.eval(mi.render(scene, seed=1))
        first = {k["hash"] for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT}
        for t in (0.75, 0.2):                         # forward, then back into the cache
            params[_time_key(params)] = t
            params.update()
            dr.eval(mi.render(scene, seed=1))
            later = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
            big = {k["hash"] for k in later if k["operation_count"] > 1000}
            assert len(big) >= 2 and big <= first   # the simulation step and the render
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


def test_render_differs_only_where_particles_moved():
    # an elongated box, rigid near the skeleton point at its left end (exponential
    # stiffness), sagging under gravity at its right end; a purely absorbing medium
    box = {"type": "cube", "to_world": mi.ScalarTransform4f().scale([2.0, 0.5, 0.5])}
    common = dict(boundary=box, skeleton="point -1.7 0 0", density=6.0, alpha=0.3,
                  albedo=0.0, perturbation={"type": "noise", "frequency": 3.0})
    deformation = {"type": "particle_deformation", "modulation": "exponential",
                   "stiffness": 0.5, "stiffness_axis": 1e4, "friction": 3.0,
                   "gravity": [0.0, -1.5, 0.0], "spacing": 0.2, "time": 2.0}
    images = {}
    for side, (name, extra) in enumerate((("rest", {}), ("moved", {"deformation": deformation}))):
        scene = ortho_scene(sphere_medium(**common, **extra), res=32, spp=16,
                            half_width=3.2)
        images[name] = seeds(scene, 6, side=side)      # independent samples per side
    x = (np.arange(32) + 0.5) / 32 * 6.4 - 3.2
    z = block_z(images["moved"], None, b=images["rest"])[..., 0]
    bx = x.reshape(8, 4).mean(1)
    static, moving = bx < -0.5, bx > 1.2
    check_z(z[:, static], min_blocks=4)          # the box's rigid end: 4 blocks
    assert np.nanmax(np.abs(z[:, moving])) > 8.0


def test_surface_and_raymarcher_see_the_deformation():
    medium = sphere_medium(alpha=0.0, deformation=GRAVITY_ONLY)
    surface = mi.load_dict({"type": "hypertexture_surface", "resolution": 24,
                            "field": medium})
    u = np.array(surface.field.deformation.u).T[0]
    v = np.array(mi.traverse(surface)["vertex_positions"]).reshape(-1, 3)
    # the unit sphere moved by u: |v − u| = 1
    assert np.abs(np.linalg.norm(v - u, axis=1) - 1.0).max() < 5e-3
    params = mi.traverse(surface)
    params[_time_key(params)] = 0.0
    params.update()
    v0 = np.array(mi.traverse(surface)["vertex_positions"]).reshape(-1, 3)
    assert np.abs(np.linalg.norm(v0, axis=1) - 1.0).max() < 5e-3

    marcher = mi.load_dict({"type": "hypertexture_raymarch", "field": medium,
                            "step": 0.02, "bisection": 20})
    b = np.linspace(-0.8, 0.8, 33)
    o = points(np.column_stack([np.zeros_like(b), b, np.full_like(b, 5.0)]))
    d = mi.Vector3f(points(np.tile([0.0, 0.0, -1.0], (len(b), 1))))
    t, hit = marcher.first_hit(o, d)
    exact = 5.0 - np.sqrt(1.0 - (b - u[1]) ** 2)
    assert np.all(np.array(hit)) and np.abs(np.array(t) - exact).max() < 2e-3


@pytest.mark.parametrize("deformation, message", [
    (dict(mass=0.0), "'mass' must be > 0"),
    (dict(stiffness=-3.0), "'stiffness' must be > 0"),
    (dict(scheme="explicit_euler", friction=0.0), "unstable at every step size"),
    (dict(wind_strenght=1.0), "wind_strenght"),
])
def test_plugin_errors(deformation, message):
    with pytest.raises(Exception, match=message):
        mi.load_dict(sphere_medium(deformation={"type": "particle_deformation",
                                                **deformation}))
    with pytest.raises(Exception, match="must be a nested 'particle_deformation'"):
        mi.load_dict(sphere_medium(deformation={"type": "noise"}))


def test_deformation_with_a_skin_is_bound_to_the_skin():
    # (it was refused before issue 17 §3; tests/test_skin_deform.py tests it in depth)
    d = skin_medium(sphere_mesh())
    d["deformation"] = {"type": "particle_deformation", "gravity": [0.0, -1.0, 0.0],
                        "time": 0.5}
    medium = mi.load_dict(d)
    assert medium.deformation.model.skin is medium.field.skin
    assert medium.field.bbox()[0][1] < mi.load_dict(skin_medium(sphere_mesh())).field.bbox()[0][1]
