"""A ``particle_deformation`` inside a texel skin (issue 17 §3, :mod:`mi_hypertex.deform.skin`):
particles in the prisms, vertex columns and a halo, stiffness by u = h/h_top, the skin's
deformed bounds and majorant, and the fold check of the deformed skin."""

import re

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import (PERLIN, fresh_rng, grid_of, grid_plane, make_mesh, ortho_scene, points,
                     render, skin_medium, sphere_mesh, torus_mesh)
from mi_hypertex.deform.skin import fold_bound
from mi_hypertex.field.majorant import verify_majorant
from mi_hypertex.geometry.skin import SkinFoldError
from mi_hypertex.validation import ParameterError, check_traversed

#: A uniform push: every particle has the same stiffness and force, so all move alike.
PUSH = {"type": "particle_deformation", "force": [10.0, 5.0, 0.0], "friction": 5.0,
        "spacing": 0.12, "time": 2.0}


def _model(medium):
    return medium.deformation.model


def _w(medium, p):
    return np.array(medium.field.eval(points(p)).w)


@pytest.mark.parametrize("mesh", ["sphere", "open_plane"])
def test_uniformly_displaced_particles_give_the_translated_skin(mesh):
    # Every particle moved by the same vector u: Ω⁻¹(P) = P − u wherever the moved cloud
    # covers P (the halo covers a cutoff around the skin), so W_def(P) = W(P − u): the
    # skin of the translated mesh, its noise translated with it (offset −f·u).
    v, f = sphere_mesh() if mesh == "sphere" else grid_plane()
    span, freq = 0.2, PERLIN["frequency"]
    moved = mi.load_dict(skin_medium((v, f), span=span, alpha=0.5, perturbation=PERLIN,
                                     deformation=PUSH))
    model = _model(moved)
    u = np.array(model.u, dtype=np.float64)
    assert np.ptp(u, axis=1).max() < 1e-9                   # one displacement for all
    u = u[:, 0]
    cutoff = float(model.params["cutoff"][0])
    assert np.linalg.norm(u) > 0.5 * cutoff       # beyond the reach of a halo-less blend
    ref = mi.load_dict(skin_medium((v + u, f), span=span, alpha=0.5,
                                   perturbation={**PERLIN, "offset": list(-freq * u)}))
    lo, hi = ref.field.bbox()
    d_lo, d_hi = moved.field.bbox()
    assert np.all(d_lo <= lo + 1e-6) and np.all(d_hi >= hi - 1e-6)   # bounds hold it
    p = fresh_rng().uniform(lo - 0.1, hi + 0.1, (100_000, 3))
    w, w_ref = _w(moved, p), _w(ref, p)
    assert np.mean(w_ref > 0) > 0.05                       # the test sees the skin
    assert np.abs(w - w_ref).max() < 1e-4


def _pushed_plane(force_z, **kw):
    """A plane skin (h_top 0.2) rooted at H (stiffness_axis 1000) with soft tips
    (stiffness 10), pushed down along −N: tips fall by about 0.078·|force| at t = 3."""
    d = {"type": "particle_deformation", "force": [0.0, 0.0, force_z], "friction": 20.0,
         "time": 3.0, "stiffness": 10.0, "stiffness_axis": 1000.0, "modulation": "linear",
         **kw}
    return skin_medium(grid_plane(), span=0.2, alpha=0.0, deformation=d)


def test_a_deformation_that_folds_the_skin_is_caught():
    # force −3 pushes the tips 0.23 down, below their roots (h_top = 0.2): a true fold
    with pytest.raises((RuntimeError, SkinFoldError)) as err:
        mi.load_dict(_pushed_plane(-3.0))
    msg = str(err.value)
    assert "folds the skin" in msg and "'force' = (0, 0, -3)" in msg, msg
    factor = float(re.search(r"Displacements up to ([0-9.]+)×", msg).group(1))
    assert 0.3 < factor < 0.86            # the tips pass the roots at ≈ 0.86× (0.2/0.23)
    # the stated limit holds: just below it the same skin loads, unfolded
    ok = mi.load_dict(_pushed_plane(-3.0 * 0.95 * factor))
    assert fold_bound(_model(ok).baked, _model(ok).skin)[2].sum() == 0
    # and the bound is not just loose: at the folding force a sampled Jacobian of the
    # lattice Ω⁻¹ is negative near the worst cell (the skin really folds there)
    model = _model(ok)
    det, centre, meets = fold_bound(model.baked, model.skin, 1.0 / (0.95 * factor))
    worst = centre[np.argmin(np.where(meets, det, np.inf))]
    q = worst + fresh_rng().uniform(-0.02, 0.02, (4000, 3))
    scale, e = 1.0 / (0.95 * factor), 1e-3
    jac = np.zeros((len(q), 3, 3))
    for a in range(3):
        d = np.zeros(3)
        d[a] = e
        plus = np.array(model.baked.displacement(points(q + d))).T
        minus = np.array(model.baked.displacement(points(q - d))).T
        jac[:, :, a] = scale * (plus - minus) / (2 * e)
    assert np.linalg.det(np.eye(3) + jac).min() < 0.0


def test_a_time_change_that_folds_is_refused_through_traverse():
    medium = mi.load_dict(_pushed_plane(-2.0, time=0.2))     # early: tips barely moved
    params = mi.traverse(medium)
    key = next(k for k in params.keys() if k.endswith("deformation.time"))
    params[key] = 3.0                                         # later: still fold-free
    params.update()
    key_f = next(k for k in params.keys() if k.endswith("deformation.force"))
    params[key_f] = mi.Vector3f(0.0, 0.0, -3.5)
    with pytest.raises(SkinFoldError, match="folds the skin"):
        params.update()


def test_majorant_bounds_the_deformed_skin():
    # the torus' skin in a gusty wind (tips soft, roots stiff): σt sampled densely never
    # exceeds the grid built on boxes shifted by Ω⁻¹'s offset range
    d = skin_medium(torus_mesh(), span=0.2, perturbation={**PERLIN, "frequency": 6.0},
                    alpha=0.8, deformation={
                        "type": "particle_deformation", "modulation": "exponential",
                        "stiffness": 8.0, "stiffness_axis": 200.0, "friction": 1.0,
                        "wind_strength": 0.8, "wind_frequency": 1.0,
                        "wind_direction": [0.5, 0.0, 0.2], "time": 1.0})
    medium = mi.load_dict(d)
    model = _model(medium)
    assert np.linalg.norm(np.array(model.u), axis=0).max() > 0.03   # it moved
    grid = grid_of(medium, 20)
    check = verify_majorant(medium, grid, n=24, seed=5)
    assert check.valid, check
    assert check.mean_sigma_t > 0
    plain = mi.load_dict({k: v for k, v in d.items() if k != "deformation"})
    assert not np.allclose(medium.field.bbox()[1], plain.field.bbox()[1])


def test_stiffness_rooted_at_h_and_outward_along_the_normals():
    v, f = sphere_mesh()
    medium = mi.load_dict(skin_medium((v, f), span=0.2, alpha=0.5, perturbation=PERLIN,
                                      deformation={"type": "particle_deformation",
                                                   "modulation": "exponential",
                                                   "stiffness": 5.0,
                                                   "stiffness_axis": 500.0}))
    model = _model(medium)
    u, k = np.array(model.u_norm), model.stiffness_array()
    roots = slice(model.grid_count, None)                   # H's vertices, u = 0
    assert np.allclose(u[roots], 0.0) and np.allclose(k[roots], 500.0)
    assert np.allclose(model.rest[roots], model.deformed_mesh()[0])
    top = u == 1.0                                            # tips (and halo above)
    assert top.sum() >= len(v) and np.allclose(k[top], 5.0, rtol=1e-6)
    assert np.all(np.diff(np.sort(k)) >= 0) and k.min() >= 5.0 - 1e-9
    # burning: particles pushed along the unit interpolated normal (radial here), the
    # skin's support does not move
    burn = mi.load_dict(skin_medium((v, f), span=0.2, alpha=0.5, perturbation=PERLIN,
                                    deformation={"type": "particle_deformation",
                                                 "mode": "burning", "burn_strength": 2.0,
                                                 "time": 0.5}))
    bm = _model(burn)
    x0 = bm.rest
    radial = x0 / np.linalg.norm(x0, axis=1, keepdims=True)
    du = np.array(bm.u).T
    assert np.all(np.einsum("ij,ij->i", du, radial) > 0.9 * np.linalg.norm(du, axis=1))
    assert np.allclose(burn.field.bbox()[1], mi.load_dict(
        skin_medium((v, f), span=0.2, alpha=0.5, perturbation=PERLIN)).field.bbox()[1])


def test_continuous_changes_do_not_recompile():
    d = skin_medium(grid_plane(n=4), span=0.2, perturbation=PERLIN, alpha=0.5,
                    deformation={"type": "particle_deformation", "modulation": "linear",
                                 "stiffness": 10.0, "stiffness_axis": 200.0,
                                 "wind_strength": 0.3, "time": 0.25})
    scene = ortho_scene(d, res=8, spp=4, half_width=1.2)
    params = mi.traverse(scene)
    keys = {name: next(k for k in params.keys() if k.endswith("deformation." + name))
            for name in ("time", "wind_strength", "stiffness")}
    dr.eval(render(scene))
    fresh = fresh_rng().uniform(0.0, 1.0, 6)
    changes = [("time", 0.5), ("time", 0.6 + 0.3 * fresh[0]),
               ("wind_strength", 0.2 + 0.1 * fresh[1]), ("time", 0.3 + 0.2 * fresh[2]),
               ("stiffness", 9.0 + fresh[3]), ("time", 1.0 + 0.3 * fresh[4])]
    compiled = []
    for name, value in changes:
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        try:
            dr.kernel_history()
            params[keys[name]] = value
            params.update()                   # simulate, bake Ω⁻¹, check folds
            img = render(scene)
            history = dr.kernel_history()
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
        assert np.all(np.isfinite(img))
        compiled.append([k["operation_count"] for k in history
                         if k.get("type") == dr.KernelType.JIT
                         and not k.get("cache_hit", False)])
    # the first change of each kind may compile (the loader thread built the medium);
    # later ones reuse every kernel: a value baked in would compile at every change.
    # One later change may compile once (seen once in a full-file run, [0, 0, 0, 0, 0,
    # 1], not reproduced in six; probably a NumPy-buffer alignment variant (MITSUBA-NOTES),
    # as in test_skin's span test), not more.
    assert sum(1 for c in compiled[3:] if c) <= 1, compiled


def test_inputs_are_validated_as_everywhere():
    v, f = sphere_mesh()
    base = skin_medium((v, f), span=0.2)
    with pytest.raises(RuntimeError, match="'lookup' must be 'baked' inside projection 'skin'"):
        mi.load_dict({**base, "deformation": {"type": "particle_deformation",
                                              "lookup": "particles"}})
    with pytest.raises(RuntimeError, match="'spacing' must be a positive length"):
        mi.load_dict({**base, "deformation": {"type": "particle_deformation",
                                              "spacing": -0.1}})
    medium = mi.load_dict({**base, "deformation": {"type": "particle_deformation",
                                                   "wind_strength": 0.1}})
    params = mi.traverse(medium)
    key = next(k for k in params.keys() if k.endswith("deformation.wind_strength"))
    with pytest.raises(ParameterError, match="wind_strength"):
        check_traversed(params, key, -1.0)
    params[key] = -1.0
    with pytest.raises(ParameterError, match="wind_strength"):
        params.update()
    # burning mode reads Ω⁻¹ from the particles too: no fold check is needed there
    burn = mi.load_dict({**base, "deformation": {"type": "particle_deformation",
                                                 "mode": "burning", "lookup": "particles"}})
    assert _model(burn).skin is not None
