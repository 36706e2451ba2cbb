"""Unbiased normal equations (issue 12 §1) on a problem with a closed form.

An orthographic camera looks through an absorbing slab (Mitsuba's ``homogeneous``
medium, albedo 0, in a cube of half width h) at a constant environment of radiance Le:
every pixel's expected value is I = Le·exp(−2hσ), so the Jacobian in (σ, Le) is known
exactly, J̄ = (−2h·Le·e^{−2hσ}, e^{−2hσ}) per residual entry.  ``hypertexture_volpath``
renders it with its forward mode (a Bernoulli estimator: Le on escape, 0 on absorption;
its σ-tangent is −2h·Le on escape), so the per-entry variance of a Jacobian column is
known too: Var = (2h·Le)²·T(1 − T) at 1 spp.

Over independent seeds, the cross estimator ½(J_aᵀJ_b + J_bᵀJ_a) must average to J̄ᵀJ̄,
the one-render J_aᵀJ_a to J̄ᵀJ̄ + Var (the bias the README used to document); the
Gauss–Newton step from the cross estimator must average to the exact step, the
one-render step must not (here it overshoots by 50 %).  Power guard: the naive bias is asserted to be many
standard errors of the cross estimator, so the test could see a biased estimator.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

from helpers import jacobian_pairs, ortho_scene
from mi_hypertex.fit import Objective, l2, resolve

RES, HW, SIGMA, LE = 16, 1.6, 0.2, 1.0
REPS = 16
SIGMA_TARGET = 0.4


def slab(sigma=SIGMA, le=LE):
    medium = {"type": "homogeneous", "sigma_t": sigma, "albedo": 0.0}
    return ortho_scene(medium, res=RES, spp=1, half_width=HW,
                       integrator="hypertexture_volpath", max_depth=4, emitter=le)


def expected(sigma, le):
    T = np.exp(-2 * HW * sigma)
    return le * T, np.array([-2 * HW * le * T, T])


@pytest.fixture(scope="module")
def samples():
    """(A_cross, A_naive, step_cross, step_naive) per repetition; σ alone for the step,
    target the exact image of σ* = SIGMA_TARGET."""
    scene = slab()
    truth_img, _ = expected(SIGMA_TARGET, LE)
    target = np.full((RES, RES, 3), truth_img)
    params = mi.traverse(scene)
    both = Objective(scene, resolve(params, "sigma_t,radiance"),
                     [(scene.sensors()[0], target)], scene.integrator(), 1, l2())
    out = []
    for ra, Ja, _, ne in jacobian_pairs(both, both.start, 7, REPS):
        naive = Ja.T @ Ja
        # the 1-parameter step (σ): columns 0 of the same renders
        s_cross = -ne.g[0] / ne.A[0, 0]
        s_naive = -(Ja[:, 0] @ ra) / (Ja[:, 0] @ Ja[:, 0])
        out.append((ne.A, naive, s_cross, s_naive))
    return out


def test_resolves_short_names():
    keys = [u.key for u in resolve(mi.traverse(slab()), "sigma_t,radiance")]
    assert keys[0].endswith("interior_medium.sigma_t.value.value") and keys[1].endswith("radiance.value")


def test_cross_jtj_is_unbiased_naive_is_not(samples):
    _, j = expected(SIGMA, LE)
    A_true = np.outer(j, j)                       # l2 residuals carry 1/sqrt(entries)
    T = np.exp(-2 * HW * SIGMA)
    var = np.array([(2 * HW * LE) ** 2, 1.0]) * T * (1 - T)    # per entry, 1 spp
    cross = np.array([s[0] for s in samples])
    naive = np.array([s[1] for s in samples])
    se = cross.std(axis=0, ddof=1) / np.sqrt(REPS)
    for i, jj in ((0, 0), (0, 1), (1, 1)):
        z = (cross[:, i, jj].mean() - A_true[i, jj]) / se[i, jj]
        assert abs(z) < 4.0, (i, jj, cross[:, i, jj].mean(), A_true[i, jj], se[i, jj])
    for i in range(2):
        bias = var[i]                                            # E[JᵀJ] − J̄ᵀJ̄
        assert bias > 10 * se[i, i]                              # power guard
        got = naive[:, i, i].mean() - A_true[i, i]
        assert got == pytest.approx(bias, rel=0.15), (i, got, bias)


def test_gauss_newton_step_is_unbiased_naive_is_not(samples):
    img, j = expected(SIGMA, LE)
    truth_img, _ = expected(SIGMA_TARGET, LE)
    exact = -(img - truth_img) / j[0]             # GN step for σ, all entries alike
    cross = np.array([s[2] for s in samples])
    naive = np.array([s[3] for s in samples])
    se = cross.std(ddof=1) / np.sqrt(REPS)
    assert abs(cross.mean() - exact) < 4 * se + 0.01 * abs(exact), (cross.mean(), exact, se)
    # the one-render step: at 1 spp each entry is Le·[escape] and its σ-tangent
    # −2h·Le·[escape], so J_a = −2h·I_a exactly and the naive step is the constant
    # (1 − I*/Le)/(2h) — too long here (J_aᵀr_a correlates the tangent with its primal)
    naive_expected = (1 - truth_img / LE) / (2 * HW)
    assert abs(naive_expected - exact) > 8 * se                     # power guard
    assert naive.mean() == pytest.approx(naive_expected, rel=0.02)
    assert abs(naive.mean() - exact) > 8 * se
