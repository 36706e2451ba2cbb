"""Issue 17 §4: the shrink certificate of the majorant grid (field/majorant/_outside.py):
GR ≤ λ·GP wherever G + λ(P − G) is proved outside H, so W⁺ ≤ 1 − 1/(σ⁺λ) and cells
whose points shrunk towards the skeleton by σ⁺ stay outside H are empty.

Oracles: dense sampling of σt never exceeds the grid (sound); a deliberately wrong
(tightened) ladder is caught by the same sampling, so the check has power; the
certificate proves empty most cells that dense sampling finds empty but the bounds
without it did not, and a deliberately loosened ladder misses that mark."""

from __future__ import annotations

import functools

import mitsuba as mi
import numpy as np
import pytest
import trimesh

from helpers import fresh_rng, grid_of, make_mesh
from mi_hypertex.field.majorant import _bounds, verify_majorant
from mi_hypertex.field.majorant._outside import shrink_grid
from mi_hypertex.geometry.boundary import Boundary, to_points
from mi_hypertex.plugins import medium as medium_plugin

PERLIN = {"type": "noise", "basis": "perlin", "fractal": "fbm", "octaves": 2,
          "frequency": 1.0, "amplitude": 1.6, "seed": 3}
RES = 16


def _torus_medium():
    """A hard-profile shell on a torus mesh (non-convex: its hole is outside H inside
    H's box) around a 16-segment circle skeleton."""
    mesh = trimesh.creation.torus(major_radius=1.0, minor_radius=0.45,
                                  major_sections=48, minor_sections=24)
    a = np.linspace(0, 2 * np.pi, 17)
    ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1)
    skeleton = "; ".join("segment " + " ".join(f"{x:.6f}" for x in (*ring[i], *ring[i + 1]))
                         for i in range(16))
    return {"type": "hypertexture", "boundary": make_mesh(mesh.vertices, mesh.faces),
            "skeleton": skeleton, "perturbation": dict(PERLIN), "alpha": 0.6,
            "profile": "hard", "density": 10.0}


def _sphere_medium():
    """The same on a round sphere (exact test) around a segment skeleton."""
    return {"type": "hypertexture", "boundary": {"type": "sphere"},
            "skeleton": "segment -0.75 0 0 0.75 0 0", "perturbation": dict(PERLIN),
            "alpha": 0.6, "profile": "hard", "density": 10.0}


def _grid(make, monkeypatch, exponents=None):
    """A fresh medium's grid; ``exponents`` replaces the certificate's λ-ladder (None:
    as shipped, (): the certificate off)."""
    # without the grid's refinement (its branch and bound proves cells by itself, which
    # left the sphere's sampled-empty cells all proved before the certificate in ~1 of
    # 20 runs): the certificate against the other bounds alone
    monkeypatch.setattr(medium_plugin, "build_w_upper",
                        functools.partial(medium_plugin.build_w_upper, refine=0))
    if exponents is not None:
        monkeypatch.setattr(_bounds.FieldBound, "SHRINK_EXPONENTS", tuple(exponents))
        if not exponents:
            monkeypatch.setattr(_bounds.FieldBound, "_w_shrink",
                                lambda self, c, h, s: mi.Float(np.inf))
    medium = mi.load_dict(make())
    return medium, grid_of(medium, RES)


def _sampled_empty(medium, grid, n=48, margin=None):
    """Cells in which σt = 0 at n random points each (numpy bool per cell, flat); with
    ``margin``: in which W ≤ −margin at each point for σ at its largest, 1 + α, whatever
    Φ (what the certificate proves without the noise's bound)."""
    nx, ny, nz = grid.resolution
    lo, hi = grid.bbox_arrays
    size = (hi - lo) / np.array(grid.resolution)
    rng = fresh_rng()
    ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    corner = lo + np.stack([ix.ravel(), iy.ravel(), iz.ravel()], 1) * size
    flat = (iz.ravel() * ny + iy.ravel()) * nx + ix.ravel()
    p = (corner[:, None] + rng.random((len(corner), n, 3)) * size).reshape(-1, 3)
    mei = mi.MediumInteraction3f()
    mei.p = to_points(p)
    if margin is None:
        sigma_t = np.array(medium.get_scattering_coefficients(mei, True)[2][0])
        empty = np.all(sigma_t.reshape(-1, n) <= 0, axis=1)
    else:
        s = medium.field.eval(mei.p)
        alpha = float(medium.field.params["alpha"][0])
        gp, gr = np.array(s.gp), np.array(s.gr)
        w = np.where(np.isfinite(gr), 1.0 - gp / ((1.0 + alpha) * gr), -1.0)
        empty = np.all(w.reshape(-1, n) <= -margin, axis=1)
    out = np.zeros(nx * ny * nz, dtype=bool)
    out[flat] = empty
    return out


@pytest.mark.parametrize("make,least", [(_torus_medium, 20), (_sphere_medium, 1)],
                         ids=["torus", "sphere"])
def test_shrink_certificate_is_sound_and_proves_the_sampled_empty_shell(make, least,
                                                                         monkeypatch):
    medium, grid = _grid(make, monkeypatch)
    check = verify_majorant(medium, grid, n=24, seed=int(fresh_rng().integers(1 << 30)))
    assert check.valid, check
    assert check.mean_sigma_t > 0
    full = np.array(grid.values.array) > 0
    empty = _sampled_empty(medium, grid, margin=0.1)
    with monkeypatch.context() as m:          # the same field without the certificate
        _, plain = _grid(make, m, exponents=())
    before = np.array(plain.values.array) > 0
    assert np.all(full <= before)             # it only ever lowers the grid
    # of the cells sampling finds empty by a margin for any Φ that the other bounds left
    # full, it proves most
    open_before = before & empty
    proved = np.mean(~full[open_before])
    assert open_before.sum() >= least and proved > 0.5, (open_before.sum(), proved)


def test_a_tightened_bound_is_caught_and_a_loosened_one_misses_the_mark(monkeypatch):
    # σ⁺ understated by 1.5 (the shrunk points tested at 1.5× the λ the bound claims):
    # cells with W > 0 claimed empty, which dense sampling must see
    shipped = _bounds.FieldBound._w_shrink
    with monkeypatch.context() as m:
        m.setattr(_bounds.FieldBound, "_w_shrink",
                  lambda self, c, h, sigma: shipped(self, c, h, sigma / 1.5))
        medium, wrong = _grid(_torus_medium, m)
        check = verify_majorant(medium, wrong, n=24, seed=int(fresh_rng().integers(1 << 30)))
    assert not check.valid
    # λ = σ⁺^(−0.5) is sound but proves no cell empty (W⁺ ≥ 1 − σ⁺^(−0.5) > 0): the
    # tightness mark of the test above is missed
    with monkeypatch.context() as m:
        medium, loose = _grid(_torus_medium, m, exponents=(0.5,))
        empty = _sampled_empty(medium, loose, margin=0.1)
        _, plain = _grid(_torus_medium, m, exponents=())
    before = np.array(plain.values.array) > 0
    full = np.array(loose.values.array) > 0
    assert np.mean(~full[before & empty]) < 0.5


def _torus_distance(q, major=1.0, minor=0.45):
    """Signed distance to the round torus (> 0 outside)."""
    rho = np.hypot(q[:, 0], q[:, 1])
    return np.hypot(rho - major, q[:, 2]) - minor


def test_shrink_grid_balls_lie_outside_the_mesh():
    # the outside test against the torus' closed-form distance: the mesh is inscribed
    # (vertices on the torus, faces inside it by at most the sagitta, < 0.007), so a
    # ball outside the mesh lies outside the torus up to that, and one outside the
    # torus lies outside the mesh
    mesh = trimesh.creation.torus(major_radius=1.0, minor_radius=0.45,
                                  major_sections=48, minor_sections=24)
    boundary = Boundary(make_mesh(mesh.vertices, mesh.faces))
    grid = shrink_grid(boundary, 0.03)
    rng = fresh_rng()
    q = rng.uniform(-1.6, 1.6, size=(4000, 3)) * np.array([1, 1, 0.375])
    r = rng.uniform(0.0, 0.2, size=4000)
    ok = np.array(grid.ball_outside(to_points(q), mi.Float(r.astype(np.float32))))
    assert 0.2 < ok.mean() < 0.95                      # it proves some, not everything
    d = _torus_distance(q)
    assert np.all(d[ok] >= r[ok] - 0.007), np.min(d[ok] - r[ok])
    # the torus' hole (outside H, inside H's box) is proved outside too
    hole = np.hypot(q[:, 0], q[:, 1]) < 0.3
    assert np.any(ok & hole)
    # and it misses few balls that do lie outside: beyond the radius by the bound's
    # slack, (2√3 + 1)·s at the voxel edge s = 0.03, and the sagitta
    clear = d > r + (2 * np.sqrt(3) + 1) * 0.03 + 0.007
    assert np.mean(ok[clear]) > 0.95, np.mean(ok[clear])


def test_field_eval_skips_the_ray_cast_only_where_w_is_not_positive(monkeypatch):
    # the certificate at one point (Field.eval, need='positive'): W exact wherever it
    # is > 0, ≤ 0 elsewhere, and the shortcut does take lanes (some W differ)
    medium, _ = _grid(_torus_medium, monkeypatch)
    field = medium.field
    assert field.outside is not None
    lo, hi = field.bbox()
    p = to_points(fresh_rng().uniform(lo, hi, size=(1 << 16, 3)))
    short = np.array(field.eval(p, need="positive").w)
    keep, field.outside = field.outside, None
    exact = np.array(field.eval(p, need="value").w)
    plain = np.array(field.eval(p, need="positive").w)
    field.outside = keep
    assert np.mean(exact > 0) > 0.05
    pos = exact > 0
    assert np.allclose(short[pos], exact[pos], atol=1e-6)
    assert np.all(short[~pos] <= 0)
    assert np.mean(short != plain) > 0.05


def test_render_is_the_same_image_with_or_without_the_shortcut():
    medium = _torus_medium()
    medium["albedo"] = {"type": "rgb", "value": [0.8, 0.6, 0.4]}
    _same_image_with_or_without_the_shortcut(medium)


def _same_image_with_or_without_the_shortcut(medium, need=None):
    """A 16² render of ``medium`` with its proved outside test and without it (the
    shortcut off): the same image."""
    from helpers import ortho_scene
    scene = ortho_scene(medium, res=16, spp=4, integrator="hypertexture_volpath",
                        max_depth=4, half_width=2.0)
    inner = scene.shapes()[0].interior_medium()
    if need is not None:
        assert inner._need == need
    inner.majorant_grid()
    assert inner.field.outside is not None
    a = np.array(mi.render(scene, seed=3))
    keep, inner.field.outside = inner.field.outside, None
    b = np.array(mi.render(scene, seed=3))
    inner.field.outside = keep
    assert np.mean(a) > 0.01
    assert np.allclose(a, b, atol=1e-5)


def test_sigma_first_eval_skips_more_ray_casts_with_positive_w_exact(monkeypatch):
    # Field.eval(need='positive') proves W ≤ 0 at the point's own σ (Q = G + (P − G)/σ
    # outside H) before the ray cast: W the same bit for bit wherever it is > 0, ≤ 0
    # elsewhere, at top level and inside a symbolic loop (Φ behind its dr.if_stmt
    # there); and it skips the ray cast on more lanes than the σ_max test alone
    import drjit as dr
    medium, _ = _grid(_torus_medium, monkeypatch)
    field = medium.field
    lo, hi = field.bbox()
    p = to_points(fresh_rng().uniform(lo, hi, size=(1 << 16, 3)))
    exact = field.eval(p, need="value")
    w_exact, gr_exact = np.array(exact.w), np.array(exact.gr)
    first = field.eval(p, need="positive")
    sign = field.eval(p, need="sign")            # the σ_max shortcut alone

    def body(i, w):
        return i + 1, field.eval(p, need="positive").w
    _, w_loop = dr.while_loop((mi.UInt32(0), mi.Float(0.0)), lambda i, w: i < 1, body)
    pos = w_exact > 0
    assert 0.05 < np.mean(pos) < 0.95
    for w in (np.array(first.w), np.array(w_loop)):
        assert np.array_equal(w[pos], w_exact[pos])
        assert np.all(w[~pos] <= 0)
    skipped = np.mean(np.array(first.gr) != gr_exact)       # GR reported, not cast
    skipped_smax = np.mean(np.array(sign.gr) != gr_exact)
    assert skipped > skipped_smax + 0.02, (skipped, skipped_smax)


def test_render_with_an_albedo_ramp_is_the_same_image_with_or_without_the_shortcut():
    # the ramp makes the medium ask for need='positive' (the σ-first path)
    medium = _torus_medium()
    medium["albedo_skeleton"] = {"type": "rgb", "value": [0.9, 0.3, 0.2]}
    medium["albedo_boundary"] = {"type": "rgb", "value": [0.2, 0.5, 0.9]}
    _same_image_with_or_without_the_shortcut(medium, need="positive")
