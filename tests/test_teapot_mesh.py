"""The shipped closed Utah teapot (scenes/meshes/teapot.ply) and its skeleton
(scenes/meshes/teapot_skeleton.obj), written by ``scripts/make_teapot_mesh.py`` (an
offline builder, not part of the package).

Checks: a binary PLY of modest size; closed, edge- and vertex-manifold, consistently and
outward oriented, one body of genus 1 (the handle's loop; the spout is a closed branch);
the documented frame (Y up, base on y = 0, body axis = Y axis); Mitsuba loads it; every
skeleton vertex and points every 0.01 along its segments lie strictly inside,
farther than ``MARGIN`` from the surface.  Inside tests use two methods independent of
the builder's code: the mesh's exact winding number (written here, float64) and ray
parity through Mitsuba's own ray tracer (crossings counted along three directions).
"""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MESHES = os.path.join(ROOT, "scenes", "meshes")
PLY = os.path.join(MESHES, "teapot.ply")
OBJ = os.path.join(MESHES, "teapot_skeleton.obj")

MARGIN = 0.02       # minimum clearance of the skeleton from the surface (teapot height 1.575)
STEP = 0.01         # sampling step along skeleton segments


# --------------------------------------------------------------------------- helpers

def builder():
    """The offline builder scripts/make_teapot_mesh.py, imported as a module."""
    import importlib.util
    path = os.path.join(ROOT, "scripts", "make_teapot_mesh.py")
    spec = importlib.util.spec_from_file_location("make_teapot_mesh", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def winding_numbers(tris: np.ndarray, pts: np.ndarray, chunk: int = 1 << 19) -> np.ndarray:
    """Generalised winding number Σ Ω_t(p) / 4π of the triangles ``(T, 3, 3)`` at
    ``pts (P, 3)``, in float64, written here (not the builder's): 1 inside a closed
    outward mesh, 0 outside.  Ω_t by Van Oosterom & Strackee (1983):
    tan(Ω/2) = a·(b × c) / (|a||b||c| + (a·b)|c| + (a·c)|b| + (b·c)|a|)."""
    tris = np.asarray(tris, dtype=np.float64)
    pts = np.asarray(pts, dtype=np.float64)
    out = np.zeros(len(pts))
    step = max(1, chunk // max(1, len(tris)))
    for s in range(0, len(pts), step):
        rel = tris[None, :, :, :] - pts[s:s + step, None, None, :]      # (p, T, 3, 3)
        a, b, c = rel[..., 0, :], rel[..., 1, :], rel[..., 2, :]
        la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
        det = np.einsum("ptk,ptk->pt", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ptk,ptk->pt", a, b) * lc
               + np.einsum("ptk,ptk->pt", a, c) * lb + np.einsum("ptk,ptk->pt", b, c) * la)
        out[s:s + step] = np.arctan2(det, den).sum(axis=1) / (2.0 * np.pi)
    return out


def ray_parity_inside(pts: np.ndarray) -> np.ndarray:
    """Inside by ray parity in Mitsuba's ray tracer (Embree), independent of the winding
    numbers: crossings of the PLY counted along three fixed directions; inside where
    the count is odd along all three."""
    import mitsuba as mi

    import mi_hypertex  # noqa: F401  (selects a variant)
    scene = mi.load_dict({"type": "scene", "m": {"type": "ply", "filename": PLY}})
    pts = np.asarray(pts, dtype=np.float32)
    votes = []
    for d in ((0.2673, 0.8018, 0.5345), (-0.6, 0.1, 0.7937), (0.3, -0.9, 0.3162)):
        d = np.array(d, np.float32) / np.linalg.norm(d)
        o = mi.Point3f(*(np.ascontiguousarray(pts[:, k]) for k in range(3)))
        dirs = mi.Vector3f(*(np.full(len(pts), d[k], np.float32) for k in range(3)))
        count = np.zeros(len(pts), np.int64)
        active = np.ones(len(pts), bool)
        for _ in range(64):
            si = scene.ray_intersect(mi.Ray3f(o, dirs))
            hit = np.array(si.is_valid()) & active
            if not hit.any():
                break
            count += hit
            active = hit
            o = si.spawn_ray(dirs).o
        votes.append(count % 2 == 1)
    return np.logical_and.reduce(votes)


def surface_distances(mesh: trimesh.Trimesh, pts: np.ndarray, radius: float) -> np.ndarray:
    """Exact distance from each point to the surface, clipped to ``radius`` (only
    triangles that can be closer than ``radius`` are examined)."""
    from scipy.spatial import cKDTree      # a dependency of scikit-image

    tris = mesh.triangles
    cen = tris.mean(axis=1)
    rad = np.linalg.norm(tris - cen[:, None], axis=2).max(axis=1)
    cand = cKDTree(cen).query_ball_point(pts, r=radius + rad.max())
    pi = np.concatenate([np.full(len(c), i) for i, c in enumerate(cand)]).astype(int)
    ti = np.concatenate([np.asarray(c, dtype=int) for c in cand])
    out = np.full(len(pts), radius)
    if len(pi):
        q = trimesh.triangles.closest_point(tris[ti], pts[pi])
        np.minimum.at(out, pi, np.linalg.norm(q - pts[pi], axis=1))
    return out


def parse_obj_skeleton(path: str):
    """``v`` vertices, ``l`` polylines and ``p`` points of an OBJ file."""
    verts, lines, points = [], [], []
    with open(path, encoding="utf-8") as f:
        for raw in f:
            tok = raw.split("#", 1)[0].split()
            if not tok:
                continue
            if tok[0] == "v":
                verts.append([float(x) for x in tok[1:4]])
            elif tok[0] in ("l", "p"):
                idx = [int(t.split("/")[0]) for t in tok[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                (lines if tok[0] == "l" else points).append(idx)
    return np.array(verts), lines, points


def skeleton_samples(verts, lines, points, step: float = STEP) -> np.ndarray:
    pts = [verts]
    for line in lines:
        for i, j in zip(line[:-1], line[1:]):
            a, b = verts[i], verts[j]
            n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
            t = np.linspace(0.0, 1.0, n)[:, None]
            pts.append(a + t * (b - a))
    for p in points:
        pts.append(verts[p])
    return np.concatenate(pts)


# --------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def mesh() -> trimesh.Trimesh:
    assert os.path.isfile(PLY), f"missing {PLY}: run scripts/make_teapot_mesh.py"
    m = trimesh.load(PLY, force="mesh", process=False)   # the file's own connectivity
    assert isinstance(m, trimesh.Trimesh)
    return m


@pytest.fixture(scope="module")
def skeleton():
    assert os.path.isfile(OBJ), f"missing {OBJ}: run scripts/make_teapot_mesh.py"
    return parse_obj_skeleton(OBJ)


# --------------------------------------------------------------------------- the mesh

def test_ply_is_binary_and_modest(mesh):
    with open(PLY, "rb") as f:
        head = f.read(64)
    assert head.startswith(b"ply\nformat binary_little_endian 1.0"), head
    assert os.path.getsize(PLY) < 3 * 1024 * 1024
    assert 20_000 <= len(mesh.faces) <= 60_000, len(mesh.faces)


def test_closed_manifold_outward(mesh):
    assert mesh.is_watertight                  # every edge shared by exactly two faces
    assert mesh.is_winding_consistent          # neighbours traverse shared edges oppositely
    assert mesh.volume > 0.0                   # normals point outwards
    assert np.all(mesh.area_faces > 0.0)
    assert len(np.unique(mesh.faces, axis=0)) == len(mesh.faces)
    # vertex-manifold: the faces around each vertex form a single fan (one cycle)
    faces = mesh.faces
    n = len(mesh.vertices)
    assert np.array_equal(np.unique(faces), np.arange(n)), "unreferenced vertices"
    corner = faces.reshape(-1)
    nxt = faces[:, [1, 2, 0]].reshape(-1)   # per (vertex, face): the next and previous
    prv = faces[:, [2, 0, 1]].reshape(-1)   # vertices: the link edge nxt -> prv
    order = np.argsort(corner, kind="stable")
    bounds = np.searchsorted(corner[order], np.arange(n + 1))
    for v in range(n):
        sl = order[bounds[v]:bounds[v + 1]]
        succ = dict(zip(nxt[sl].tolist(), prv[sl].tolist()))
        assert len(succ) == len(sl), f"vertex {v}: repeated link vertex"
        start = next(iter(succ))
        k, cur = 1, succ[start]
        while cur != start:
            cur = succ[cur]
            k += 1
            assert k <= len(sl), f"vertex {v}: open fan"
        assert k == len(sl), f"vertex {v}: {len(sl)} faces in more than one fan"


def test_one_body_of_genus_one(mesh):
    assert len(mesh.split(only_watertight=False)) == 1
    # Euler characteristic V - E + F = 2 - 2 g: the handle makes one loop
    assert mesh.euler_number == 0, mesh.euler_number


def test_inside_outside_by_winding(mesh):
    pts = np.array([[0.0, 0.6, 0.0],      # body centre
                    [0.0, 3.0, 0.0],      # above the lid
                    [5.0, 0.5, 0.0],      # far away
                    [-1.15, 0.8, 0.0]])   # between handle and body (the handle's hole)
    w = winding_numbers(mesh.triangles, pts)
    assert np.allclose(w, [1.0, 0.0, 0.0, 0.0], atol=1e-6), w
    assert ray_parity_inside(pts).tolist() == [True, False, False, False]


def test_frame_y_up_base_on_zero(mesh):
    lo, hi = mesh.bounds
    assert abs(lo[1]) < 5e-3                          # base on y = 0
    assert 1.5 < hi[1] - lo[1] < 2.0                  # height ~1.575
    assert lo[0] < -1.4 and hi[0] > 1.6               # handle -X, spout +X
    assert abs(lo[2] + hi[2]) < 0.02 and hi[2] < 1.05  # symmetric about z = 0
    # the lid's knob is the top, on the Y axis
    top = mesh.vertices[np.argmax(mesh.vertices[:, 1])]
    assert np.hypot(top[0], top[2]) < 0.1, top


def test_mitsuba_loads(mesh):
    mi = pytest.importorskip("mitsuba")
    try:
        import mi_hypertex  # noqa: F401  (selects a variant)
    except Exception:
        pass
    if mi.variant() is None or mi.variant().startswith("scalar"):
        mi.set_variant("llvm_ad_rgb")
    shape = mi.load_dict({"type": "ply", "filename": PLY})
    assert shape.face_count() == len(mesh.faces)
    assert shape.vertex_count() == len(mesh.vertices)
    bb = shape.bbox()
    assert np.allclose(np.array([bb.min.x, bb.min.y, bb.min.z]).ravel(), mesh.bounds[0], atol=1e-4)
    assert np.allclose(np.array([bb.max.x, bb.max.y, bb.max.z]).ravel(), mesh.bounds[1], atol=1e-4)


# --------------------------------------------------------------------------- the skeleton

def test_skeleton_structure(skeleton):
    verts, lines, points = skeleton
    assert len(verts) >= 10 and len(lines) >= 3 and len(points) >= 1
    assert all(len(line) >= 2 for line in lines)
    # the first polyline is the body's vertical axis (the Y axis)
    axis = verts[lines[0]]
    assert np.allclose(axis[:, [0, 2]], 0.0, atol=1e-6) and np.ptp(axis[:, 1]) > 0.8


def test_skeleton_strictly_inside(mesh, skeleton):
    verts, lines, points = skeleton
    # every vertex inside (exact winding number of the closed mesh) ...
    w = winding_numbers(mesh.triangles, verts)
    assert np.all(w > 0.99), verts[w <= 0.99]
    # ... and every sample along the segments (spacing STEP < MARGIN) farther than MARGIN
    # from the surface, so that no segment can cross it between samples
    pts = skeleton_samples(verts, lines, points)
    d = surface_distances(mesh, pts, radius=2 * MARGIN)
    assert d.min() > MARGIN, (d.min(), pts[np.argmin(d)])
    inside = ray_parity_inside(pts)          # the second, independent inside test
    assert inside.all(), pts[~inside][:5]


def test_shipped_skeleton_is_the_builders():
    with open(OBJ, encoding="utf-8") as f:
        assert f.read() == builder().teapot_skeleton()
