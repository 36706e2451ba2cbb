"""The deformation layer (paper §3): particles, mass-spring time stepping and Ω⁻¹."""

import math

import mitsuba as mi
import numpy as np
import pytest

from helpers import brute_force_displacement, points
from mi_hypertex.deform import SCHEMES, ParticleDeformation, ParticleGrid, UnstableSchemeError
from mi_hypertex.field.projection import Primitives
from mi_hypertex.geometry.boundary import Boundary
from mi_hypertex.geometry.skeleton import parse_skeleton


def bound(skeleton="point 0 0 0", shape=None, **kw):
    d = ParticleDeformation(**kw)
    d.bind(Boundary(mi.load_dict(shape or {"type": "sphere"})),
           Primitives(parse_skeleton(skeleton)))
    return d


def at(d, t):
    d.params["time"] = mi.Float(t)
    d.refresh()
    return d


def grid_of(x, disp, radius):
    g = ParticleGrid(radius)
    g.build(points(x), mi.Vector3f(points(disp)))
    return g


def query(g, p):
    return np.array(g.displacement(points(p)), dtype=np.float64).T


# -- particles ------------------------------------------------------------------------
def test_particles_fill_h_and_include_its_vertices():
    cube = {"type": "cube", "to_world": mi.ScalarTransform4f().scale([1.5, 0.5, 0.5])}
    d = bound(shape=cube, spacing=0.25)
    grid, verts = d.rest[:d.grid_count], d.rest[d.grid_count:]
    assert np.all(np.abs(grid) <= [1.5, 0.5, 0.5])
    assert len(grid) == 12 * 4 * 4                  # lattice centred in the box
    assert len(verts) == 8                          # the welded corners of the cube
    assert np.allclose(np.abs(verts), [1.5, 0.5, 0.5])
    v, f = d.deformed_mesh()
    assert f.shape[1] == 3 and f.max() < len(v) and np.allclose(v, verts)   # at rest


def test_stiffness_modulation_by_distance_to_the_skeleton():
    for modulation in ("linear", "exponential"):
        d = bound(spacing=0.2, stiffness=2.0, stiffness_axis=200.0, modulation=modulation)
        k, u = d.stiffness_array(), d.distance / d.distance.max()
        expect = 200 + (2 - 200) * u if modulation == "linear" else 200 * (2 / 200) ** u
        assert np.allclose(k, expect, rtol=1e-9)
        assert k[np.argmin(u)] > k[np.argmax(u)]   # rigid near the axis


# -- dynamics -------------------------------------------------------------------------
def test_exact_step_matches_the_closed_form():
    # uniform spring, constant gravity from rest: u(t) = u*(1 − e^{−at}(cos βt + a/β sin βt))
    k, m, f, g = 30.0, 1.5, 0.9, -2.0
    d = at(bound(spacing=0.5, stiffness=k, mass=m, friction=f, gravity=(0, g, 0)), 0.75)
    w2, a = k / m, 0.5 * float(np.float32(f)) / m    # parameters are stored as float32
    beta = math.sqrt(w2 - a * a)
    t = 0.75
    ref = g / w2 * (1 - math.exp(-a * t) * (math.cos(beta * t) + a / beta * math.sin(beta * t)))
    u = np.array(d.u).T
    assert np.allclose(u[:, 1], ref, rtol=1e-9, atol=1e-12)
    assert np.allclose(u[:, [0, 2]], 0.0)
    # the conditionally stable schemes converge to it
    for scheme in ("semi_implicit_euler", "explicit_euler"):
        e = at(bound(spacing=0.5, stiffness=k, mass=m, friction=f, gravity=(0, g, 0),
                     scheme=scheme, substeps=400), 0.75)
        assert np.allclose(np.array(e.u).T[:, 1], ref, rtol=5e-3)


def _relative_energy(d, u_star):
    u = np.array(d.u).T - u_star
    v = np.array(d.v).T
    w2 = np.array(d.omega2)
    return float(np.sum(0.5 * (v ** 2).sum(1) + 0.5 * w2 * (u ** 2).sum(1)))


@pytest.mark.parametrize("scheme", SCHEMES)
def test_friction_makes_energy_decay(scheme):
    # energy about the equilibrium u* = g/ω² obeys dE/dt = −γ|v|² ≤ 0
    k, g = 40.0, (0.0, -3.0, 0.0)
    u_star = np.array(g) / k
    d = bound(spacing=0.5, stiffness=k, friction=2.0, gravity=g, scheme=scheme)
    energies = [_relative_energy(at(d, f / 24), u_star) for f in range(0, 73, 6)]
    assert all(b <= a * (1 + 1e-6) for a, b in zip(energies, energies[1:]))
    # ≈ e^{−γt} = e^{−6}; explicit Euler at half its stability limit damps half as much
    assert energies[-1] < (0.2 if scheme == "explicit_euler" else 0.01) * energies[0]
    if scheme != "explicit_euler":   # without friction: conserved (exact), bounded (symplectic)
        d = bound(spacing=0.5, stiffness=k, friction=0.0, gravity=g, scheme=scheme)
        e0 = _relative_energy(d, u_star)
        e = [_relative_energy(at(d, f / 24), u_star) for f in range(0, 97, 8)]
        tol = 1e-7 if scheme == "exact" else 0.2
        assert max(abs(x - e0) for x in e) <= tol * e0


def test_stiff_cases_stay_finite_and_bounded():
    # k/m = 1e8 at 24 fps: u* = g/ω² = 1e-8
    for scheme in SCHEMES:
        friction = 2e4 if scheme == "explicit_euler" else 0.0   # critically damped for Euler
        d = bound(spacing=0.5, stiffness=1e8, friction=friction, gravity=(0, -1, 0),
                  scheme=scheme)
        for t in (1 / 24, 0.5, 1.0):
            u = np.array(at(d, t).u)
            bound_u = 2.0000001e-8 if scheme == "exact" else 2.5e-8   # 2u*, overshoot
            assert np.all(np.isfinite(u)) and np.abs(u).max() <= bound_u
        assert d.frame_substeps >= (1 if scheme == "exact" else 100)
    # stiff overdamped, huge forces, burning with no friction
    for kw in (dict(stiffness=1e8, friction=1e8), dict(force=(1e12, 0, 0), stiffness=1.0),
               dict(mode="burning", burn_strength=1e6, friction=0.0),
               dict(stiffness=1e-6, wind_strength=1e3)):
        u = np.array(at(bound(spacing=0.5, **kw), 2.0).u)
        assert np.all(np.isfinite(u))
    d = at(bound(spacing=0.5, stiffness=1e8, friction=1e8, gravity=(0, -1, 0)), 1.0)
    assert np.abs(np.array(d.u)).max() <= 1.0000001e-8


def test_explicit_euler_without_friction_is_refused():
    with pytest.raises(UnstableSchemeError, match="unstable at every step size"):
        bound(spacing=0.5, scheme="explicit_euler", friction=0.0)
    with pytest.raises(UnstableSchemeError, match="max_substeps"):
        bound(spacing=0.5, scheme="semi_implicit_euler", stiffness=1e8, max_substeps=10)


@pytest.mark.parametrize("kw, message", [
    (dict(mass=0.0), "'mass' must be > 0"), (dict(mass=-1.0), "'mass' must be > 0"),
    (dict(stiffness=0.0), "'stiffness' must be > 0"), (dict(friction=-1), "'friction'"),
    (dict(scheme="rk4"), "'scheme' must be one of"), (dict(mode="melt"), "'mode'"),
    (dict(time=-1.0), "'time' must be >= 0"), (dict(fps=0), "'fps'"),
    (dict(gravity=(0, math.inf, 0)), "'gravity' must be finite"),
    (dict(spacing=-0.1), "'spacing'"), (dict(substeps=0), "'substeps'"),
])
def test_invalid_parameters(kw, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        bound(**{"spacing": 0.5, **kw})


def test_absurd_times_fail_fast():
    d = bound(spacing=0.5)
    with pytest.raises(ValueError, match="'time' 1e\\+09 s needs"):
        at(d, 1e9)


def test_going_back_in_time_reuses_the_cache():
    kw = dict(spacing=0.4, stiffness=20.0, wind_strength=4.0)
    d = bound(**kw)
    u1 = np.array(at(d, 1.0).u)
    at(d, 2.0)
    assert np.array_equal(np.array(at(d, 1.0).u), u1)
    assert np.array_equal(np.array(at(bound(**kw), 1.0).u), u1)      # a fresh run agrees
    assert np.allclose(np.array(at(d, 0.0).u), 0.0)


# -- inverse deformation --------------------------------------------------------------
def test_grid_query_equals_brute_force():
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, (4000, 3)) * [1.0, 0.6, 0.3]
    disp = rng.normal(size=(4000, 3)) * 0.1
    for radius in (0.08, 0.3):
        g = grid_of(x, disp, radius)
        p = np.concatenate([rng.uniform(-1.3, 1.3, (3000, 3)), x[:200] + 0.01])
        got = query(g, p)
        ref = brute_force_displacement(p, x, disp, radius)
        assert np.abs(got - ref).max() < 2e-5 * max(1.0, np.abs(ref).max())
        assert np.abs(ref).max() > 0.05 and (np.abs(ref).sum(1) == 0).any()


def test_constant_and_zero_displacements_are_reproduced():
    rng = np.random.default_rng(2)
    x = rng.uniform(-1, 1, (3000, 3))
    c = np.array([0.3, -0.2, 0.05])
    g = grid_of(x, np.tile(c, (len(x), 1)), 0.3)
    p = rng.uniform(-0.9, 0.9, (2000, 3))
    assert np.abs(query(g, p) - c).max() < 1e-6
    assert np.abs(query(grid_of(x, np.zeros_like(x), 0.3), p)).max() == 0.0
    # the model at rest: Ω⁻¹ is the identity everywhere
    d = bound(spacing=0.25, wind_strength=5.0)
    q = points(rng.uniform(-2, 2, (1000, 3)))
    assert np.array_equal(np.array(d.inverse(q)), np.array(q))
    # uniform springs under gravity move every particle alike: a constant displacement
    d = at(bound(spacing=0.25, stiffness=10.0, gravity=(0, -2, 0), cutoff=0.6), 0.5)
    u = np.array(d.u).T
    assert np.allclose(u, u[0], atol=1e-12) and np.abs(u[0]).max() > 0.01
    q = rng.uniform(-0.6, 0.6, (1000, 3))
    got = np.array(d.inverse(points(q))).T
    assert np.abs(got - (q - u[0])).max() < 1e-6


def test_inverse_is_continuous_across_voxels_and_at_the_cutoff():
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, (500, 3))
    disp = rng.normal(size=(500, 3)) * 0.2
    g = grid_of(x, disp, 0.2)
    # a line crossing many voxel borders and cutoff spheres: jumps shrink with the step
    a, b = np.array([-1.3, -0.7, -0.2]), np.array([1.3, 0.8, 0.3])
    jumps = []
    for n in (4000, 40000):
        s = np.linspace(0, 1, n)[:, None]
        v = query(g, a + s * (b - a))
        jumps.append(np.abs(np.diff(v, axis=0)).max())
    assert jumps[1] < 0.2 * jumps[0]
    # one particle: the displacement vanishes at the cutoff, smoothly
    g = grid_of(np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]), 0.5)
    r = np.array([0.2, 0.4, 0.49, 0.499, 0.5, 0.6])
    v = query(g, np.column_stack([r, np.zeros(6), np.zeros(6)]))[:, 0]
    assert v[0] == pytest.approx(1.0) and np.all(np.diff(v) <= 0)
    assert v[3] < 1e-4 and v[4] == 0.0 and v[5] == 0.0


@pytest.mark.parametrize("wind", [1.5, 6.0])   # motion ≈ R, and ≈ 4R
def test_baked_lattice_matches_the_kernel_sum_and_is_continuous(wind):
    d = at(bound(spacing=0.2, stiffness=8.0, wind_strength=wind, wind_frequency=1.5), 1.0)
    rng = np.random.default_rng(5)
    p = rng.uniform(-1.6, 1.6, (20000, 3))
    baked = np.array(d.displacement(points(p))).T
    exact = np.array(d.grid.displacement(points(p))).T
    scale = d.bound_margin()
    assert scale > 0.05
    # trilinear error, largest at the frontier of the moved cloud (measured ≈ 0.2–0.25)
    assert np.abs(baked - exact).max() < 0.35 * scale
    assert np.sqrt(np.mean((baked - exact) ** 2)) < 0.03 * scale
    a, b = np.array([-2.0, -0.6, 0.3]), np.array([2.0, 0.7, -0.2])
    jumps = []
    for n in (4000, 40000):
        s = np.linspace(0, 1, n)[:, None]
        v = np.array(d.displacement(points(a + s * (b - a)))).T
        jumps.append(np.abs(np.diff(v, axis=0)).max())
    assert jumps[1] < 0.2 * jumps[0]
