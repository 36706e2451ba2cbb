"""Issue 17 §4 (the disintegrating teapot's speed): the mesh distance bound of the
majorant grid (a lattice on H and a Euclidean distance transform) and the one-walk
tracking of plain renders (tracking.track_real / track_transmittance), against
oracles: Mitsuba's own ray casts, the exact distance to a sphere, the closed-form
optical depth of the linear ball, and the per-collision path of the integrator."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
import trimesh

from helpers import (assert_mean_agrees, axis_rays, block_z, check_z, fresh_rng, grid_of,
                     linear_ball_depth, make_mesh, ortho_scene, seeded_sampler,
                     sphere_medium, teapot)
from mi_hypertex.field.majorant import verify_majorant
from mi_hypertex.field.majorant._outside import MAX_CLUSTERS, VOXEL_SPACING, _lattice_distance
from mi_hypertex.geometry.boundary import Boundary, to_points
from mi_hypertex.tracking import track_real, track_transmittance


def test_lattice_distance_is_a_sound_lower_bound_within_its_stated_slack():
    ico = trimesh.creation.icosphere(subdivisions=4)          # 5120 faces: the lattice path
    assert len(ico.faces) > MAX_CLUSTERS
    boundary = Boundary(make_mesh(ico.vertices, ico.faces))
    rng = fresh_rng()
    u = rng.normal(size=(400, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    radius = np.concatenate([rng.uniform(0.1, 0.9, 200), rng.uniform(1.02, 1.8, 200)])
    p = u * radius[:, None]
    h = 0.06                                                # the queried boxes' half-diagonal
    bound = np.array(_lattice_distance(boundary, to_points(p), mi.Float(h)), np.float64)
    # sound: never above the distance along any ray Mitsuba casts (≥ the true distance)
    along = boundary.min_distance_along_rays(p, count=64)
    assert np.all(bound <= along + 1e-6), np.max(bound - along)
    # tight: the mesh lies between the inscribed radius r_in and 1, so the true distance
    # is at least |p| − 1 outside and r_in − |p| inside; the bound stays within its slack
    # (2√3 + 1)·s of the voxel size s (module docstring) of that
    r_in = float(np.min(np.abs(np.einsum("ij,ij->i", ico.face_normals,
                                         ico.vertices[ico.faces[:, 0]]))))
    below = np.where(radius > 1, radius - 1.0, r_in - radius)
    s = VOXEL_SPACING * h
    assert np.all(bound >= below - (2 * np.sqrt(3) + 1) * s - 1e-4), np.min(bound - below)
    assert np.mean(bound > 0) > 0.9                         # it proves something


def test_teapot_hard_shell_grid_stays_an_upper_bound_and_is_tighter():
    # the shipped scene's field (fBm Perlin at P, α 0.6, hard profile) on the 52 k-triangle
    # mesh: the lattice bound; dense sampling never exceeds the grid
    d = teapot(perturbation={"type": "noise", "basis": "perlin", "fractal": "fbm",
                             "octaves": 3, "frequency": 5.0, "amplitude": 1.6, "seed": 11},
               alpha=0.6, profile="hard", density=80.0)
    medium = mi.load_dict(d)
    grid = grid_of(medium, 20)
    check = verify_majorant(medium, grid, n=24, seed=int(fresh_rng().integers(1 << 30)))
    assert check.valid, check
    assert check.mean_sigma_t > 0
    # most of the box is empty shell: the grid proves it (the global majorant is 80
    # everywhere; the old cluster-box bound left 0.21 real at 64³ on this scene)
    values = np.array(grid.values.array)
    assert np.mean(values > 0) < 0.5


def test_prefetched_lattice_grid_is_the_one_built_in_place(monkeypatch):
    """``prefetch_lattice`` builds the lattice's distance grid in a worker thread; the
    next ``mesh_cell_outside`` with the same boxes takes it (it builds nothing itself) and
    gives the same (outside, D⁻) as a build in place on a fresh boundary."""
    from mi_hypertex.field.majorant import _outside
    ico = trimesh.creation.icosphere(subdivisions=4)          # the lattice path
    rng = fresh_rng()
    p = to_points(rng.uniform(-1.6, 1.6, size=(3000, 3)))
    half = mi.Float(np.full(3000, 0.05, dtype=np.float32))
    plain = Boundary(make_mesh(ico.vertices, ico.faces))
    out0, d0 = _outside.mesh_cell_outside(plain, p, half, 64)
    ahead = Boundary(make_mesh(ico.vertices, ico.faces))
    _outside.prefetch_lattice(ahead, p, half, 64)
    assert ahead in _outside._PENDING

    def no_build(*a, **k):
        raise AssertionError("built again in place")
    monkeypatch.setattr(_outside, "_build_distance_grid", no_build)
    out1, d1 = _outside.mesh_cell_outside(ahead, p, half, 64)
    assert ahead not in _outside._PENDING
    np.testing.assert_array_equal(np.array(d1), np.array(d0))
    np.testing.assert_array_equal(np.array(out1), np.array(out0))
    assert np.array(out0).any() and not np.array(out0).all()


def test_prefetched_grid_over_a_larger_box_serves_a_smaller_query(monkeypatch):
    """A prefetch whose boxes differ from the query's is cached like a grid built in
    place: a query inside its box takes it (no second build), with the same bounds as a
    build over that larger box."""
    from mi_hypertex.field.majorant import _outside
    ico = trimesh.creation.icosphere(subdivisions=4)          # the lattice path
    rng = fresh_rng()
    wide = rng.uniform(-1.6, 1.6, size=(3000, 3))
    inner = wide[np.all(np.abs(wide) < 1.0, axis=1)]
    half = lambda n: mi.Float(np.full(n, 0.05, dtype=np.float32))   # noqa: E731
    ahead = Boundary(make_mesh(ico.vertices, ico.faces))
    _outside.prefetch_lattice(ahead, to_points(wide), half(len(wide)), 64)
    plain = Boundary(make_mesh(ico.vertices, ico.faces))
    _outside.mesh_cell_outside(plain, to_points(wide), half(len(wide)), 64)
    out0, d0 = _outside.mesh_cell_outside(plain, to_points(inner), half(len(inner)), 64)

    def no_build(*a, **k):
        raise AssertionError("built again in place")
    monkeypatch.setattr(_outside, "_build_distance_grid", no_build)
    out1, d1 = _outside.mesh_cell_outside(ahead, to_points(inner), half(len(inner)), 64)
    assert ahead not in _outside._PENDING
    np.testing.assert_array_equal(np.array(d1), np.array(d0))
    np.testing.assert_array_equal(np.array(out1), np.array(out0))


def test_one_walk_tracking_matches_the_linear_ball_closed_form():
    # σt = density·(1 − r): T = exp(−τ(b)); a real collision happens with probability
    # 1 − T, and before the chord's middle with probability 1 − exp(−τ(b)/2); both with
    # the majorant grid (one DDA walk) and with the global majorant
    density, b, n = 3.0, 0.3, 1 << 16
    tau = float(linear_ball_depth(b, 1.0, density))
    medium = mi.load_dict(sphere_medium(profile="linear", density=density,
                                        majorant_resolution=8))
    medium.majorant_grid()
    for grid in (True, False):
        ray = axis_rays(n, b)
        tr = np.array(track_transmittance(medium, ray, mi.Float(dr.inf), seeded_sampler(n),
                                          True, grid)[0])
        assert_mean_agrees(tr, np.exp(-tau), rel=0.0)
        mei, weight, real = track_real(medium, ray, mi.Float(dr.inf), seeded_sampler(n), True, grid)
        real = np.array(real)
        assert_mean_agrees(real, 1.0 - np.exp(-tau), rel=0.0)
        first_half = real & (np.array(mei.t) < 3.0)
        assert_mean_agrees(first_half, 1.0 - np.exp(-tau / 2), rel=0.0)
        # the weight makes β·σs = albedo: 1/σt at the collision, where σt = density·(1 − r)
        p = np.stack([np.array(mei.p[k]) for k in range(3)], 1)[real]
        sigma_t = density * (1.0 - np.linalg.norm(p, axis=1))
        assert np.allclose(np.array(weight[0])[real] * sigma_t, 1.0, rtol=1e-3)


def test_plain_render_agrees_with_the_per_collision_path():
    # mi.render takes the one-walk tracking; RBIntegrator.render called directly keeps
    # one integrator event per tentative collision (as path replay does): same image
    medium = sphere_medium(profile="hard", density=6.0, alpha=0.6,
                           perturbation={"type": "noise", "frequency": 3.0},
                           albedo={"type": "rgb", "value": [0.8, 0.6, 0.4]})
    scene = ortho_scene(medium, res=16, spp=16, integrator="hypertexture_volpath",
                        max_depth=6)
    integrator = scene.integrator()
    base = mi.ad.integrators.common.RBIntegrator.render
    fast = np.stack([np.array(mi.render(scene, seed=i))[..., :3] for i in range(6)])
    slow = np.stack([np.array(base(integrator, scene, seed=(1 << 20) + i))[..., :3]
                     for i in range(6)])
    assert not integrator._plain
    check_z(block_z(fast, b=slow, block=4))
    # one_walk false (what the fitter sets): render draws the random numbers path replay
    # draws, image for image
    integrator.one_walk = False
    same = np.array(mi.render(scene, seed=5))[..., :3]
    assert np.allclose(same, np.array(base(integrator, scene, seed=5))[..., :3], atol=1e-6)
    assert not np.allclose(same, fast[0])


def _empty_bits(grid):
    words = np.array(grid.empty, dtype=np.uint32)
    return np.unpackbits(words.view(np.uint8), bitorder="little").astype(bool)


def _noisy_hard_ball(density=6.0, **kw):
    return sphere_medium(profile="hard", density=density, alpha=0.6,
                         perturbation={"type": "noise", "frequency": 3.0, "octaves": 3,
                                       "amplitude": 1.6}, **kw)


def test_sub_boxes_marked_empty_hold_no_density():
    # MajorantGrid.empty: the sub-boxes (k³ per cell) where the build proved W ≤ 0
    # (directly or through every child of the refinement); dense samples in them never
    # find σt > 0, on the teapot's hard shell and on a noisy hard ball
    rng = fresh_rng()
    for d, res in ((teapot(perturbation={"type": "noise", "basis": "perlin",
                                         "fractal": "fbm", "octaves": 3,
                                         "frequency": 5.0, "amplitude": 1.6, "seed": 11},
                           alpha=0.6, profile="hard", density=80.0), 16),
                   (_noisy_hard_ball(), 8)):
        medium = mi.load_dict(d)
        grid = grid_of(medium, res)
        k = grid.subdivision
        nx, ny, nz = grid.resolution
        values = np.array(grid.values.array)
        bits = _empty_bits(grid)[:values.size * k ** 3].reshape(-1, k ** 3)
        marked = bits & (values > 0)[:, None]              # inside cells with μ̄ > 0
        assert marked.sum() > 20
        cell, sub = np.nonzero(marked)
        pick = rng.choice(len(cell), size=min(len(cell), 4000), replace=False)
        cell, sub = cell[pick], sub[pick]
        ijk = np.stack([cell % nx, (cell // nx) % ny, cell // (nx * ny)], 1) * k \
            + np.stack([sub % k, (sub // k) % k, sub // (k * k)], 1)
        lo, hi = grid.bbox_arrays
        h = (hi - lo) / (np.array(grid.resolution) * k)
        p = lo + (np.repeat(ijk, 16, axis=0) + rng.uniform(0, 1, (16 * len(ijk), 3))) * h
        w = np.array(medium.field.eval(to_points(p)).w)
        assert np.all(w <= 0), np.max(w)


def test_tracking_past_empty_sub_boxes_keeps_the_estimates():
    # the walk passes collisions in proved-empty sub-boxes by with a new depth: the same
    # transmittance (ratio tracking) and real-collision probability (delta tracking)
    # as the walk that calls the field there, independent samples on either side
    medium = mi.load_dict(_noisy_hard_ball(density=1.0, majorant_resolution=8))
    grid = medium.majorant_grid()
    assert _empty_bits(grid).sum() > 0
    n = 1 << 16
    est = {}
    for skip in (True, False):
        grid.skip_empty = skip          # whatever the share rule chose for this ball
        for b in (0.2, 0.75):
            ray = axis_rays(n, b)
            tr = np.array(track_transmittance(medium, ray, mi.Float(dr.inf), seeded_sampler(n),
                                              True, True)[0])
            real = np.array(track_real(medium, ray, mi.Float(dr.inf), seeded_sampler(n), True,
                                       True)[2])
            est[skip, b] = (tr, real.astype(np.float64))
    for b in (0.2, 0.75):
        for j in range(2):
            assert_mean_agrees(est[True, b][j], b=est[False, b][j], rel=0.0)


def test_empty_sub_boxes_tested_where_their_share_pays():
    # the walk tests the proved-empty sub-boxes only where they hold a share of the
    # μ̄-weighted volume of at least EMPTY_MIN_SHARE (measured: the teapot's 0.17 pays,
    # the cotton torus's 0.047 does not); the share is Σ μ̄·marked / Σ μ̄ of the bits
    from mi_hypertex.field.majorant import _grid
    medium = mi.load_dict(_noisy_hard_ball(density=1.0, majorant_resolution=8))
    grid = medium.majorant_grid()
    k3 = grid.subdivision ** 3
    values = np.array(grid.values.array, np.float64)
    bits = _empty_bits(grid)[:values.size * k3].reshape(-1, k3)
    share = float(np.sum(values * bits.mean(axis=1)) / np.sum(values))
    assert 0 < share < 1
    assert grid.empty_share == pytest.approx(share, rel=1e-4)
    assert grid.skip_empty == (share >= _grid.EMPTY_MIN_SHARE)
    w = medium._majorant_w[1]
    for limit, expect in ((share * 0.5, True), (share * 2.0, False)):
        old = _grid.EMPTY_MIN_SHARE
        _grid.EMPTY_MIN_SHARE = limit
        try:
            assert w.majorant(1.0, "hard").skip_empty is expect
        finally:
            _grid.EMPTY_MIN_SHARE = old


def _closest_in_loop(prims, p):
    """prims.closest(p) inside a one-iteration symbolic loop (where it visits clusters)."""
    def body(i, g, gp):
        g, gp = prims.closest(p)
        return i + 1, g, gp
    _, g, gp = dr.while_loop((mi.UInt32(0), mi.Point3f(0.0), mi.Float(0.0)),
                             lambda i, g, gp: i < 1, body)
    return np.array(g), np.array(gp)


def test_clustered_closest_point_is_the_plain_fold_bit_for_bit():
    # Primitives.closest inside a symbolic loop skips clusters of primitives whose ball
    # is farther than a bound of GP: G and GP equal the plain fold's (top level) bit for
    # bit, on a skeleton of points, segments and triangles (8 clusters of 6), with
    # points near and far, packets mixed (shuffled) and coherent (sorted)
    from mi_hypertex.field import projection as proj
    from mi_hypertex.geometry.skeleton import parse_skeleton
    rng = fresh_rng()
    parts = [f"point {x:.4f} {y:.4f} {z:.4f}" for x, y, z in rng.uniform(-1, 1, (6, 3))]
    a = rng.uniform(-1, 1, (30, 3))
    b = a + rng.normal(scale=0.3, size=(30, 3))
    parts += [f"segment {' '.join(f'{v:.4f}' for v in (*p, *q))}" for p, q in zip(a, b)]
    t = rng.uniform(-1, 1, (12, 3, 3))
    parts += [f"triangle {' '.join(f'{v:.4f}' for v in tri.ravel())}" for tri in t]
    prims = proj.Primitives(parse_skeleton("; ".join(parts)))
    assert prims.clusters is not None and len(prims.clusters) == 8
    q = rng.uniform(-2.5, 2.5, (1 << 16, 3))
    q = np.concatenate([q, q[np.argsort(q[:, 0] + 0.01 * q[:, 1])]])
    p = to_points(q)
    g0, gp0 = prims.closest(p)
    g0, gp0 = np.array(g0), np.array(gp0)
    g1, gp1 = _closest_in_loop(prims, p)
    assert np.array_equal(g0, g1) and np.array_equal(gp0, gp1)
    # the clusters do decide: balls made too small skip clusters that hold the
    # closest point, and GP comes out wrong
    for c in prims.clusters:
        c.radius = dr.opaque(mi.Float, 0.0)
    _, gp2 = _closest_in_loop(prims, p)
    assert np.mean(gp2 > gp0 * (1 + 1e-4)) > 0.01
