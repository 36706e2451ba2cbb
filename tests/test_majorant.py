"""Majorant grids (issue 6 §3): proved per-cell upper bounds of σt, their traversal with
drjit.dda, and delta tracking through them."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import (blend, fur_ball, grid_of, linear_ball_depth, points, sphere_medium, teapot,
                     turbulent)
from mi_hypertex.field.majorant import MajorantGrid, build_majorant_grid, verify_majorant
from reference_tracking import ratio_transmittance, track_transmittance


CASES = {
    "fur_ball": (fur_ball(), 12),
    "teapot_mesh_segments": (teapot(), 10),
    "teapot_phi_at_boundary_hard": (teapot(phi_at="boundary", profile="hard"), 8),
    "teapot_flipped_normals_hard": (teapot(boundary={**teapot()["boundary"], "flip_normals": True},
                                           profile="hard", alpha=0.6), 16),
    "cube_two_points_hard": (sphere_medium(boundary={"type": "cube"},
                                           skeleton="point -0.5 0 0; point 0.5 0.2 0",
                                           perturbation={"type": "noise", "frequency": 2.0},
                                           profile="hard", alpha=0.7, density=5.0), 16),
    "smooth_two_segments": (sphere_medium(skeleton="segment -0.4 0 0 0 0 0; segment 0 0 0 0 0.4 0",
                                          projection="smooth", smoothing=0.3,
                                          perturbation={"type": "noise", "frequency": 3.0},
                                          alpha=0.6, density=5.0), 10),
    "phi_at_boundary_off_centre": (sphere_medium(skeleton="point 0.3 0.1 0", phi_at="boundary",
                                                 perturbation={"type": "noise", "basis": "worley",
                                                               "frequency": 6.0},
                                                 alpha=0.8, density=4.0), 12),
    "power_profile_turbulent": (turbulent(profile="power", exponent=0.5), 12),
    "unperturbed_points": (sphere_medium(skeleton="point -0.3 0 0; point 0.3 0 0",
                                         density=3.0), 8),
    "blend": (blend(), 10),
}


@pytest.mark.parametrize("name", list(CASES))
def test_dense_sampling_never_exceeds_the_grid(name):
    d, res = CASES[name]
    medium = mi.load_dict(d)
    grid = grid_of(medium, res)
    check = verify_majorant(medium, grid, n=48, seed=1)
    assert check.valid, (name, check)
    assert check.max_ratio <= 1.0
    assert check.mean_sigma_t > 0                        # the medium is not empty
    # never looser than the global majorant (up to the rounding margin)
    assert grid.max_value() <= float(medium.density[0]) * (1 + 1e-3)
    assert check.tightness >= check.mean_sigma_t / float(medium.density[0]) * (1 - 1e-3)


def test_fur_ball_grid_is_much_tighter_than_the_global_majorant():
    medium = mi.load_dict(fur_ball())
    check = verify_majorant(medium, grid_of(medium, 32), n=4)
    assert check.valid
    global_fraction = check.mean_sigma_t / 30.0
    assert check.tightness > 4 * global_fraction, (check.tightness, global_fraction)


def test_teapot_grid_sees_the_empty_space_around_the_mesh():
    # hard profile (teapot_disintegration.xml): only the outside bound (distance to the
    # mesh) can clear cells, since every W⁺ > 0 gives the full density
    medium = mi.load_dict(teapot(profile="hard", alpha=0.6, density=80.0))
    check = verify_majorant(medium, grid_of(medium, 24), n=8)
    assert check.valid
    global_fraction = check.mean_sigma_t / 80.0
    assert check.tightness > 1.5 * global_fraction, (check.tightness, global_fraction)


def test_refinement_clears_cells_and_stays_above_sigma_t():
    """The branch and bound of the cells left positive with no witness (``_refine``):
    never above the unrefined W⁺, more cells proved empty on the hard teapot, and dense
    samples still never above the grid."""
    from mi_hypertex.field.majorant._grid import build_w_upper
    medium = mi.load_dict(teapot(profile="hard", alpha=0.6, density=80.0))
    plain = np.array(build_w_upper(medium.field, 24, medium._noise_of, refine=0).w)
    fine = build_w_upper(medium.field, 24, medium._noise_of)
    w = np.array(fine.w)
    assert np.all(w <= plain + 1e-6)
    assert (w > 0).sum() < 0.97 * (plain > 0).sum(), ((w > 0).sum(), (plain > 0).sum())
    check = verify_majorant(medium, fine.majorant(medium.density, "hard"), n=48, seed=3)
    assert check.valid, check


@pytest.mark.parametrize("name", ["teapot_phi_at_boundary_hard", "cube_two_points_hard",
                                  "smooth_two_segments"])
def test_cell_screen_keeps_the_sub_box_grid_where_it_cuts_and_stays_a_bound(name):
    """``build_w_upper(screen=True)`` bounds each whole cell first and cuts into sub-boxes
    only the cells left positive: there W⁺ and the sub-boxes' empty bits are those of the
    unscreened build exactly, elsewhere W⁺ ≤ 0 with every sub-box marked empty (W⁺ of a
    cell bounds its sub-boxes); the grid stays above dense samples of σt."""
    from mi_hypertex.field.majorant._grid import _pack_bits, build_w_upper
    d, res = CASES[name]
    medium = mi.load_dict(d)
    plain = build_w_upper(medium.field, res, medium._noise_of, refine=0, screen=False)
    cut = build_w_upper(medium.field, res, medium._noise_of, refine=0)
    wp, wc = np.array(plain.w), np.array(cut.w)
    kept = wc > 0
    assert 0 < kept.sum() < len(wc)                 # the screen decides some cells
    np.testing.assert_array_equal(wc[kept], wp[kept])
    assert np.all(wc[~kept] <= 0)
    k3 = cut.subdivision ** 3
    bits = np.unpackbits(np.array(cut.empty).view(np.uint8), bitorder="little")
    bits = bits[:len(wc) * k3].reshape(-1, k3).astype(bool)
    plain_bits = np.unpackbits(np.array(plain.empty).view(np.uint8), bitorder="little")
    plain_bits = plain_bits[:len(wc) * k3].reshape(-1, k3).astype(bool)
    np.testing.assert_array_equal(bits[kept], plain_bits[kept])
    assert bits[~kept].all()
    assert np.array_equal(np.array(_pack_bits(bits.ravel())), np.array(cut.empty))
    check = verify_majorant(medium, cut.majorant(medium.density, medium.profile,
                                                 medium.exponent), n=48, seed=2)
    assert check.valid, check


def test_lowered_grid_is_detected():
    medium = mi.load_dict(fur_ball())
    grid = grid_of(medium, 12)
    lo, hi = grid.bbox_arrays
    low = MajorantGrid(mi.TensorXf(grid.values.array * 0.5, grid.values.shape), lo, hi)
    check = verify_majorant(medium, low, n=16)
    assert not check.valid and check.max_ratio > 1.5
    assert check.violating_cells and all(0 <= c < 12 for c in check.violating_cells[0])
    # one cell zeroed is found too
    values = np.array(grid.values.array)
    core = int(np.argmax(values))
    values[core] = 0.0
    holed = MajorantGrid(mi.TensorXf(mi.Float(values), grid.values.shape), lo, hi)
    check = verify_majorant(medium, holed, n=16)
    assert check.max_ratio == np.inf
    nx, ny, _ = grid.resolution
    assert (core % nx, (core // nx) % ny, core // (nx * ny)) in check.violating_cells


# -- traversal ------------------------------------------------------------------------------
def reference_walk(grid, o, d, mint, maxt, tau):
    """Closed form per ray: the ray's crossings of every cell plane, μ̄ constant between
    consecutive ones, the depth summed exactly and inverted in the cell that passes τ."""
    values = np.array(grid.values.array, dtype=np.float64).reshape(grid.values.shape)
    lo, hi = grid.bbox_arrays
    res = np.array(grid.resolution)
    cell = (hi - lo) / res
    out = []
    for oi, di, a, b, ti in zip(o, d, mint, maxt, tau):
        ts = [a]
        for k in range(3):
            if abs(di[k]) > 0:
                planes = lo[k] + cell[k] * np.arange(res[k] + 1)
                ts += list((planes - oi[k]) / di[k])
        big = b if np.isfinite(b) else 1e6
        ts = np.unique(np.clip(np.array(ts), a, big))
        depth, t_hit = 0.0, None
        speed = np.linalg.norm(di)
        for t0, t1 in zip(ts[:-1], ts[1:]):
            p = oi + 0.5 * (t0 + t1) * di
            if np.all(p >= lo) and np.all(p <= hi):
                idx = np.clip(np.floor((p - lo) / cell).astype(int), 0, res - 1)
                mu = values[idx[2], idx[1], idx[0]]
            else:
                mu = 0.0
            seg = mu * (t1 - t0) * speed
            if t_hit is None and mu > 0 and depth + seg >= ti:
                t_hit = t0 + (ti - depth) / (mu * speed)
            depth += seg
        out.append((depth, t_hit))
    return out


def random_rays(rng, n, lo, hi):
    centre, size = 0.5 * (lo + hi), hi - lo
    o = centre + rng.uniform(-1.2, 1.2, size=(n, 3)) * size           # inside and outside
    d = centre + rng.uniform(-0.4, 0.4, size=(n, 3)) * size - o         # mostly at the box
    d[-n // 6:] = rng.normal(size=(n // 6, 3))                          # any direction
    d *= rng.uniform(0.3, 3.0, size=(n, 1)) / np.linalg.norm(d, axis=1, keepdims=True)
    # a sixth grazes: axis-parallel along a cell face or the box's own face
    g = slice(0, n // 6)
    d[g] = 0.0
    d[g, 0] = rng.choice([-1.0, 1.0], size=n // 6)
    # on an inner cell face (j/8 with 8 cells), or just inside the box's own faces
    # (exactly on them is measure zero, and the DDA and a point lookup may disagree)
    face = rng.choice([1e-4, 1, 2, 3, 4, 5, 6, 7, 8 - 1e-4], size=n // 6)
    o[g, 1] = lo[1] + (hi[1] - lo[1]) * face / 8
    o[g, 0] = lo[0] - 0.5
    mint = rng.uniform(-1.0, 1.0, n)
    maxt = mint + rng.exponential(4.0, n)
    maxt[n // 6: n // 3] = np.inf                                      # unbounded rays
    tau = rng.exponential(1.0, n) * rng.choice([0.3, 3.0, 20.0], size=n)
    return o, d, mint, maxt, tau


def test_sample_distance_matches_the_closed_form():
    medium = mi.load_dict(fur_ball())
    grid = grid_of(medium, 8)
    lo, hi = grid.bbox_arrays
    rng = np.random.default_rng(7)
    o, d, mint, maxt, tau = random_rays(rng, 300, lo, hi)
    args = (points(o), mi.Vector3f(points(d)), mi.Float(mint.astype(np.float32)),
            mi.Float(maxt.astype(np.float32)))
    t, mu, hit = grid.sample_distance(*args, mi.Float(tau.astype(np.float32)))
    depth = np.array(grid.optical_depth(*args))
    t, mu, hit = np.array(t), np.array(mu), np.array(hit)
    ref = reference_walk(grid, o, d, mint, maxt, tau)
    ref_depth = np.array([r[0] for r in ref])
    np.testing.assert_allclose(depth, ref_depth, rtol=2e-4, atol=2e-4)
    ref_hit = np.array([r[1] is not None for r in ref])
    close = np.abs(ref_depth - tau) < 1e-3 * (1 + tau)         # ties decided by rounding
    assert np.all((hit == ref_hit) | close)
    assert ref_hit.sum() > 50 and (~ref_hit).sum() > 50
    both = hit & ref_hit
    t_ref = np.array([r[1] if r[1] is not None else np.nan for r in ref])
    np.testing.assert_allclose(t[both], t_ref[both], rtol=1e-4, atol=1e-4)
    p = o[both] + t[both, None] * d[both]
    np.testing.assert_allclose(mu[both], np.array(grid.lookup(points(p))), rtol=1e-6)
    assert np.all(t[~hit] == maxt[~hit].astype(np.float32))
    assert np.all(mu[~hit] == 0)
    # rays that miss the box entirely
    miss = np.array(grid.optical_depth(points(lo - 1.0), mi.Vector3f(-1, 0, 0), mi.Float(0),
                                       mi.Float(np.inf)))
    assert miss[0] == 0


def test_track_walk_that_keeps_its_cell_matches_chained_closed_forms():
    """MajorantGrid.track keeps the cell of each collision in its loop state (no DDA
    restart): its first four collisions per ray equal the closed-form walk restarted
    at each collision (``reference_walk`` chained), depths τ_k = τ·(1 + 0.37k)."""
    medium = mi.load_dict(fur_ball())
    grid = grid_of(medium, 8)
    lo, hi = grid.bbox_arrays
    rng = np.random.default_rng(11)
    o, d, mint, maxt, tau = random_rays(rng, 300, lo, hi)
    tau = tau * 0.3
    kmax = 4

    def collide(state, t, mu, hit):
        k, tau0, ts = state
        for j in range(kmax):
            ts[j] = dr.select(hit & (k == j), t, ts[j])
        k = dr.select(hit, k + 1, k)
        return (k, tau0, ts), tau0 * (1.0 + 0.37 * mi.Float(k)), k >= kmax

    tau0 = mi.Float(tau.astype(np.float32))
    state = (mi.UInt32(0), tau0, [mi.Float(np.nan) for _ in range(kmax)])
    (k, _, ts), t_stop, stopped = grid.track(
        points(o), mi.Vector3f(points(d)), mi.Float(mint.astype(np.float32)),
        mi.Float(maxt.astype(np.float32)), tau0, collide, state)
    k, ts, stopped = np.array(k), np.array([np.array(x) for x in ts]).T, np.array(stopped)
    ref_t = np.full((len(o), kmax), np.nan)
    for i in range(len(o)):
        start = mint[i]
        for j in range(kmax):
            (_, t_hit), = reference_walk(grid, o[i:i + 1], d[i:i + 1], np.array([start]),
                                         maxt[i:i + 1], np.array([tau[i] * (1 + 0.37 * j)]))
            if t_hit is None:
                break
            ref_t[i, j] = start = t_hit
    ref_k = np.sum(np.isfinite(ref_t), axis=1)
    assert np.sum(ref_k >= 2) > 50 and np.sum(ref_k == 0) > 20
    agree = k == ref_k
    assert agree.mean() > 0.97                       # ties at a depth decided by rounding
    both = np.isfinite(ref_t) & agree[:, None]
    np.testing.assert_allclose(ts[both], ref_t[both], rtol=1e-4, atol=1e-4)
    assert np.all(stopped == (k >= kmax))


def test_lookup_is_zero_outside_the_box():
    medium = mi.load_dict(fur_ball())
    grid = grid_of(medium, 8)
    lo, hi = grid.bbox_arrays
    outside = np.array([lo - 1e-3, hi + 1e-3, [0, 0, hi[2] + 0.1]])
    assert np.all(np.array(grid.lookup(points(outside))) == 0)
    assert np.array(grid.lookup(points([[0, 0, 0]])))[0] > 0


def test_delta_and_ratio_tracking_reproduce_the_transmittance_of_a_ball():
    rho, density = 1.0, 6.0
    medium = mi.load_dict(sphere_medium(density=density))      # σt = density·(1 − r)
    grid = grid_of(medium, 8)
    bins, per_bin = 8, 4000
    b = np.repeat((np.arange(bins) + 0.5) / bins * rho, per_bin)
    n = len(b)
    o = np.stack([b, np.zeros(n), np.full(n, -3.0)], axis=1)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(3, n)
    est, count = track_transmittance(medium, grid, points(o), mi.Vector3f(0, 0, 1),
                                     mi.Float(6.0), sampler)
    est = np.array(est).reshape(bins, per_bin)
    expected = np.exp(-linear_ball_depth(b.reshape(bins, per_bin)[:, 0], rho, density))
    std = np.sqrt(expected * (1 - expected) / per_bin) + 1e-4
    z = (est.mean(axis=1) - expected) / std
    assert np.all(np.abs(z) < 4.5), (est.mean(axis=1), expected)
    # the global majorant gives the same answer with more tentative collisions
    sampler.seed(4, n)
    est_global, count_global = track_transmittance(medium, None, points(o),
                                                   mi.Vector3f(0, 0, 1), mi.Float(6.0), sampler)
    est_global = np.array(est_global).reshape(bins, per_bin)
    z = (est_global.mean(axis=1) - expected) / std
    assert np.all(np.abs(z) < 4.5), (est_global.mean(axis=1), expected)
    assert np.array(count).sum() < 0.8 * np.array(count_global).sum()
    # ratio tracking: the same mean, a smaller spread than delta tracking's 0/1
    sampler.seed(5, n)
    est_ratio, _ = ratio_transmittance(medium, grid, points(o), mi.Vector3f(0, 0, 1),
                                       mi.Float(6.0), sampler)
    est_ratio = np.array(est_ratio).reshape(bins, per_bin)
    std_ratio = est_ratio.std(axis=1) / np.sqrt(per_bin) + 1e-6
    z = (est_ratio.mean(axis=1) - expected) / std_ratio
    assert np.all(np.abs(z) < 4.5), (est_ratio.mean(axis=1), expected)
    assert np.all(est_ratio.std(axis=1) <= est.std(axis=1) + 1e-3)


# -- parameters ----------------------------------------------------------------------------
def test_grid_follows_parameter_changes_without_recompiling():
    medium = mi.load_dict(turbulent(majorant_resolution=16))
    params = mi.traverse(medium)
    g1 = medium.majorant_grid()
    assert medium.majorant_grid() is g1                      # cached
    o, d = points([[0.0, 0.05, -3.0]]), mi.Vector3f(0, 0, 1)
    dr.eval(g1.sample_distance(o, d, mi.Float(0), mi.Float(6), mi.Float(1.0)))
    params["alpha"] = 0.6
    params.update()
    dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        g_low = medium.majorant_grid()
        dr.eval(g_low.sample_distance(o, d, mi.Float(0), mi.Float(6), mi.Float(1.0)))
        params["alpha"] = 0.9
        params.update()
        g_high = medium.majorant_grid()
        dr.sync_thread()
        history = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert g_low is not g1 and g_high is not g_low
    assert history and all(k.get("cache_hit") for k in history), \
        [k.get("operation_count") for k in history if not k.get("cache_hit")]
    # alpha up: the box and the bounds grow (σ⁺ = 1 + α/2·(1 − Φ⁻) grows with α)
    assert np.all(g_high.bbox_arrays[1] > g_low.bbox_arrays[1])
    probe = points(np.random.default_rng(0).uniform(-2.0, 2.0, size=(4096, 3)))
    mean = [np.array(g.lookup(probe)).mean() for g in (g_low, g_high)]
    assert mean[1] > mean[0] * 1.05
    assert np.array(g1.lookup(probe)).mean() > mean[1]          # alpha 1 > 0.9 > 0.6
    assert verify_majorant(medium, g_high, n=8).valid
    # the density scales the grid, without rebuilding W⁺; resolution 0 disables it
    w_upper = medium._majorant_w[1]
    params["density"] = 4.0
    params.update()
    np.testing.assert_allclose(np.array(medium.majorant_grid().values.array),
                               np.array(g_high.values.array) / 2, rtol=1e-5)
    assert medium._majorant_w[1] is w_upper
    medium.majorant_resolution = 0
    assert medium.majorant_grid() is None


def test_noise_parameters_make_the_grid_stale():
    medium = mi.load_dict(fur_ball(majorant_resolution=8))
    g1 = medium.majorant_grid()
    params = mi.traverse(medium)
    params["perturbation.offset"] = mi.Vector3f(0.3, 0.1, 0.0)
    params.update()
    g2 = medium.majorant_grid()
    assert g2 is not g1
    assert verify_majorant(medium, g2, n=16).valid


def test_blend_member_change_makes_the_grid_stale():
    medium = mi.load_dict({**blend(), "majorant_resolution": 8})
    g1 = medium.majorant_grid()
    params = mi.traverse(medium)
    params["a.alpha"] = 0.9
    params.update()
    g2 = medium.majorant_grid()
    assert g2 is not g1 and np.all(g2.bbox_arrays[0] <= g1.bbox_arrays[0])
    assert verify_majorant(medium, g2, n=16).valid


def test_bad_resolution_is_an_error():
    with pytest.raises((ValueError, RuntimeError), match="majorant_resolution"):
        mi.load_dict(sphere_medium(majorant_resolution=-1))
    with pytest.raises((ValueError, RuntimeError), match="majorant_resolution"):
        mi.load_dict(sphere_medium(majorant_resolution=1000))
    with pytest.raises(ValueError, match="resolution"):
        build_majorant_grid(mi.load_dict(sphere_medium()).field, 0, 1.0, "linear")
