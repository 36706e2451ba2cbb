"""The optimistix bridge (issue 7 §2): Jacobians from Dr.Jit forward mode through a
``jax.custom_jvp`` + ``jax.pure_callback``, against finite differences; LM recovering
α on a ``hypertexture_surface`` rendered by ``prb``; BFGS recovering α of a medium
rendered by ``prbvolpath`` (reverse mode only).

The surface scene is a close-up (orthographic, inside the silhouette) of a bumpy ball
whose diffuse reflectance is a solid ``noise`` texture: α moves the surface along the
camera rays, so the image changes through the texture at the hit point.  That is the
derivative ``prb`` computes exactly (no visibility edges in view; the surface's vertex
normals are detached, see below).

The one derivative ``hypertexture_surface`` leaves out is that of its vertex normals
(they stay the exact normals of the current extraction).  At a fixed seed the direct-
lighting estimate depends on the shading frame (emitter samples are weighted by their
cosine), so finite differences of α see that term too: measured, the α column of J is
within 26 % (relative L2) of central differences, cosine similarity 0.97, while the
texture's amplitude, which reaches the image directly, matches them to float precision.
"""

from __future__ import annotations

import os

import mitsuba as mi
import numpy as np
import pytest

pytest.importorskip("jax")
pytest.importorskip("optimistix")
pytest.importorskip("skimage")

from mi_hypertex import load_file  # noqa: E402
from mi_hypertex.fit import (Objective, fit, l2, multiscale, render_reference,  # noqa: E402
                             resolve)
from mi_hypertex.fit.bridge import _Host, loss_function, residual_function  # noqa: E402
from mi_hypertex.fit.result import Recorder  # noqa: E402

RES = 16


SCENE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                     "scenes", "fit_closeup.xml")


def surface_scene(alpha=0.5, amplitude=1.0, res=RES, spp=4):
    """scenes/fit_closeup.xml: a close-up of a hypertexture_surface with a solid-noise
    albedo, rendered by prb."""
    return load_file(SCENE, {"alpha": alpha, "albedo_amplitude": amplitude, "resx": res,
                             "resy": res, "spp": spp})


@pytest.fixture(scope="module")
def surface_target():
    scene = surface_scene(0.5)
    return render_reference(scene, 64, seed=11, sensor=0)[..., :3]


def _objective(scene, target, names):
    unknowns = resolve(mi.traverse(scene), names)
    return Objective(scene, unknowns, [(scene.sensors()[0], target)], scene.integrator(),
                     4, l2())


def test_bridge_jacobian_matches_finite_differences(surface_target):
    import jax
    import jax.numpy as jnp
    scene = surface_scene(0.4, amplitude=0.8)
    obj = _objective(scene, surface_target, "field.alpha,reflectance.amplitude")
    bounds = [u.bound for u in obj.unknowns]
    u0 = np.array([b.to_u(t) for b, t in zip(bounds, obj.start)])
    host = _Host(obj, bounds, seed=3, recorder=Recorder(["a", "b"], 1))
    m = obj.residual(obj.start, 3).shape[0]
    r = residual_function(host, m, 2)
    J = np.asarray(jax.jacfwd(r)(jnp.asarray(u0)))            # through the custom JVP
    assert host.error is None, host.error
    assert J.shape == (m, 2) and np.all(np.isfinite(J))
    # central differences of the deterministic (fixed-seed) residual, in u
    h = 2e-3
    fd = np.stack([(np.asarray(r(jnp.asarray(u0 + h * e))) -
                    np.asarray(r(jnp.asarray(u0 - h * e)))) / (2 * h)
                   for e in np.eye(2)], axis=1)
    assert np.all(np.linalg.norm(fd, axis=0) > 1e-3)
    rel = np.linalg.norm(J - fd, axis=0) / np.linalg.norm(fd, axis=0)
    cos = np.sum(J * fd, axis=0) / np.linalg.norm(J, axis=0) / np.linalg.norm(fd, axis=0)
    assert rel[1] < 0.01, rel                   # amplitude: exact
    assert rel[0] < 0.4 and cos[0] > 0.9, (rel, cos)   # α: less the normals' term
    # the bridge passes Dr.Jit's Jacobian through unchanged (× dθ/du, × the scale)
    _, J_theta = obj.residual_jacobian(obj.start, 3)
    chain = np.array([b.dtheta_du(x) for b, x in zip(bounds, u0)])
    assert np.allclose(J, J_theta * chain * host.scale, rtol=1e-5, atol=1e-9)
    # reverse mode by transposition: jax.grad of ½|r|² is Jᵀr
    g = np.asarray(jax.grad(lambda u: 0.5 * jnp.sum(r(u) ** 2))(jnp.asarray(u0)))
    r0 = np.asarray(r(jnp.asarray(u0)))
    assert np.allclose(g, J.T @ r0, rtol=1e-6, atol=1e-12)
    # the minimisation bridge (BFGS): jax.grad of L equals the reverse-mode gradient,
    # which equals 2·Jᵀr (forward and reverse mode of Dr.Jit agree)
    f = loss_function(host, 2)
    gf = np.asarray(jax.grad(f)(jnp.asarray(u0)))
    assert np.allclose(gf, 2 * J.T @ r0, rtol=1e-3, atol=1e-9), (gf, 2 * J.T @ r0)


def test_lm_recovers_alpha_on_a_surface_with_prb(surface_target):
    scene = surface_scene(0.25)                                  # 50 % off
    result = fit(scene, surface_target, "field.alpha", optimizer="lm", iterations=10,
                 spp=4)
    alpha = result.values["ball.field.alpha"]
    assert abs(alpha - 0.5) < 0.02 * 0.5, result.values
    assert result.integrator.lower().startswith("prb")
    assert result.iterations <= 10 and result.curve[-1]["loss"] < result.curve[0]["loss"]


def test_bfgs_recovers_alpha_of_a_medium_with_prbvolpath():
    from helpers import medium_scene
    truth = 0.6
    target = render_reference(medium_scene(truth, spp=1024), 1024, seed=99,
                              sensor=0)[..., :3]
    # 32 spp: the fixed-seed loss of a 4-spp delta-tracking render is too rough for the
    # line search (prbvolpath differentiates the expected loss, not the seed's decisions).
    # A fixed-seed L2 loss is biased: E‖I − T‖² = ‖Ī − T‖² + Var I(α), and Var I depends
    # on α, so its minimum sits off the truth by O(1/spp) — measured +1.5 … +4.4 % over
    # seeds 2–5 at 32 spp (+5 % at 16); the unbiased cross estimator of 'lm' removes it.
    result = fit(medium_scene(0.5 * truth), target, "alpha", optimizer="bfgs",
                 iterations=15, spp=32)
    alpha = result.values["container.interior_medium.alpha"]
    assert abs(alpha - truth) < 0.06 * truth, result.values
    assert "PRBVolpath" in result.integrator


def test_coarse_to_fine_stages_run(surface_target):
    result = fit(surface_scene(0.4), surface_target, "field.alpha", optimizer="gauss-newton",
                 iterations=2, loss=multiscale(3), coarse_to_fine=2)
    assert [s["loss"] for s in result.stages] == ["multiscale-l2(levels 2..2)",
                                                  "multiscale-l2"]
    assert result.iterations == 2
    assert abs(result.values["ball.field.alpha"] - 0.5) < abs(0.4 - 0.5)
