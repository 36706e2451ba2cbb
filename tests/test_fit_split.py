"""Residuals at more samples than their Jacobians (``fit(jacobian_spp=…)``,
mi_hypertex.fit.split_spp) on the absorbing slab of test_fit_unbiased.py, whose expected
image and Jacobian are closed forms: I = Le·exp(−2hσ), ∂I/∂σ = −2h·I, ∂I/∂Le = I/Le.

* the residual of ``residual_jacobian(θ, s)`` is the objective's ``residual(θ, s)`` at
  the fit's spp (common random numbers for the step test), the Jacobian is rendered at
  the cap and the wrapped objective's spp is left as it was;
* the split normal equations stay unbiased: over independent seed pairs, A averages to
  J̄ᵀJ̄ and the Gauss–Newton step for σ to the exact step (within 4 standard errors);
* a Gauss–Newton fit of σ with the split recovers the truth within its reported error.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

from helpers import jacobian_pairs, ortho_scene
from mi_hypertex.fit import FitError, Objective, fit, l2, resolve
from mi_hypertex.fit.gauss_newton import tea
from mi_hypertex.fit.split_spp import SplitSpp

RES, HW, SIGMA, LE, SIGMA_TARGET = 16, 1.6, 0.2, 1.0, 0.4
REPS = 16


def slab(sigma=SIGMA):
    medium = {"type": "homogeneous", "sigma_t": sigma, "albedo": 0.0}
    return ortho_scene(medium, res=RES, spp=1, half_width=HW,
                       integrator="hypertexture_volpath", max_depth=4, emitter=LE)


def expected(sigma):
    T = np.exp(-2 * HW * sigma)
    return LE * T, np.array([-2 * HW * LE * T, T])


def objective(names="sigma_t,radiance", spp=4):
    scene = slab()
    target = np.full((RES, RES, 3), expected(SIGMA_TARGET)[0])
    return Objective(scene, resolve(mi.traverse(scene), names),
                     [(scene.sensors()[0], target)], scene.integrator(), spp, l2())


class _Recording:
    """A stand-in objective that records the spp of each call."""

    def __init__(self):
        self.spp, self.calls = 4, []

    def residual(self, theta, seed):
        self.calls.append(("r", self.spp, seed))
        return np.full(3, float(self.spp))

    def residual_jacobian(self, theta, seed):
        self.calls.append(("J", self.spp, seed))
        return np.zeros(3), np.full((3, 1), float(self.spp))


def test_jacobian_at_the_cap_residual_at_the_schedule():
    inner = _Recording()
    split = SplitSpp(inner, 4)
    split.spp = 16                              # what the spp schedule does
    r, J = split.residual_jacobian(np.zeros(1), 7)
    # the residual: one render at 16 spp (a new spp compiles no kernel:
    # test_fit_spp_kernels.py), the Jacobian at the cap from a seed of its own
    assert [(k, spp) for k, spp, _ in inner.calls] == [("r", 16), ("J", 4)]
    seeds = [seed for _, _, seed in inner.calls]
    assert seeds[0] == 7 and seeds[1] != 7
    assert r.tolist() == [16.0] * 3 and J.ravel().tolist() == [4.0] * 3
    assert inner.spp == 16 and split.spp == 16
    inner.calls.clear()
    split.spp = 2              # under the cap: the Jacobian's own primal is the residual
    split.residual_jacobian(np.zeros(1), 8)
    assert inner.calls == [("J", 2, 8)]


def test_residual_is_the_objectives_at_the_same_seed():
    obj = objective(spp=4)
    r, J = SplitSpp(obj, 4).residual_jacobian(obj.start, tea(3, 1))
    again = objective(spp=4).residual(obj.start, tea(3, 1))       # a fresh one
    assert np.array_equal(r, again)
    assert J.shape == (len(r), 2) and np.all(np.isfinite(J))
    split = SplitSpp(obj, 1)                    # J at 1 spp, r the same render
    assert np.array_equal(split.residual_jacobian(obj.start, tea(3, 2))[0],
                          split.residual(obj.start, tea(3, 2)))
    split = SplitSpp(obj, 8)                    # under the cap: one render, the same r
    r8, J8 = split.residual_jacobian(obj.start, tea(3, 4))
    assert np.array_equal(r8, split.residual(obj.start, tea(3, 4)))
    assert np.array_equal(J8, obj.residual_jacobian(obj.start, tea(3, 4))[1])


@pytest.fixture(scope="module")
def split_samples():
    obj = objective(spp=4)
    split = SplitSpp(obj, 1)
    out = []
    for _, _, _, ne in jacobian_pairs(split, obj.start, 11, REPS):
        out.append((ne.A, -ne.g[0] / ne.A[0, 0]))
    return out


def test_split_normal_equations_stay_unbiased(split_samples):
    img, j = expected(SIGMA)
    A = np.array([s[0] for s in split_samples])
    se = A.std(axis=0, ddof=1) / np.sqrt(REPS)
    A_true = np.outer(j, j)
    for i, k in ((0, 0), (0, 1), (1, 1)):
        assert abs(A[:, i, k].mean() - A_true[i, k]) < 4 * se[i, k], (i, k)
    steps = np.array([s[1] for s in split_samples])
    exact = -(img - expected(SIGMA_TARGET)[0]) / j[0]
    s_se = steps.std(ddof=1) / np.sqrt(REPS)
    assert abs(steps.mean() - exact) < 4 * s_se + 0.01 * abs(exact), \
        (steps.mean(), exact, s_se)


def test_fit_with_jacobian_spp_recovers_sigma():
    scene = slab()
    target = np.full((RES, RES, 3), expected(SIGMA_TARGET)[0])
    r = fit(scene, target, "sigma_t", optimizer="lm", spp=4, max_spp=16,
            jacobian_spp=2, iterations=12, seed=3)
    value, err = r.values[r.names[0]], r.errors[r.names[0]]
    assert err > 0 and np.isfinite(value)
    assert abs(value - SIGMA_TARGET) < max(4 * err, 0.01), (value, err)


def test_jacobian_spp_must_be_positive():
    with pytest.raises(FitError, match="jacobian_spp"):
        fit(slab(), np.zeros((RES, RES, 3)), "sigma_t", jacobian_spp=0)
