"""Texel skins (projection 'skin', paper §2.2): the shell of a sphere against its closed
form and its chord lengths, continuity across texel boundaries, open meshes, the fold
and overlap checks, and the medium's parameters."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
import trimesh

from helpers import (block_means, fresh_rng, grid_plane, make_mesh, ortho_scene, pixel_impact, points,
                     render, torus)

from mi_hypertex.field.pseudo_implicit import W_MISS, Field
from mi_hypertex.geometry.boundary import Boundary
from mi_hypertex.geometry.skin import SkinFoldError


def skin_field(v, f, span, **kw):
    return Field(Boundary(make_mesh(v, f)), None, "skin", span=span, **kw)


R, S = 1.0, 0.3
SPHERE = trimesh.creation.icosphere(subdivisions=4, radius=R)


def sphere_tessellation():
    """ρ_min: the smallest distance of a face plane to the centre (every point of the
    mesh is at least that far), and θ: the largest angle between a vertex normal and
    the radial direction, which bound how far the mesh's skin is from the true shell."""
    v, f = SPHERE.vertices, SPHERE.faces
    rho = np.abs(np.einsum("ij,ij->i", SPHERE.face_normals, v[f[:, 0]])).min()
    from mi_hypertex.geometry.skin import vertex_normals
    n = vertex_normals(v, f)
    cos = np.einsum("ij,ij->i", n, v / np.linalg.norm(v, axis=1, keepdims=True))
    return rho, float(np.arccos(np.clip(cos.min(), -1, 1)))


def test_sphere_skin_is_the_shell():
    # α = 0: W = 1 − (|P| − r)/s on r ≤ |P| ≤ r + s, and no prism elsewhere.
    field = skin_field(SPHERE.vertices, SPHERE.faces, S, alpha=0.0)
    rng = np.random.default_rng(3)
    d = rng.normal(size=(40000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rad = rng.uniform(0.5, 1.6, len(d))
    w = np.array(field.w(points(d * rad[:, None])))
    rho, theta = sphere_tessellation()
    # P = A + h·N with ρ ≤ |A| ≤ r and N within θ of radial: |P| = |A| + h·(1 ± θ²)
    # up to O(θ²), so (|P| − r)/s and h/s differ by at most (r − ρ)/s + θ² + float noise.
    tol = (R - rho) * (R + S) / (rho * S) + theta ** 2 + 1e-4
    shell = (rad >= R) & (rad <= rho * (1 + S / R) - 1e-4)
    assert np.all(np.abs(w[shell] - (1 - (rad[shell] - R) / S)) <= tol), tol
    outside = (rad < rho - 1e-4) | (rad > (R + S) * (1 + theta ** 2) + 1e-4)
    assert np.all(w[outside] == W_MISS)
    assert np.all(np.isfinite(w))
    assert tol < 0.02   # the test is sharp: a fine mesh is close to the sphere


def test_sphere_skin_absorption_render():
    # Hard profile, albedo 0: T = exp(−density·(chord(r + s) − chord(r))) per ray.
    density, spp, res, hw = 2.0, 96, 16, 1.45
    medium = {"type": "hypertexture", "boundary": make_mesh(SPHERE.vertices, SPHERE.faces),
              "projection": "skin", "span": S, "profile": "hard", "density": density,
              "albedo": 0.0, "alpha": 0.0}
    img = render(ortho_scene(medium, res=res, spp=spp, half_width=hw)).mean(-1)
    b = pixel_impact(res, hw)
    rho, theta = sphere_tessellation()

    def transmittance(inner, outer):
        chord = lambda rr: 2 * np.sqrt(np.maximum(rr * rr - b * b, 0))  # noqa: E731
        return np.exp(-density * (chord(outer) - chord(inner))).mean(-1)

    # the mesh's shell lies between these two spherical shells
    t_a = transmittance(rho, R + S)
    t_b = transmittance(R, rho * (1 + S / R))
    lo, hi = block_means(np.minimum(t_a, t_b), 4), block_means(np.maximum(t_a, t_b), 4)
    m = block_means(img, 4)
    se = np.sqrt(np.maximum(0.5 * (lo + hi) * (1 - 0.5 * (lo + hi)), 1e-4) / (spp * 16))
    z = np.maximum(0, np.maximum(m - hi, lo - m)) / se
    assert np.max(z) < 4.5, z


def jittered_sphere(seed=1):
    rng = np.random.default_rng(seed)
    m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    v = m.vertices * (1 + 0.08 * rng.uniform(-1, 1, (len(m.vertices), 1)))
    return v, m.faces


def test_continuous_across_shared_edges_and_vertices():
    # Points on the ruled side faces of the prisms (edge lines) and on vertex lines,
    # nudged by ±ε in random directions: always inside some prism, W differs by O(ε).
    v, f = jittered_sphere()
    span = 0.25
    field = skin_field(v, f, span, alpha=0.0)
    skin = field.skin
    sv, sf, sn = skin.vertices, skin.faces, skin.normals
    rng = np.random.default_rng(0)
    edges = np.concatenate([sf[:, [0, 1]], sf[:, [1, 2]], sf[:, [2, 0]]])
    k = rng.integers(0, len(edges), 3000)
    t = rng.uniform(0, 1, (len(k), 1))
    h = rng.uniform(0.02, 0.98, (len(k), 1)) * span
    i, j = edges[k, 0], edges[k, 1]
    base = (1 - t) * sv[i] + t * sv[j]
    normal = (1 - t) * sn[i] + t * sn[j]
    on_edges = base + h * normal
    kv = rng.integers(0, len(sv), 1000)
    hv = rng.uniform(0.02, 0.98, (len(kv), 1)) * span
    on_verts = sv[kv] + hv * sn[kv]
    pts = np.concatenate([on_edges, on_verts])
    hs = np.concatenate([h, hv])[:, 0]
    eps = 1e-4
    dirs = rng.normal(size=pts.shape)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    w0 = np.array(field.w(points(pts)))
    w1 = np.array(field.w(points(pts + eps * dirs)))
    w2 = np.array(field.w(points(pts - eps * dirs)))
    assert np.all(w0 > -0.01) and np.all(w1 > -0.01) and np.all(w2 > -0.01)  # no crack
    assert np.max(np.abs(w0 - (1 - hs / span))) < 2e-3
    # |∇W| = 1/(span·|∂X/∂h| component) is at most a few /span on this mesh
    assert np.max(np.abs(w1 - w2)) < 40 * eps / span


def test_open_plane():
    # An open mesh: W = 1 − z/span above the square, W_MISS below it and beside it.
    v, f = grid_plane()
    span = 0.4
    field = skin_field(v, f, span, alpha=0.0)
    rng = np.random.default_rng(2)
    p = np.stack([rng.uniform(-1.5, 1.5, 20000), rng.uniform(-1.5, 1.5, 20000),
                  rng.uniform(-0.5, 0.6, 20000)], 1)
    w = np.array(field.w(points(p)))
    inside = (np.abs(p[:, 0]) < 0.999) & (np.abs(p[:, 1]) < 0.999)
    above = inside & (p[:, 2] >= 0) & (p[:, 2] <= span * 0.999)
    assert np.allclose(w[above], 1 - p[above, 2] / span, atol=2e-5)
    miss = ~inside | (p[:, 2] < -1e-4) | (p[:, 2] > span * 1.001)
    assert np.all(w[miss & ((np.abs(p[:, 0]) > 1.001) | (np.abs(p[:, 1]) > 1.001)
                            | (p[:, 2] < -1e-4) | (p[:, 2] > span * 1.001))] == W_MISS)
    # the exact spatial gradient through the local solve: ∇W = (0, 0, −1/span)
    q = points([[0.1, 0.2, 0.1], [-0.33, 0.71, 0.25]])
    _, g = field.grad(q)
    assert np.allclose(np.array(g).T, [[0, 0, -1 / span]] * 2, atol=1e-4)


def test_open_plane_slab_render():
    # Through the skin of a plane at normal incidence: T = exp(−density·span) exactly.
    v, f = grid_plane(n=4, size=2.0)
    density, span, spp, res = 1.5, 0.5, 128, 8
    medium = {"type": "hypertexture", "boundary": make_mesh(v, f), "projection": "skin",
              "span": span, "profile": "hard", "density": density, "albedo": 0.0,
              "alpha": 0.0}
    img = render(ortho_scene(medium, res=res, spp=spp, half_width=1.0)).mean(-1)
    e = np.exp(-density * span)
    z = (img.mean() - e) / np.sqrt(e * (1 - e) / (spp * res * res))
    assert abs(z) < 4.5, (img.mean(), e)


def test_fold_check_fires_on_too_large_span():
    # The inner equator of a torus is saddle-shaped: offset along the normals by more
    # than its distance to the axis (R − r = 0.7), the skin folds.
    t = torus()
    skin_field(t.vertices, t.faces, 0.2)                   # silent (h_top = 0.3 < 0.7)
    with pytest.raises(SkinFoldError, match="largest safe span is") as err:
        skin_field(t.vertices, t.faces, 0.6, alpha=0.5,   # (1 + α)·span = 0.9 > 0.7
                   perturbation=lambda p: mi.Float(0.0))
    safe = float(str(err.value).rsplit("is ", 1)[1].split()[0])
    assert 0.4 < safe < 0.7 / 1.5 * 1.01
    skin_field(t.vertices, t.faces, 0.97 * safe, alpha=0.5,
               perturbation=lambda p: mi.Float(0.0))      # the reported span is safe


def test_overlap_check_two_facing_planes():
    # Two parallel squares 0.5 apart, normals towards each other: no prism folds, but
    # the skins meet once span > 0.25.
    v, f = grid_plane(n=4)
    v2 = v.copy()
    v2[:, 2] = 0.5
    verts = np.concatenate([v, v2])
    faces = np.concatenate([f, f[:, ::-1] + len(v)])
    skin_field(verts, faces, 0.2)
    with pytest.raises(SkinFoldError, match="overlap"):
        skin_field(verts, faces, 0.3)


def test_medium_parameters_and_errors():
    v, f = grid_plane()
    base = {"type": "hypertexture", "boundary": make_mesh(v, f), "projection": "skin",
            "span": 0.4}
    medium = mi.load_dict(base)
    params = mi.traverse(medium)
    params["span"] = 0.2
    params.update()
    w = np.array(medium.field.w(points([[0.1, 0.1, 0.1]])))
    assert np.allclose(w, 1 - 0.1 / 0.2, atol=1e-5)
    lo, hi = medium.bbox_arrays
    # no perturbation: σ ≤ 1, the prisms (and the box) end at h = span; the box is the
    # prism grid's, grown by 1e-4 of its extent (2): every located point lies in it
    assert np.isclose(hi[2], 0.2, atol=2.1e-4) and np.isclose(lo[2], 0.0, atol=2.1e-4)

    for bad, match in [({"skeleton": "point 0 0 0"}, "not used by projection 'skin'"),
                       ({"span": -1.0}, "'span' must be a positive"),
                       ({"span": float("inf")}, "'span' must be a positive"),
                       ({"boundary": {"type": "sphere"}, "span": 1e-9}, "needs more than"),
                       ({"boundary": {"type": "sdfgrid", "grid": mi.TensorXf(
                           np.linspace(-1, 1, 64, dtype=np.float32).reshape(4, 4, 4, 1))}},
                        "needs a triangle mesh")]:
        with pytest.raises(Exception, match=match):
            mi.load_dict({**base, **bad})
    no_span = dict(base)
    del no_span["span"]
    with pytest.raises(Exception, match="needs 'span'"):
        mi.load_dict(no_span)
    with pytest.raises(Exception, match="only used by projection 'skin'"):
        mi.load_dict({"type": "hypertexture", "boundary": {"type": "sphere"},
                      "skeleton": "point 0 0 0", "span": 0.3})


def test_cost_independent_of_far_geometry():
    # A second sphere 100 radii away: the hashed grid neither grows its cells nor visits
    # more candidates around the first sphere, and W there is unchanged.
    v, f = SPHERE.vertices, SPHERE.faces
    far_v = np.concatenate([v, v + [100.0, 0.0, 0.0]])
    far_f = np.concatenate([f, f + len(v)])
    near, both = skin_field(v, f, S), skin_field(far_v, far_f, S)
    assert both.skin.grid.cell == pytest.approx(near.skin.grid.cell)
    rng = np.random.default_rng(5)
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = points(d * rng.uniform(R, R + S, (len(d), 1)))
    counts = []
    for field in (near, both):
        start, end = field.skin.grid.cell_range(p)
        counts.append(np.array(end - start).mean())
    assert counts[1] < 1.1 * counts[0], counts
    assert np.allclose(np.array(near.w(p)), np.array(both.w(p)), atol=1e-5)


def test_span_derivative_through_prbvolpath():
    # Linear profile over a plane: σt = density·(1 − z/span) on [0, span], so
    # T = exp(−density·span/2) and dT/dspan = −density/2·T, estimated by prbvolpath.
    v, f = grid_plane(n=4, size=2.0)
    density, span, spp, res = 2.0, 0.5, 256, 4
    medium = {"type": "hypertexture", "boundary": make_mesh(v, f), "projection": "skin",
              "span": span, "profile": "linear", "density": density, "albedo": 0.0,
              "alpha": 0.0}
    scene = ortho_scene(medium, res=res, spp=spp, half_width=1.0, integrator="prbvolpath")
    params = mi.traverse(scene)
    key = "container.interior_medium.span"
    params.keep([key])
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, spp=spp, seed=3)
    dr.backward(dr.mean(img[..., 0], axis=None))
    grad = float(dr.grad(params[key])[0])
    t = np.exp(-density * span / 2)
    assert np.isfinite(grad)
    assert abs(grad - (-density / 2 * t)) < 0.25 * density / 2 * t, (grad, -density / 2 * t)


def test_blend_of_two_identical_skins_is_one():
    # A skin is a field like any other: blending it with itself changes nothing (§2.3).
    from mi_hypertex.field.blend import BlendField
    v, f = grid_plane()
    one = skin_field(v, f, 0.4, alpha=0.0)
    blend = BlendField([one, skin_field(v, f, 0.4, alpha=0.0)], pw=0.5)
    rng = np.random.default_rng(4)
    p = points(np.stack([rng.uniform(-1.2, 1.2, 4000), rng.uniform(-1.2, 1.2, 4000),
                         rng.uniform(-0.2, 0.5, 4000)], 1))
    assert np.allclose(np.array(blend.w(p)), np.array(one.w(p)), atol=1e-5)


def test_new_span_does_not_recompile():
    # span is an opaque JIT variable and the rebuilt grid's parameters too: after one
    # change (which may compile the build kernels once), changes compile nothing.
    v, f = grid_plane(n=4)
    medium = {"type": "hypertexture", "boundary": make_mesh(v, f), "projection": "skin",
              "span": 0.3, "profile": "linear", "density": 2.0, "albedo": 0.5}
    scene = ortho_scene(medium, res=8, spp=4, half_width=1.0)
    params = mi.traverse(scene)
    key = "container.interior_medium.span"
    compiled = []
    # fresh values each run, so that Dr.Jit's on-disk kernel cache cannot hide a
    # recompilation caused by a value baked into a kernel
    fresh = fresh_rng().uniform(0.2, 0.45, 6)
    for span in (0.3, 0.35, *fresh):
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()
        params[key] = span
        params.update()              # rebuilds the prism grid
        img = render(scene)
        history = dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        compiled.append(sum(1 for k in history if k.get("type") == dr.KernelType.JIT
                            and not k.get("cache_hit", False)))
        assert np.all(np.isfinite(img))
    # A value baked into a kernel compiles on every change. A kernel that reads a
    # NumPy-backed array is compiled once more when that buffer's alignment differs
    # (`align 1` vs `align 64` in the IR: seen as [0, 1, 0, 1] on the base commit), a
    # second variant that is then cached: allow two such changes of six, not most.
    assert sum(1 for c in compiled[2:] if c) <= 2, compiled


def test_phi_at_boundary_is_constant_along_the_normal_lines():
    # Φ(R) depends on the line only: on a plane W = 1 − z/(σ(x, y)·span), so two points
    # of one normal line give the same σ, and σ ∈ [1, 1 + α].
    v, f = grid_plane()
    span, alpha = 0.3, 0.8
    field = skin_field(v, f, span, alpha=alpha, phi_at="boundary",
                       perturbation=lambda p: dr.sin(7.0 * p.x) * dr.cos(5.0 * p.y))
    rng = np.random.default_rng(6)
    xy = rng.uniform(-0.9, 0.9, (2000, 2))
    z1, z2 = rng.uniform(0.01, 0.3, (2, 2000))
    w1 = np.array(field.w(points(np.c_[xy, z1])))
    w2 = np.array(field.w(points(np.c_[xy, z2])))
    s1, s2 = z1 / ((1 - w1) * span), z2 / ((1 - w2) * span)
    assert np.allclose(s1, s2, rtol=1e-3)
    assert s1.min() > 1 - 1e-3 and s1.max() < 1 + alpha + 1e-3 and s1.max() > 1.5


def test_span_set_out_of_range_is_an_error():
    v, f = grid_plane()
    medium = mi.load_dict({"type": "hypertexture", "boundary": make_mesh(v, f),
                           "projection": "skin", "span": 0.3})
    params = mi.traverse(medium)
    params["span"] = -0.1
    with pytest.raises(ValueError, match="'span' must be a positive"):
        params.update()


def test_inconsistent_winding_is_reported():
    v, f = grid_plane(n=4)
    f = f.copy()
    f[5] = f[5, ::-1]                     # one face flipped: normals disagree around it
    with pytest.raises(SkinFoldError, match="wound inconsistently"):
        skin_field(v, f, 0.1)


CUBE = trimesh.creation.box(extents=(2.0, 2.0, 2.0))


@pytest.mark.parametrize("span", [13.1, 30.0, 100.0])
def test_large_span_cube_top_face_is_exact(span):
    # Issue 15: on the cube's top face every vertex normal has z = 1/√3, so a point d
    # above the face is at h = √3·d: W = 1 − √3·d/span exactly.  At span 30 the old
    # solve (regula falsi start of [0, h_top] on the cubic's local maximum near h = 0)
    # gave W = −347.8 at this point and wrong W at 21 % of points 0–0.5 above the face.
    field = skin_field(CUBE.vertices, CUBE.faces, span)
    rng = np.random.default_rng(15)
    xy = rng.uniform(-0.95, 0.95, (20000, 2))
    d = rng.uniform(0.0, 0.5, len(xy))
    pts = np.concatenate([[[-0.18342, 0.40577, 1.50227]],
                          np.column_stack([xy, 1.0 + d])])
    d = pts[:, 2] - 1.0
    w = np.array(field.w(points(pts)))
    assert np.max(np.abs(w - (1.0 - np.sqrt(3.0) * d / span))) < 1e-4


def prism_points(skin, rng, n):
    """Points X(u, v, h) = A(u, v) + h·N(u, v) of random prisms of ``skin`` (u, v a
    margin inside the triangle, h ∈ [0, h_top)), with their heights: the forward map,
    whose inverse the skin's solve must be."""
    a, e1, e2, na, d1, d2 = skin._face_np
    f = rng.integers(0, len(a), n)
    r1, r2 = rng.uniform(0.0, 1.0, (2, n))
    u, v = np.sqrt(r1) * (1 - r2) * 0.96 + 0.01, np.sqrt(r1) * r2 * 0.96 + 0.01
    h = rng.uniform(0.0, 0.999, n) * float(skin.h_top[0])
    x = (a[f] + u[:, None] * e1[f] + v[:, None] * e2[f]
         + h[:, None] * (na[f] + u[:, None] * d1[f] + v[:, None] * d2[f]))
    return x, h


@pytest.mark.parametrize("mesh,span", [("cube", 16.6), ("cube", 100.0),
                                       ("ico1", 10.0), ("torus", 0.35)])
def test_solve_inverts_the_prism_map(mesh, span):
    # Every point of a prism is found at its own height (the fold check passed, so the
    # prism holding it is unique): no miss, no wrong W, W within [−1, 1].  The old solve
    # missed 14 % and got 1 % wrong on the cube at span 100, 0.2 % wrong on ico1 at 10.
    v, f = {"cube": (CUBE.vertices, CUBE.faces),
            "ico1": (trimesh.creation.icosphere(1).vertices,
                     trimesh.creation.icosphere(1).faces),
            "torus": (torus().vertices, torus().faces)}[mesh]
    field = skin_field(v, f, span)
    x, h = prism_points(field.skin, np.random.default_rng(17), 20000)
    w = np.array(field.w(points(x)))
    assert np.max(np.abs(w - (1.0 - h / span))) < 1e-3
    box = np.random.default_rng(18).uniform(-1, 1, (20000, 3)) * (np.abs(x).max(axis=0))
    w = np.array(field.w(points(box)))
    assert np.all((w >= -1.0) & (w <= 1.0))


@pytest.mark.parametrize("shape", [
    {"type": "sphere"},
    {"type": "sphere", "center": [0.4, -0.3, 0.2], "radius": 0.8},
])
def test_skin_over_an_analytic_sphere_is_the_shell(shape):
    # Issue 17 §2: a sphere boundary is tessellated at load within SKIN_TESSELLATION·span
    # of the true sphere; W then matches the shell's closed form 1 − (|P − c| − r)/s
    # within what that error allows (as in test_sphere_skin_is_the_shell).
    from mi_hypertex.field.pseudo_implicit import SKIN_TESSELLATION
    field = Field(Boundary(mi.load_dict(shape)), None, "skin", span=S, alpha=0.0)
    skin = field.skin
    c = np.array(shape.get("center", [0.0, 0.0, 0.0]))
    r = shape.get("radius", 1.0)
    v, f = skin.vertices, skin.faces
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    rho = np.abs(np.einsum("ij,ij->i", fn, v[f[:, 0]] - c)).min()
    assert r - rho <= SKIN_TESSELLATION * S * (1 + 1e-6)          # the stated tolerance
    radial = (v - c) / np.linalg.norm(v - c, axis=1, keepdims=True)
    theta = float(np.arccos(np.clip(np.einsum("ij,ij->i", skin.normals, radial).min(), -1, 1)))
    rng = np.random.default_rng(23)
    d = rng.normal(size=(40000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rad = rng.uniform(0.5, 1.6, len(d)) * r
    w = np.array(field.w(points(c + d * rad[:, None])))
    tol = (r - rho) * (r + S) / (rho * S) + theta ** 2 + 1e-4
    shell = (rad >= r) & (rad <= rho * (1 + S / r) - 1e-4)
    assert shell.mean() > 0.1
    assert np.all(np.abs(w[shell] - (1 - (rad[shell] - r) / S)) <= tol), tol
    assert tol < 0.01
    outside = (rad < rho - 1e-4) | (rad > (r + S) * (1 + theta ** 2) + 1e-4)
    assert np.all(w[outside] == W_MISS)


@pytest.mark.parametrize("kind", ["cylinder", "disk", "rectangle"])
def test_skin_over_flat_and_ruled_analytic_shapes(kind):
    # Their tessellations: vertices on the true surface, the rim's sagitta within the
    # tolerance, normals as Mitsuba's (outward, +z): a point a height d above a disk or
    # rectangle (or outside the cylinder's side) has W = 1 − d/s.
    from mi_hypertex.geometry.tessellate import tessellate
    to_world = mi.ScalarTransform4f().translate([0.2, 0.1, -0.3]) @ \
        mi.ScalarTransform4f().scale([1.5, 1.5, 2.0])
    shape = mi.load_dict({"type": kind, "to_world": to_world})
    v, f, err = tessellate(shape, 1e-3 * S)
    assert err <= 1e-3 * S
    local = (v - [0.2, 0.1, -0.3]) / [1.5, 1.5, 2.0]
    if kind == "cylinder":
        assert np.allclose(np.hypot(local[:, 0], local[:, 1]), 1.0)
    else:
        assert np.allclose(local[:, 2], 0.0)
    field = Field(Boundary(shape), None, "skin", span=S, alpha=0.0)
    rng = np.random.default_rng(29)
    d = rng.uniform(0.0, 0.9 * S, 5000)
    if kind == "cylinder":
        phi, z = rng.uniform(0, 2 * np.pi, len(d)), rng.uniform(0.1, 0.9, len(d))
        p = np.stack([(1.5 + d) * np.cos(phi), (1.5 + d) * np.sin(phi), 2 * z], 1)
        tol = 1e-3 + (1.5 + S) * (1 - np.cos(np.pi / 16)) / S      # chord vs arc
    else:
        a = rng.uniform(-0.6, 0.6, (len(d), 2)) * 1.5
        p = np.concatenate([a, d[:, None]], 1)
        tol = 1e-4
    w = np.array(field.w(points(p + [0.2, 0.1, -0.3])))
    assert np.max(np.abs(w - (1 - d / S))) < tol


@pytest.mark.parametrize("mesh,span", [("torus", 0.35), ("ico1", 10.0), ("plane", 0.3),
                                       ("fine", 0.1)])
def test_grid_lists_every_prism_at_its_points(mesh, span):
    # The prism grid's cull (face normal and three side axes per height slab) is
    # conservative: every point of a prism, on its edges, corners, base and top included,
    # finds that prism among its cell's candidates.  This is what makes a cull exact.
    fine = trimesh.creation.torus(1.0, 0.35, major_sections=96, minor_sections=48)
    v, f = {"fine": (fine.vertices, fine.faces),"ico1": (trimesh.creation.icosphere(1).vertices,
                     trimesh.creation.icosphere(1).faces),
            "torus": (torus().vertices, torus().faces),
            "plane": grid_plane(6)}[mesh]
    skin = skin_field(v, f, span).skin
    a, e1, e2, na, d1, d2 = skin._face_np
    rng = fresh_rng()
    n = 30000
    face = rng.integers(0, len(a), n)
    r1, r2 = rng.uniform(0.0, 1.0, (2, n))
    u, w = np.sqrt(r1) * (1 - r2), np.sqrt(r1) * r2
    edge = rng.integers(0, 4, n)                  # a third on an edge, some on corners
    u, w = np.where(edge == 1, 0.0, u), np.where(edge == 2, 0.0, w)
    s = u + w
    u, w = np.where(edge == 3, u / np.maximum(s, 1e-12), u), np.where(edge == 3, w / np.maximum(s, 1e-12), w)
    h = rng.uniform(0.0, 1.0, n) * float(skin.h_top[0])
    h[: n // 10] = 0.0
    h[n // 10: n // 5] = float(skin.h_top[0])
    x = (a[face] + u[:, None] * e1[face] + w[:, None] * e2[face]
         + h[:, None] * (na[face] + u[:, None] * d1[face] + w[:, None] * d2[face]))
    start, end = (np.array(t) for t in skin.grid.cell_range(points(x)))
    entries = np.array(skin.grid.entries)
    listed = np.zeros(n, dtype=bool)
    for k in range(int((end - start).max())):
        at = np.minimum(start + k, len(entries) - 1)
        listed |= (start + k < end) & (entries[at] == face)
    assert listed.all(), f"{(~listed).sum()} of {n} points miss their prism in the grid"


def test_chunked_grid_build_is_the_same(monkeypatch):
    # The grid is expanded and culled a chunk of slabs at a time: any chunk size gives the
    # same, deterministic table (buckets sorted by depth rank, then face), so the same W.
    import mi_hypertex.geometry.skin_grid as skin_grid
    v, f = torus().vertices, torus().faces
    one = skin_field(v, f, 0.3).skin.grid
    monkeypatch.setattr(skin_grid, "CHUNK", 997)
    many = skin_field(v, f, 0.3).skin.grid
    assert one.cell == many.cell and one.max_count == many.max_count
    assert np.array_equal(np.array(one.bucket_start), np.array(many.bucket_start))
    assert np.array_equal(np.array(one.entries), np.array(many.entries))


def test_located_g_and_n_are_those_of_the_found_prism():
    # locate() without gradients takes G and N from the scan (no second read of the
    # face): they must be A(u, v) and N(u, v) of the face it names, at its (u, v), and
    # equal what the gradient path (which reads the face again) gives, value for value.
    field = skin_field(torus().vertices, torus().faces, 0.35)
    skin = field.skin
    x, _ = prism_points(skin, np.random.default_rng(23), 4000)
    box = np.random.default_rng(24).uniform(-1.5, 1.5, (4000, 3))   # misses too
    p = points(np.concatenate([x, box]))
    loc = skin.locate(p)
    found = np.array(loc.found)
    face, u, v = np.array(loc.face), np.array(loc.u), np.array(loc.v)
    a, e1, e2, na, d1, d2 = (t[face] for t in skin._face_np)
    g = a + u[:, None] * e1 + v[:, None] * e2
    n = na + u[:, None] * d1 + v[:, None] * d2
    vec = lambda t: np.stack([np.array(t.x), np.array(t.y), np.array(t.z)], -1)  # noqa: E731
    assert found[:4000].all() and not found[4000:].all()
    assert np.abs(vec(loc.g)[found] - g[found]).max() < 1e-5
    assert np.abs(vec(loc.n)[found] - n[found]).max() < 1e-5
    assert np.all(vec(loc.g)[~found] == 0) and np.all(vec(loc.n)[~found] == 0)
    q = mi.Point3f(p)
    dr.enable_grad(q)
    ad = skin.locate(q)
    assert np.array_equal(np.array(loc.h), np.array(dr.detach(ad.h)))
    for plain, with_grad in ((loc.u, ad.u), (loc.v, ad.v)):    # (unused where missed)
        assert np.array_equal(np.array(plain)[found], np.array(dr.detach(with_grad))[found])
    assert np.array_equal(vec(loc.g), vec(dr.detach(ad.g)))
    assert np.array_equal(vec(loc.n), vec(dr.detach(ad.n)))


def test_hinted_order_and_precomputed_record_give_the_same_w(monkeypatch):
    # The scan tries the candidate its octant's hint names first, the buckets are ranked
    # by octant votes, and the face record carries k1, k2 and their dot products with nₐ
    # (float64, rounded once): only the order of the visits and float rounding change,
    # so W at random points (in the prisms and anywhere in the box, misses included)
    # equals the old scan's (centre-depth order, hint-free, k's computed in float32).
    import mi_hypertex.geometry.skin as skin_mod
    import mi_hypertex.geometry.skin_grid as skin_grid
    v, f = torus().vertices, torus().faces
    new = skin_field(v, f, 0.35, alpha=0.5)
    hints = np.array(new.skin.grid.hints)
    assert (hints != 0).mean() > 0.2          # the hints do reorder the visits
    rng = fresh_rng()
    x, _ = prism_points(new.skin, rng, 20000)
    lo, hi = (np.asarray(t) for t in new.bbox())
    box = lo + (hi - lo) * rng.uniform(size=(20000, 3))
    p = points(np.concatenate([x, box]))
    w_new = np.array(new.w(p))
    monkeypatch.setattr(skin_grid, "VOTES", 0)
    monkeypatch.setattr(skin_grid, "INLINE", 0)     # (hints in their own array)
    monkeypatch.setattr(skin_mod, "PRECOMPUTED", False)
    old = skin_field(v, f, 0.35, alpha=0.5)
    old.skin.grid.hints = dr.zeros(mi.UInt32, dr.width(old.skin.grid.hints))
    w_old = np.array(old.w(p))
    hit = w_old != W_MISS
    assert hit[:20000].all() and np.array_equal(hit, w_new != W_MISS)
    assert np.abs(w_new[hit] - w_old[hit]).max() < 1e-5


@pytest.mark.parametrize("steps", [1, 2])
def test_walk_to_the_neighbour_gives_the_same_w(monkeypatch, steps):
    # After the hinted candidate the scan tries the face across the edge its point lies
    # beyond, then all of the bucket: only the order of the visits changes, so W (and
    # which points are found) equals the scan without the walk, at points in the prisms
    # and anywhere in the box; and the neighbour table names, for each face and vertex
    # j, a face holding the edge opposite j.
    import mi_hypertex.geometry.skin as skin_mod
    from mi_hypertex.geometry.skin import face_neighbours
    m = trimesh.creation.torus(1.0, 0.35, major_sections=48, minor_sections=24)
    field = skin_field(m.vertices, m.faces, 0.1, alpha=0.5)
    faces = field.skin.faces
    nb = face_neighbours(field.skin.vertices, faces)
    for j in range(3):
        edge = np.sort(faces[:, [(j + 1) % 3, (j + 2) % 3]], axis=1)
        other = np.sort(faces[nb[:, j]], axis=1)
        holds = [(other[:, a] == edge[:, 0]) & (other[:, b] == edge[:, 1])
                 for a, b in ((0, 1), (0, 2), (1, 2))]
        assert np.all(holds[0] | holds[1] | holds[2]) and np.all(nb[:, j] != np.arange(len(faces)))
    rng = fresh_rng()
    x, _ = prism_points(field.skin, rng, 20000)
    lo, hi = (np.asarray(t) for t in field.bbox())
    box = lo + (hi - lo) * rng.uniform(size=(20000, 3))
    p = points(np.concatenate([x, box]))
    monkeypatch.setattr(skin_mod, "WALK", steps)
    w_walk = np.array(field.w(p))
    monkeypatch.setattr(skin_mod, "WALK", 0)
    w_scan = np.array(field.w(p))
    hit = w_scan != W_MISS
    assert hit[:20000].all() and np.array_equal(hit, w_walk != W_MISS)
    assert np.abs(w_walk[hit] - w_scan[hit]).max() < 1e-5


def test_slot_records_z_ordered_slots_and_early_stop_give_the_same_w(monkeypatch):
    # The slot records (start, hints and the bucket's first INLINE faces in one record),
    # the cells' Z-order within a block and the scan's stop at STOP (not DEEP) change
    # where things lie in memory and when a lane stops, never which prism a point takes
    # beyond rounding: W and the found set equal the old layout's (separate arrays, x-
    # fastest cells, stop at DEEP) at points in the prisms and anywhere in the box.  The
    # record's face is the entry its hint names, and its starts are the old starts in
    # the new slot order.
    import mi_hypertex.geometry.skin as skin_mod
    import mi_hypertex.geometry.skin_grid as skin_grid
    m = trimesh.creation.torus(1.0, 0.35, major_sections=48, minor_sections=24)
    new = skin_field(m.vertices, m.faces, 0.1, alpha=0.5)
    grid = new.skin.grid
    assert grid.inline == skin_grid.INLINE > 0 and grid.zorder and skin_mod.STOP < skin_mod.DEEP
    rng = fresh_rng()
    x, _ = prism_points(new.skin, rng, 20000)
    lo, hi = (np.asarray(t) for t in new.bbox())
    box = lo + (hi - lo) * rng.uniform(size=(20000, 3))
    p = points(np.concatenate([x, box]))
    start, end, first, face = (np.array(t) for t in grid.cell_query(p))
    entries = np.array(grid.entries)
    held = (end > start) & (first < grid.inline)
    assert held.mean() > 0.5 and np.all(first[end > start] < (end - start)[end > start])
    assert np.array_equal(face[held], entries[(start + first)[held]])
    w_new = np.array(new.w(p))
    monkeypatch.setattr(skin_grid, "INLINE", 0)
    monkeypatch.setattr(skin_grid, "ZORDER_SLOTS", False)
    monkeypatch.setattr(skin_mod, "STOP", skin_mod.DEEP)
    old = skin_field(m.vertices, m.faces, 0.1, alpha=0.5)
    w_old = np.array(old.w(p))
    hit = w_old != W_MISS
    assert hit[:20000].all() and np.array_equal(hit, w_new != W_MISS)
    assert np.abs(w_new[hit] - w_old[hit]).max() < 1e-6
    # the same buckets, slot by slot (the slots renumbered within each block)
    ijk = np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1).reshape(-1, 3)
    place = skin_grid._in_block(ijk[:, 0], ijk[:, 1], ijk[:, 2], True)
    assert np.array_equal(np.sort(place), np.arange(512))
    s_new, s_old = np.array(grid.bucket_start), np.array(old.skin.grid.bucket_start)
    assert len(s_new) == len(s_old)
    n_new, n_old = np.diff(s_new).reshape(-1, 512), np.diff(s_old).reshape(-1, 512)
    old_place = skin_grid._in_block(ijk[:, 0], ijk[:, 1], ijk[:, 2], False)
    assert np.array_equal(n_new[:, place], n_old[:, old_place])


def test_benchmark_query_counter_counts_every_lane(monkeypatch):
    # skin.STATS["count"] (bench_skin's field evaluations a render) adds one per active
    # lane of each query, also where the query is made without a mask (a plain True),
    # and the visit counts are one per lane, at least 1 where the cell has candidates.
    import mi_hypertex.geometry.skin as skin_mod
    field = skin_field(torus().vertices, torus().faces, 0.35)
    lo, hi = (np.asarray(t) for t in field.bbox())
    p = points(lo + (hi - lo) * fresh_rng().uniform(size=(3000, 3)))
    monkeypatch.setattr(skin_mod, "STATS", {"count": dr.zeros(mi.UInt32, 1)})
    dr.eval(field.w(p))
    assert int(skin_mod.STATS["count"][0]) == 3000
    start, end = (np.array(t) for t in field.skin.grid.cell_range(p))
    dr.eval(field.skin.locate(p, mi.Bool(np.arange(3000) % 3 != 0)).found)
    assert int(skin_mod.STATS["count"][0]) == 3000 + 2000
    visits = np.array(skin_mod.STATS["visits"])
    assert len(visits) == 3000 and np.all(visits[(end > start) & (np.arange(3000) % 3 != 0)] >= 1)
