"""The ``hypertexture_surface`` shape and :func:`mi_hypertex.surface.extract_surface`."""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

pytest.importorskip("skimage")
trimesh = pytest.importorskip("trimesh")

from mi_hypertex.surface import extract_surface  # noqa: E402


def _medium(alpha=0.0, noise=False, **extra):
    d = {"type": "hypertexture", "boundary": {"type": "sphere"},
         "skeleton": "point 0 0 0", "alpha": alpha, **extra}
    if noise:
        d["perturbation"] = {"type": "noise", "frequency": 3.0}
    return d


@pytest.fixture(scope="module")
def sphere_field():
    return mi.load_dict(_medium()).field


def test_sphere_at_alpha_zero(sphere_field):
    res = 48
    info = {}
    v, f, n = extract_surface(sphere_field, res, info=info)
    r = np.linalg.norm(v.astype(np.float64), axis=1)
    assert np.abs(r - 1).max() < 1e-3                    # Newton puts vertices on W = 0
    h = info["cell"]
    assert h == pytest.approx(2.0 / res)
    assert np.isfinite(n).all()
    assert np.sum(n * v / r[:, None], axis=1).min() > 0.999     # radial, outward
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0                                # outward winding
    # chordal error of the triangles: face centroids within O(h²) of the sphere
    c = np.linalg.norm(mesh.triangles_center, axis=1)
    assert np.abs(c - 1).max() < h * h


def test_raw_marching_cubes_within_a_cell(sphere_field):
    v, _, _ = extract_surface(sphere_field, 32, refine_steps=0)
    assert np.abs(np.linalg.norm(v, axis=1) - 1).max() < 2.0 / 32


def test_noise_perturbed_is_watertight():
    field = mi.load_dict(_medium(alpha=0.5, noise=True, phi_at="boundary")).field
    info = {}
    v, f, n = extract_surface(field, 64, info=info)
    assert info["watertight"], info
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.volume > 0
    assert np.isfinite(v).all() and np.isfinite(n).all()
    assert np.allclose(np.linalg.norm(n, axis=1), 1, atol=1e-4)
    # refined vertices lie on W = 0
    w = np.asarray(field.w(mi.Point3f(v[:, 0], v[:, 1], v[:, 2])).numpy())
    assert np.abs(w).max() < 1e-3


class _Constant:
    def __init__(self, value):
        self.value = value

    def w(self, p):
        return mi.Float(self.value) + 0.0 * p.x

    def bbox(self):
        return np.array([-1.0, -1, -1]), np.array([1.0, 1, 1])


@pytest.mark.parametrize("value", [-1.0, 1.0])
def test_no_surface_is_an_error(value):
    with pytest.raises(ValueError, match="hypertexture_surface: the field has no surface"):
        extract_surface(_Constant(value), 16)


def _scene(shape):
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "path", "max_depth": 4},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5],
                                                              target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16},
                   "sampler": {"type": "independent", "sample_count": 4}},
        "emitter": {"type": "constant"},
        "shape": shape})


def test_plugin_renders_with_a_bsdf():
    scene = _scene({"type": "hypertexture_surface", "resolution": 24,
                    "field": _medium(),
                    "bsdf": {"type": "diffuse",
                             "reflectance": {"type": "rgb", "value": [0.2, 0.2, 0.2]}}})
    img = np.array(mi.render(scene))
    assert np.isfinite(img).all()
    assert abs(img[8, 8, 0] - img[0, 0, 0]) > 0.3         # the sphere is visible
    shape = scene.shapes()[0]
    assert shape.extraction["watertight"]
    assert "vertex_normals" in mi.traverse(shape)


@pytest.mark.parametrize("shape, message", [
    ({"resolution": 4}, "'resolution' must be an integer in \\[8, 1024\\]"),
    ({"refine_steps": -1}, "'refine_steps'"),
    ({"field": {"type": "diffuse"}}, "'field' must be"),
])
def test_plugin_errors(shape, message):
    d = {"type": "hypertexture_surface", "field": _medium(), **shape}
    if "field" in shape and shape["field"]["type"] == "diffuse":
        d.pop("field")
        d["bsdf"] = {"type": "diffuse"}
    with pytest.raises(Exception, match="hypertexture_surface: " + message):
        mi.load_dict(d)
