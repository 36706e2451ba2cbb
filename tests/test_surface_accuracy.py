"""Accuracy of the extracted mesh (issue 3 §6): watertight by rays, and agreement with
the exact ray-marcher on a smooth case."""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

pytest.importorskip("skimage")
pytest.importorskip("trimesh")

from helpers import points  # noqa: E402
from mi_hypertex.surface import extract_surface  # noqa: E402


def _smooth_medium():
    """Sphere H, point skeleton, low-frequency Perlin Φ at R, small α: a smooth bumpy
    sphere (radius within [1, 1 + α])."""
    return {"type": "hypertexture", "boundary": {"type": "sphere"}, "skeleton": "point 0 0 0",
            "perturbation": {"type": "noise", "frequency": 1.5, "seed": 3},
            "alpha": 0.15, "phi_at": "boundary"}


def _mesh_scene(v, f):
    mesh = mi.Mesh("m", len(v), len(f))
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.asarray(v, np.float32).ravel())
    params["faces"] = mi.UInt32(np.asarray(f, np.uint32).ravel())
    params.update()
    return mi.load_dict({"type": "scene", "m": mesh})


def _directions(n, rng):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1)[:, None]


@pytest.fixture(scope="module")
def smooth():
    medium = _smooth_medium()
    field = mi.load_dict(medium).field
    res = 64
    info = {}
    v, f, _ = extract_surface(field, res, info=info)
    return medium, v, f, info


def test_watertight_by_rays(smooth):
    _, v, f, info = smooth
    assert info["watertight"]
    scene = _mesh_scene(v, f)
    rng = np.random.default_rng(0)
    n = 20000
    # several points strictly inside (r < 0.6 < the surface's minimum radius 1)
    for c in ([0, 0, 0], [0.5, 0.1, -0.2], [-0.3, -0.4, 0.3], [0.05, 0.55, 0.0]):
        d = _directions(n, rng)
        o = np.tile(np.asarray(c, np.float64), (n, 1))
        si = scene.ray_intersect(mi.Ray3f(points(o), mi.Vector3f(points(d))))
        hit = np.array(si.is_valid())
        assert hit.all(), f"{(~hit).sum()} of {n} rays from {c} escape the mesh"


def test_raymarch_and_mesh_agree_on_a_smooth_case(smooth):
    medium, v, f, info = smooth
    h = info["cell"]
    scene = _mesh_scene(v, f)
    marcher = mi.load_dict({"type": "hypertexture_raymarch", "field": medium,
                            "step": 0.005, "bisection": 24})
    rng = np.random.default_rng(1)
    n = 20000
    u = _directions(n, rng)
    o = 3.0 * u                                            # outside the box, towards G
    d = -u + 0.15 * rng.normal(size=(n, 3))                # not exactly radial
    d /= np.linalg.norm(d, axis=1)[:, None]
    t_ref, hit_ref = marcher.first_hit(points(o), mi.Vector3f(points(d)))
    t_ref, hit_ref = np.array(t_ref, np.float64), np.array(hit_ref, bool)
    si = scene.ray_intersect(mi.Ray3f(points(o), mi.Vector3f(points(d))))
    t_mesh, hit_mesh = np.array(si.t, np.float64), np.array(si.is_valid(), bool)
    both = hit_ref & hit_mesh
    # silhouettes may disagree on a handful of grazing rays only
    assert np.mean(hit_ref != hit_mesh) < 2e-3
    assert both.mean() > 0.9
    err = np.abs(t_mesh[both] - t_ref[both])
    n_mesh = np.stack([np.array(si.n[k], np.float64) for k in range(3)], 1)[both]
    perp = err * np.abs(np.sum(n_mesh * d[both], axis=1))   # distance across the surface
    # after Newton refinement the error is the triangles' chordal error, O(h²·κ).
    # Measured at res 64 (h = 0.0359, h² = 1.3e-3): along the ray median 2.6e-4,
    # 99.9 % 5.0e-3, max 1.0e-2 (grazing rays); across the surface max 2.1e-3.
    assert np.median(err) < 0.5 * h * h
    assert perp.max() < 3 * h * h
    assert np.quantile(err, 0.999) < 0.015
    assert err.max() < 0.03
