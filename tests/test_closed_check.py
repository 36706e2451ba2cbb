"""The boundary's closed-and-orientable check without trimesh
(:func:`mi_hypertex.geometry.boundary.closed_orientable`): the same verdicts as trimesh's
``is_watertight`` / ``is_winding_consistent`` of ``Trimesh(v, f, process=True)``, which the
load used before, on closed meshes and on their broken copies."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh

from mi_hypertex.geometry.boundary import closed_orientable


def _variants(mesh):
    v, f = np.array(mesh.vertices), np.array(mesh.faces)
    flip = f.copy()
    flip[3] = flip[3][::-1]
    yield "closed", v, f
    yield "one face missing", v, f[1:]
    yield "one face flipped", v, flip
    yield "every face flipped", v, f[:, ::-1]
    yield "split at every face (seams)", v[f].reshape(-1, 3), np.arange(3 * len(f)).reshape(-1, 3)
    yield "a face twice", v, np.concatenate([f, f[:1]])
    yield "two copies glued on an edge", *_glued(v, f)


def _glued(v, f):
    """Two copies sharing one vertex pair: that edge has four faces (not watertight)."""
    a, b = f[0][:2]
    w = v + 10.0
    w[a], w[b] = v[a], v[b]
    return np.concatenate([v, w]), np.concatenate([f, f + len(v)])


MESHES = {"icosphere": trimesh.creation.icosphere(2), "box": trimesh.creation.box(),
          "torus": trimesh.creation.torus(1.0, 0.3), "cylinder": trimesh.creation.cylinder(0.5, 1.0)}


@pytest.mark.parametrize("name", list(MESHES))
def test_verdicts_are_trimeshs(name):
    seen = set()
    for what, v, f in _variants(MESHES[name]):
        m = trimesh.Trimesh(v, f, process=True, validate=False)
        expected = (bool(m.is_watertight), bool(m.is_winding_consistent))
        assert closed_orientable(v, f) == expected, (name, what)
        seen.add(expected)
    assert {(True, True), (False, True), (True, False)} <= seen      # every verdict met


def test_shipped_teapot_is_closed_and_an_open_copy_is_refused():
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    from mi_hypertex.geometry.boundary import Boundary, BoundaryError
    ply = os.path.join(os.path.dirname(__file__), "..", "scenes", "meshes", "teapot.ply")
    shape = mi.load_dict({"type": "ply", "filename": ply})
    Boundary(shape).check_closed()
    p = mi.traverse(shape)
    v = np.array(p["vertex_positions"]).reshape(-1, 3)
    f = np.array(p["faces"]).reshape(-1, 3)[1:]
    assert closed_orientable(v, f) == (False, True)
    open_shape = mi.Mesh("open", len(v), len(f))
    q = mi.traverse(open_shape)
    q["vertex_positions"] = mi.Float(v.ravel().astype(np.float32))
    q["faces"] = mi.UInt32(f.ravel().astype(np.uint32))
    q.update()
    with pytest.raises(BoundaryError, match="not watertight"):
        Boundary(open_shape).check_closed()
