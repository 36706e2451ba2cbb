"""fit()'s default spp plan (mi_hypertex.fit.fit.plan_spp / plan_choice, issue 12):
max_spp and the Jacobians' spp cap chosen from one pair's measured noise at the start.

* what the pair measures, on a synthetic linear model with known noise: R₁ (the
  Jacobian's per-pixel variance over its signal, at one spp) and C₀ (the gradient's
  noise at the optimum) against their closed forms — also where the Jacobian's noise
  is correlated with the residual's (as a tangent's with its primal's);
* the choice: the cap makes R₁/(K·cap) about PLAN_R, none where that reaches max_spp/K,
  at least spp; max_spp the smallest of 16, 64, 256·spp whose predicted relative SEs are
  within the precision;
* the plan through fit(): reproducible from the seed, given values kept, bad values
  refused by name.
"""

from __future__ import annotations

import numpy as np
import pytest

from mi_hypertex.fit import FitError, fit, render_reference
from mi_hypertex.fit.fit import PLAN_R, _plan_terms, plan_choice, plan_spp
from mi_hypertex.fit.gauss_newton import normal_equations
from mi_hypertex.fit.params import Bound

M = 3000


class _Linear:
    """r = Xθ + ε − y, J = X + E: ε sd ``rn``/√spp per entry, E sd ``jn``·|X|/√spp per
    column, plus ``corr``·ε·X (the tangent's noise correlated with its primal's)."""

    def __init__(self, jn=(2.0, 0.5), rn=0.3, corr=0.0):
        x = np.linspace(-1, 1, M)
        self.X = np.stack([1.0 + 0.5 * x, np.cos(3 * x)], axis=1) * 0.1
        self.y = self.X @ np.array([0.7, -0.4])
        self.jn, self.rn, self.corr, self.spp = np.array(jn), rn, corr, 4

    def _noise(self, seed):
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, self.spp])
        s = 1.0 / np.sqrt(self.spp)
        eps = self.rn * s * rng.normal(size=M)
        E = s * rng.normal(size=self.X.shape) * self.jn * np.abs(self.X).mean(axis=0) + \
            self.corr * eps[:, None] * self.X
        return eps, E

    def residual(self, theta, seed):
        return self.X @ theta + self._noise(seed)[0] - self.y

    def residual_jacobian(self, theta, seed):
        eps, E = self._noise(seed)
        return self.X @ theta + eps - self.y, self.X + E

    def exact_R1(self):
        var = (self.jn * np.abs(self.X).mean(axis=0)) ** 2 * M + \
            self.corr ** 2 * self.rn ** 2 * (self.X ** 2).sum(axis=0)
        return var / (self.X ** 2).sum(axis=0)

    def exact_C0(self, spp):
        # Var(Xᵀd), d = ½(ε_c − ε_d): rn²/(2·spp) per entry
        return self.X.T @ self.X * self.rn ** 2 / (2 * spp)


@pytest.mark.parametrize("corr", [0.0, 3.0])
def test_the_pair_measures_R_and_the_optimums_gradient_noise(corr):
    """Mean over 40 seeds within 10 % of the closed forms (far from the optimum:
    C₀ is the noise the gradient will have there, not here)."""
    model = _Linear(corr=corr)
    theta = np.array([1.5, 0.3])
    Rs, Cs = [], []
    for s in range(40):
        ra, Ja = model.residual_jacobian(theta, 4 * s)
        rb, Jb = model.residual_jacobian(theta, 4 * s + 1)
        rc, rd = model.residual(theta, 4 * s + 2), model.residual(theta, 4 * s + 3)
        R, C0, _ = _plan_terms(ra, Ja, rb, Jb, rc, rd)
        Rs.append(R * model.spp)
        Cs.append(C0)
    np.testing.assert_allclose(np.mean(Rs, axis=0), model.exact_R1(), rtol=0.1)
    np.testing.assert_allclose(np.diag(np.mean(Cs, axis=0)),
                               np.diag(model.exact_C0(model.spp)), rtol=0.1)


def test_one_home_for_R1_serves_the_plans_pair_and_the_floors_K_renders():
    """gauss_newton.jacobian_noise_ratio: for K = 2 bit for bit the plan's old pair
    expression ½Σ(J_a − J_b)²/ΣJ_aJ_b (a rounding change could flip plan_choice's
    power-of-two cap) and what _plan_terms returns; the general K form agrees with it
    to rounding at K = 2; for K > 2 bit for bit precision_floor's old
    ΣVar/(ΣJ̄² − ΣVar/K) (× spp), and its mean over seeds within 10 % of the closed
    form; fewer than 2 Jacobians refused."""
    from mi_hypertex.fit.gauss_newton import jacobian_noise_ratio
    from mi_hypertex.fit.objective import precision_floor
    model = _Linear(corr=3.0)
    theta = np.array([1.5, 0.3])
    ra, Ja = model.residual_jacobian(theta, 11)
    rb, Jb = model.residual_jacobian(theta, 12)
    rc, rd = model.residual(theta, 13), model.residual(theta, 14)
    var = 0.5 * np.square(Ja - Jb).sum(axis=0)
    sig = (Ja * Jb).sum(axis=0)
    old_pair = np.where(sig > 0.0, var / np.maximum(sig, 1e-300), np.inf)
    assert np.array_equal(jacobian_noise_ratio((Ja, Jb)), old_pair)
    assert np.array_equal(_plan_terms(ra, Ja, rb, Jb, rc, rd)[0], old_pair)
    Js = np.stack([Ja, Jb])
    v = Js.var(axis=0, ddof=1).sum(axis=0)
    general = v / ((Js.mean(axis=0) ** 2).sum(axis=0) - v / 2)
    np.testing.assert_allclose(general, old_pair, rtol=1e-12)

    def old_floor(Js, s):
        v = Js.var(axis=0, ddof=1).sum(axis=0)
        sg = (Js.mean(axis=0) ** 2).sum(axis=0) - v / len(Js)
        return np.where(sg > 0, s * v / np.maximum(sg, 1e-300), np.inf)
    R1s = []
    for seed in range(20):
        Js = np.array([model.residual_jacobian(theta, 100 * seed + k)[1] for k in range(6)])
        got = jacobian_noise_ratio(Js, model.spp)
        assert np.array_equal(got, old_floor(Js, model.spp))
        R1s.append(got)
    np.testing.assert_allclose(np.mean(R1s, axis=0), model.exact_R1(), rtol=0.1)
    out = precision_floor(model, theta, renders=6, target_spp=512, seed=3)
    from mi_hypertex.fit.gauss_newton import tea
    Js = np.array([model.residual_jacobian(theta, tea(3, 9100 + k))[1] for k in range(6)])
    assert out["R1"] == old_floor(Js, model.spp).tolist()
    with pytest.raises(FitError, match="2 Jacobians"):
        jacobian_noise_ratio([Ja])


def _choice(R1, se_at_s0, spp=4, K=4, precision=0.01, **kw):
    """plan_choice on a diagonal problem whose relative SE at s₀ = spp is ``se_at_s0``
    (uncapped Jacobians' inflation aside)."""
    n = len(R1)
    A = np.eye(n)
    C0 = np.diag(np.square(se_at_s0))
    return plan_choice(np.array(R1, float), C0, A, spp, spp, np.ones(n), K, n,
                       precision, **kw)


def test_the_cap_follows_the_jacobians_noise():
    # R₁/(K·cap) ≈ PLAN_R, a power of two per render: R₁ = 16 → K·cap = 64 → cap 16
    # (max_spp 256: 64 per render)
    S, cap, _ = _choice([16.0, 1.0], [0.01, 0.01], lo=64, hi=64)
    assert cap == round(16.0 / PLAN_R / 4) == 16 and S == 256, (S, cap)
    # … at max_spp 64 that is the residual's own 16 per render: no cap
    assert _choice([16.0, 1.0], [0.01, 0.01], lo=16, hi=16)[1] is None
    # an almost noise-free Jacobian (emission): the cap is the start spp
    assert _choice([0.2], [0.01])[1] == 4
    # a Jacobian too noisy to cap below the residual's spp per render: none
    assert _choice([400.0], [0.01])[1] is None
    # a dead column (R infinite): no cap
    assert _choice([np.inf, 1.0], [0.01, 0.01])[1] is None


def test_max_spp_is_the_first_that_reaches_the_precision():
    # relative SE at 4 spp 8 % → at S: 0.08·√(4/S)·√(1 + R₁/S_J)
    for se0, want in ((0.02, 64), (0.06, 256), (0.15, 1024), (0.5, 1024)):
        S, cap, se = _choice([0.01], [se0])
        assert S == want, (se0, S)
        if want < 1024:
            assert se[0] <= 0.01
    # the predicted SE carries the capped Jacobians' noise: (1 + R₁/S_J)
    _, cap, se = _choice([4.0], [0.02], lo=16, hi=16)
    SJ = 4 * cap
    np.testing.assert_allclose(se[0], 0.02 * np.sqrt(4 / 64) * np.sqrt(1 + 4.0 / SJ))


def test_plan_spp_is_reproducible_and_keeps_given_values():
    model = _Linear()
    theta = np.array([1.5, 0.3])
    bounds = [Bound(), Bound()]
    a = plan_spp(model, theta, bounds, 4, 7, 4, 2)
    b = plan_spp(model, theta, bounds, 4, 7, 4, 2)
    a.cpu_seconds = b.cpu_seconds = 0.0
    assert a == b
    c = plan_spp(model, theta, bounds, 4, 7, 4, 2, max_spp=32, jacobian_spp=8)
    assert (c.max_spp, c.jacobian_spp) == (32, 8)
    assert c.R == a.R


@pytest.mark.parametrize("kw, match", [({"max_spp": 2.5}, "max_spp"),
                                       ({"max_spp": 0}, "max_spp"),
                                       ({"max_spp": "auto"}, "max_spp"),
                                       ({"jacobian_spp": 4.5}, "jacobian_spp"),
                                       ({"jacobian_spp": -1}, "jacobian_spp")])
def test_bad_spp_options_are_refused_by_name(kw, match):
    with pytest.raises(FitError, match=match):
        fit(None, None, "alpha", **kw)


def test_a_direction_the_start_cannot_measure_predicts_a_large_error():
    """Two nearly collinear columns and noisy Jacobians: the pair's curvature at its lower
    confidence bound has, in the weak direction, no more than the exact curvature (in 19
    of 20 seeds or more), so the plan does not promise a precision it cannot see (the
    regularised curvature, which adds the eigenvalue's SE, promised 6× too much on the
    fuzzy ball's α–density valley)."""
    model = _Linear(jn=(3.0, 3.0))
    model.X[:, 1] = model.X[:, 0] * (1.0 + 0.2 * np.linspace(-1, 1, M))
    exact = np.linalg.eigvalsh(model.X.T @ model.X)[0]
    theta = np.array([1.5, 0.3])
    ok = old = 0
    for s in range(20):
        ra, Ja = model.residual_jacobian(theta, 4 * s)
        rb, Jb = model.residual_jacobian(theta, 4 * s + 1)
        rc, rd = model.residual(theta, 4 * s + 2), model.residual(theta, 4 * s + 3)
        _, _, Mlow = _plan_terms(ra, Ja, rb, Jb, rc, rd)
        ok += np.linalg.eigvalsh(Mlow)[0] <= exact
        old += np.linalg.eigvalsh(normal_equations(ra, Ja, rb, Jb).curvature())[0] <= exact
    assert ok >= 19, ok
    assert old <= 2, old          # the regularised curvature: what failed


def test_the_plans_renders_count_in_the_time_budget_and_the_curve(monkeypatch):
    # the plan is part of the fit: its time is on the budget's clock (started after it,
    # a 105 s headline fit ended 4 % past its budget) — a plan made 1.5 CPU s slower
    # shows in the first iterate's time and leaves a 1.2 s budget no room for a step
    import importlib
    import time

    from helpers import ortho_scene, sphere_medium
    fit_module = importlib.import_module("mi_hypertex.fit.fit")

    real = fit_module.plan_spp

    def slow_plan(*a, **kw):
        plan = real(*a, **kw)
        c0 = time.process_time()
        while time.process_time() - c0 < 1.5:
            pass
        return plan

    monkeypatch.setattr(fit_module, "plan_spp", slow_plan)

    def scene(alpha):
        medium = sphere_medium(profile="linear", density=6.0, albedo=0.7, alpha=alpha,
                               perturbation={"type": "noise", "frequency": 1.5,
                                             "fractal": "fbm", "octaves": 2, "seed": 5})
        return ortho_scene(medium, res=8, spp=4, integrator="hypertexture_volpath",
                           max_depth=2, emitter=0.8)

    s = scene(0.6)
    target = render_reference(s, 64, seed=5, sensor=0)[..., :3]
    r = fit(scene(0.45), target, "alpha", budget_clock="process", iterations=3)
    assert r.spp_plan is not None
    assert r.curve[0]["cpu_seconds"] >= 1.5, r.curve[0]
    r = fit(scene(0.45), target, "alpha", budget_clock="process", time_budget=1.2,
            iterations=3)
    assert "budget" in r.message and r.converged is False, r.message
