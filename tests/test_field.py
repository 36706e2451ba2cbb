"""W against closed forms (paper §2.1, §2.2), its bounds, and its numerical safety."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import points
from mi_hypertex.field.pseudo_implicit import Field
from mi_hypertex.geometry.boundary import Boundary
from mi_hypertex.geometry.skeleton import parse_skeleton


def sphere_boundary(radius=1.0, center=(0, 0, 0)):
    return Boundary(mi.load_dict({"type": "sphere", "radius": radius, "center": list(center)}))


def constant_phi(value):
    return lambda p: dr.full(mi.Float, value, dr.width(p))


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(7)


def test_sphere_offset_point_skeleton_closed_form(rng):
    # H: sphere (centre o, radius ρ); S: a point c ≠ o.  GR solves |c + t·d − o| = ρ.
    o, rho, c = np.array([0.2, -0.1, 0.3]), 1.5, np.array([0.5, 0.2, 0.1])
    field = Field(sphere_boundary(rho, o), parse_skeleton(f"point {c[0]} {c[1]} {c[2]}"))
    P = rng.uniform(-2.5, 2.5, (4000, 3))
    w = np.array(field.w(points(P)))
    d = (P - c) / np.linalg.norm(P - c, axis=1, keepdims=True)
    oc = c - o
    bd = np.sum(d * oc, axis=1)
    gr = -bd + np.sqrt(bd ** 2 - oc @ oc + rho ** 2)
    expected = 1 - np.linalg.norm(P - c, axis=1) / gr
    assert np.max(np.abs(w - expected)) < 1e-4


def test_capsule_segment_skeleton(tmp_path, rng):
    trimesh = pytest.importorskip("trimesh")
    rho, half = 0.4, 0.6
    mesh = trimesh.creation.capsule(height=2 * half, radius=rho, count=[64, 64])
    path = tmp_path / "capsule.ply"
    mesh.export(path)
    boundary = Boundary(mi.load_dict({"type": "ply", "filename": str(path)}))
    boundary.check_closed()
    field = Field(boundary, parse_skeleton(f"segment 0 0 {-half} 0 0 {half}"))
    P = rng.uniform([-0.5, -0.5, -1.1], [0.5, 0.5, 1.1], (4000, 3))
    zc = np.clip(P[:, 2], -half, half)
    dist = np.linalg.norm(P - np.stack([0 * zc, 0 * zc, zc], 1), axis=1)
    expected = 1 - dist / rho
    w = np.array(field.w(points(P)))
    # The tessellated capsule is inscribed in the exact one: GR is short by at most
    # ρ(1 − cos(π/64)), so W differs by at most about (GP/ρ)·(1 − cos(π/64)) / cos(π/64).
    tol = 3 * (1 - np.cos(np.pi / 64)) * (1 + dist / rho)
    assert np.all(np.abs(w - expected) <= tol + 1e-4)


def test_w_is_one_on_skeleton_and_zero_on_boundary(rng):
    field = Field(sphere_boundary(1.2), parse_skeleton("segment -0.3 0 0 0.3 0 0; point 0 0.5 0"))
    on_s = np.array([[-0.3, 0, 0], [0.0, 0, 0], [0.3, 0, 0], [0, 0.5, 0]])
    assert np.allclose(np.array(field.w(points(on_s))), 1.0, atol=1e-6)
    d = rng.normal(size=(500, 3))
    on_h = 1.2 * d / np.linalg.norm(d, axis=1, keepdims=True)
    assert np.allclose(np.array(field.w(points(on_h))), 0.0, atol=2e-5)


@pytest.mark.parametrize("phi", [-1.0, -0.3, 0.4, 1.0])
def test_sigma_range_and_perturbed_sphere(phi, rng):
    # Constant Φ: σ = 1 − α/2·(Φ − 1) and the ball's radius becomes σ·ρ exactly.
    alpha = 0.7
    field = Field(sphere_boundary(1.0), parse_skeleton("point 0 0 0"),
                  perturbation=constant_phi(phi), alpha=alpha)
    P = rng.uniform(-2, 2, (2000, 3))
    s = field.eval(points(P))
    sigma = np.array(s.sigma)
    assert np.allclose(sigma, 1 - alpha / 2 * (phi - 1), atol=1e-6)
    assert np.all((sigma >= 1 - 1e-6) & (sigma <= 1 + alpha + 1e-6))
    assert np.allclose(np.array(s.w), 1 - np.linalg.norm(P, axis=1) / sigma, atol=1e-5)


@pytest.mark.parametrize("skel, tight", [("segment -0.4 0 0 0.4 0.1 0", False),
                                         ("point 0.2 -0.1 0.1", True)])
def test_bbox_contains_support(skel, tight, rng):
    alpha = 0.8
    field = Field(sphere_boundary(1.0), parse_skeleton(skel),
                  perturbation=constant_phi(-1.0), alpha=alpha)  # σ = σ_max everywhere
    lo, hi = field.bbox()
    P = rng.uniform(-2.5, 2.5, (200000, 3))
    w = np.array(field.w(points(P)))
    inside = P[w > 0]
    assert len(inside) > 1000
    assert np.all(inside >= lo - 1e-5) and np.all(inside <= hi + 1e-5)
    if tight:  # for a point skeleton the box is exact: the support reaches each face
        span = hi - lo
        assert np.all(inside.min(axis=0) < lo + 0.03 * span)
        assert np.all(inside.max(axis=0) > hi - 0.03 * span)


def box_with_two_segments(projection, smoothing=0.2):
    # Fig. 3: a box with two joined symmetric segments; the box is off-centre in x so the
    # rays from the two mirrored projections reach H at different distances.
    cube = mi.load_dict({"type": "cube", "to_world": mi.ScalarTransform4f()
                         .translate([0.3, 0, 0]).scale([1.2, 2.0, 0.8])})
    skel = parse_skeleton("segment -0.6 -0.3 0 0 0.3 0; segment 0 0.3 0 0.6 -0.3 0")
    return Field(Boundary(cube), skel, projection=projection, smoothing=smoothing)


def test_closest_jumps_across_equidistant_plane_smooth_does_not():
    eps = 1e-4
    y = np.linspace(-0.85, -0.1, 16)
    left = np.stack([np.full_like(y, -eps), y, np.full_like(y, 0.2)], 1)
    right = left * [-1, 1, 1]
    jump = {}
    for projection in ("closest", "smooth"):
        f = box_with_two_segments(projection)
        jump[projection] = np.abs(np.array(f.w(points(left))) - np.array(f.w(points(right))))
    assert jump["closest"].max() > 0.05        # the visible seam of Fig. 3 (middle)
    assert jump["smooth"].max() < 1e-3         # gone with the smoothed projection (right)


def test_smooth_tends_to_closest_as_radius_shrinks(rng):
    P = rng.uniform([-0.9, -2, -0.8], [1.5, 2, 0.8], (3000, 3))
    wc = np.array(box_with_two_segments("closest").w(points(P)))
    ws = np.array(box_with_two_segments("smooth", smoothing=1e-4).w(points(P)))
    assert np.mean(np.abs(wc - ws) < 1e-3) > 0.99


def test_no_nan_and_finite_gradients_at_critical_points():
    alpha = dr.opaque(mi.Float, 0.5)
    field = Field(sphere_boundary(1.0), parse_skeleton("point 0 0 0; segment 0.2 0 0 0.5 0 0"),
                  projection="smooth", smoothing=0.3,
                  perturbation=lambda p: dr.sin(5 * p.x) * 0.9, alpha=0.5)
    dr.enable_grad(field.params["alpha"])
    P = np.array([[0, 0, 0], [0.2, 0, 0], [0.35, 0, 0], [1, 0, 0], [0, 1, 0],
                  [1e-20, 0, 0], [5, 5, 5], [1e6, 0, 0], [0, 0, -1]])
    p = points(P)
    dr.enable_grad(p)
    w = field.w(p)
    dr.backward(dr.sum(w))
    assert np.all(np.isfinite(np.array(w)))
    assert np.all(np.isfinite(np.array(dr.grad(field.params["alpha"]))))
    assert np.all(np.isfinite(np.array(dr.grad(p))))
    del alpha


def test_miss_is_outside():
    # A skeleton point outside H would make the ray miss: W is -1 (outside), not NaN.
    from mi_hypertex.field.pseudo_implicit import W_MISS
    field = Field(sphere_boundary(1.0), parse_skeleton("point 3 0 0"))
    w = np.array(field.w(points([[5, 0, 0], [4, 0, 0]])))
    assert np.all(w == W_MISS)


@pytest.mark.parametrize("projection", ["closest", "smooth"])
def test_symbolic_loop_and_unrolled_projection_agree(projection, monkeypatch, rng):
    import mi_hypertex.field.projection as proj
    skel = ("point 0.1 0.2 0; point -0.2 0 0.1; segment -0.3 0 0 0.3 0.1 0; "
            "segment 0 -0.4 0 0 0.4 0.2; triangle 0 0 0 0.3 0 0 0 0.3 0; "
            "triangle -0.2 -0.2 0 -0.1 -0.3 0.1 -0.3 -0.1 0.2")
    P = rng.uniform(-1.4, 1.4, (3000, 3))
    unrolled = Field(sphere_boundary(1.0), parse_skeleton(skel), projection, 0.2).w(points(P))
    monkeypatch.setattr(proj, "UNROLL", 0)
    looped = Field(sphere_boundary(1.0), parse_skeleton(skel), projection, 0.2).w(points(P))
    assert np.allclose(np.array(unrolled), np.array(looped), atol=1e-5)


def test_spatial_gradient_sphere_closed_form(rng):
    # point skeleton at the centre of a sphere of radius ρ: W = 1 − r/ρ, ∇W = −P/(r·ρ)
    rho = 1.3
    field = Field(sphere_boundary(rho), parse_skeleton("point 0 0 0"))
    P = rng.uniform(-1.5, 1.5, (2000, 3))
    _, g = field.grad(points(P))
    expected = -P / np.linalg.norm(P, axis=1, keepdims=True) / rho
    assert np.max(np.abs(np.array(g).T - expected)) < 1e-5


@pytest.mark.parametrize("unroll", [48, 0])
def test_spatial_gradient_against_finite_differences(unroll, monkeypatch, rng):
    # capsule-like box with two segments and a noise Φ(P): AD ∇W (tangent-plane GR)
    # against central differences of W, away from the creases of the closest projection
    import mi_hypertex.field.projection as proj
    from mi_hypertex.noise import SolidNoise
    monkeypatch.setattr(proj, "UNROLL", unroll)
    cube = mi.load_dict({"type": "cube", "to_world": mi.ScalarTransform4f().scale([1.0, 0.7, 0.6])})
    noise = SolidNoise(frequency=1.5, octaves=2)
    field = Field(Boundary(cube), parse_skeleton("segment -0.5 0 0 0.5 0.1 0; point 0 -0.3 0.1"),
                  "smooth", 0.3, perturbation=noise.eval, alpha=0.5)
    P = rng.uniform([-0.9, -0.6, -0.5], [0.9, 0.6, 0.5], (1500, 3))
    w, g = field.grad(points(P))
    g = np.array(g).T
    h = 1e-3
    fd = np.stack([(np.array(field.w(points(P + h * e))) - np.array(field.w(points(P - h * e))))
                   / (2 * h) for e in np.eye(3)], 1)
    rel = np.linalg.norm(g - fd, axis=1) / np.maximum(np.linalg.norm(fd, axis=1), 1e-2)
    assert np.all(np.isfinite(g))
    assert np.median(rel) < 2e-3 and np.quantile(rel, 0.9) < 0.05


def test_sphere_boundary_exit_in_closed_form_matches_the_ray_cast():
    # A sphere boundary is intersected in closed form (issue 17 §0: a ray cast through
    # the private scene per sample); it must agree with Mitsuba's own intersection,
    # misses included, for origins inside and outside, moved and scaled spheres.
    from mi_hypertex.geometry.boundary import Boundary, to_points
    rng = np.random.default_rng(21)
    for shape in ({"type": "sphere"},
                  {"type": "sphere", "center": [0.3, -0.2, 0.5], "radius": 1.7},
                  {"type": "sphere", "to_world": mi.ScalarTransform4f().translate([1, 2, 3])
                   @ mi.ScalarTransform4f().rotate([0, 1, 0], 40).scale(0.6)}):
        b = Boundary(mi.load_dict(shape))
        assert b.sphere is not None
        c, r = 0.5 * (b.bbox_min + b.bbox_max), 0.5 * (b.bbox_max - b.bbox_min)[0]
        o = c + rng.uniform(-1.4, 1.4, (20000, 3)) * r
        d = rng.normal(size=o.shape)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        origin, direction = to_points(o), mi.Vector3f(to_points(d))
        closed = np.array(b.exit_distance(origin, direction))
        sphere, b.sphere = b.sphere, None                    # Mitsuba's ray cast
        cast = np.array(b.exit_distance(origin, direction))
        b.sphere = sphere
        assert np.array_equal(np.isfinite(closed), np.isfinite(cast))
        hit = np.isfinite(cast)
        assert 0.3 < hit.mean() < 1.0
        assert np.max(np.abs(closed[hit] - cast[hit])) < 1e-4 * r
