"""Error bars and the identifiability report of the fit (issue 12), on problems with
closed-form answers and no renders (NumPy only, a few seconds).

* Coverage: a linear model image f(θ) = Xθ "rendered" with heavy-tailed Monte Carlo
  noise whose Jacobian noise is correlated with the image's own (as a tangent shares
  its primal's paths), a noisy target, the fit's own Levenberg–Marquardt and its error
  bars from K independent pairs at the result (its end point as it is, and polished by
  the pairs' mean step): over independent replications the true error is within one
  reported SE about 68 % of the time and within two about 95 % (measured: 76 % / 98 %
  unpolished, 72 % / 98 % polished — slightly conservative, by construction); the same
  from the last iteration's own K sub-pairs, without renders after the fit (80 % / 97 %).
* Identifiability: two parameters that enter only as a product (a·b) are reported by
  name, from two renders (the start check) and from K pairs (the result); a
  well-posed problem with the same noise is not.
"""

from __future__ import annotations

import numpy as np
import pytest

from mi_hypertex.fit import FitError, fit
from mi_hypertex.fit.fit import _error_bars
from mi_hypertex.fit.gauss_newton import identifiability, normal_equations, \
    pair_estimate, run_gauss_newton
from mi_hypertex.fit.params import Bound
from mi_hypertex.fit.result import Recorder

M = 400          # "pixels"


class LinearRenders:
    """r(θ; seed) = Xθ + ε_seed − y and J(seed) = X + E_seed: ε heavy-tailed (Student t,
    5 dof) with variance σ²/spp, E = ρ·ε·X/σ + independent noise (correlated with ε)."""

    def __init__(self, X, y, sigma=0.3, rho=2.0, eta=0.5, base_seed=0):
        self.X, self.y = X, y
        self.sigma, self.rho, self.eta = sigma, rho, eta
        self.spp = 4
        self.base = base_seed

    def _noise(self, seed):
        rng = np.random.default_rng([self.base, int(seed) & 0xFFFFFFFF, self.spp])
        t = rng.standard_t(5, size=M) / np.sqrt(5.0 / 3.0)          # unit variance
        eps = self.sigma * t / np.sqrt(self.spp)
        E = (self.rho * eps[:, None] / self.sigma) * self.X * 0.1 + \
            self.eta * rng.normal(size=self.X.shape) / np.sqrt(self.spp) * 0.1
        return eps, E

    def residual(self, theta, seed):
        eps, _ = self._noise(seed)
        return self.X @ theta + eps - self.y

    def residual_jacobian(self, theta, seed):
        eps, E = self._noise(seed)
        return self.X @ theta + eps - self.y, self.X + E


def _problem(rng):
    x = np.linspace(-1, 1, M)
    X = np.stack([1.0 + 0.5 * x, np.cos(3 * x) + 0.3 * x], axis=1) * 0.1
    truth = np.array([0.7, -0.4])
    y = X @ truth + 0.3 / np.sqrt(64) * rng.normal(size=M)      # the target: 64 spp
    return X, y, truth


def _fit_once(seed, polish):
    rng = np.random.default_rng(1000 + seed)
    X, y, truth = _problem(rng)
    obj = LinearRenders(X, y, base_seed=seed)
    bounds = [Bound(), Bound()]
    u0 = truth + np.array([0.5, 0.4])
    rec = Recorder(["a", "b"], 30)
    u, info = run_gauss_newton(obj, u0, bounds, rec, iterations=30, spp=4, max_spp=16,
                               seed=seed, pairs=4 if polish == "own" else 0)
    if polish == "own":
        # the last iteration's own 4 sub-pairs at 4 spp: no renders after the fit
        assert info.pairs == (4, 4) and info.log[-1]["subpairs"] == 4, info.message
        return u, np.sqrt(np.diag(info.cov_u)), truth, []
    # the OLS optimum for this target: what the fit can reach (the target's noise is
    # part of the error bars, so the truth is the reference)
    u, cov, weak, cost = _error_bars(obj, u, bounds, seed, 4, 4, ["a", "b"], polish)
    return u, np.sqrt(np.diag(cov)), truth, weak


@pytest.mark.parametrize("polish", [False, True, "own"])
def test_error_bars_cover_the_true_error_about_two_thirds_of_the_time(polish):
    within1 = within2 = total = 0
    for k in range(120):
        u, se, truth, weak = _fit_once(k, polish)
        assert np.all(se > 0) and np.all(np.isfinite(se))
        err = np.abs(u - truth)
        within1 += int(np.sum(err <= se))
        within2 += int(np.sum(err <= 2 * se))
        total += len(u)
    f1, f2 = within1 / total, within2 / total
    print(f"coverage: 1 SE {f1:.3f}, 2 SE {f2:.3f}")
    # 240 pairs: a binomial sd of 3 %; one SE should hold 68 %, two 95 %: errors bars
    # 1.5× too small (what the last step's blocks gave) would give ≈ 50 % and 82 %
    assert 0.58 <= f1 <= 0.85, (f1, f2)
    assert f2 >= 0.89, (f1, f2)


def _pairs(columns, K=4, spp=16, seed=0):
    """K independent pairs of noisy Jacobians of the given exact columns (m×n) and
    residuals at an optimum (zero-mean)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(K):
        one = []
        for _ in range(2):
            J = columns + 0.3 * rng.normal(size=columns.shape) / np.sqrt(spp) * \
                np.abs(columns).mean(axis=0)
            r = 0.05 * rng.normal(size=columns.shape[0]) / np.sqrt(spp)
            one.append((r, J))
        (ra, Ja), (rb, Jb) = one
        out.append(normal_equations(ra, Ja, rb, Jb))
    return out


def _columns(product: bool):
    x = np.linspace(0.0, 1.0, 3 * 300)
    img_a, img_c = np.exp(-3 * x), np.sin(5 * x) + 1.2
    a, b = 0.8, 1.5
    if product:         # f = a·b·img_a + c·img_c: ∂f/∂a = b·img_a, ∂f/∂b = a·img_a
        return np.stack([b * img_a, a * img_a, img_c], axis=1)
    return np.stack([img_a, x * x, img_c], axis=1)


def test_a_product_of_two_parameters_is_reported_by_name():
    names = ["a", "b", "c"]
    nes = _pairs(_columns(True))
    early = identifiability(nes[0].modes(), names, early=True)  # two renders: blocks
    start = identifiability(nes[0].modes(), names)
    result = identifiability(pair_estimate(nes).modes, names)  # K pairs
    for found in (early, start, result):
        assert len(found) == 1, found
        assert set(found[0]["names"]) == {"a", "b"}, found
        w = found[0]["directions"][0]["weights"]
        # the undetermined direction: a up, b down (a·b unchanged), scaled units
        assert w["a"] * w["b"] < 0 and abs(abs(w["a"]) - abs(w["b"])) < 0.1, w
        assert "a and b are determined only as a combination" in found[0]["message"]
        assert "fix one of them or add a view" in found[0]["message"]


def test_a_well_posed_problem_is_not_reported():
    names = ["a", "b", "c"]
    nes = _pairs(_columns(False))
    assert identifiability(nes[0].modes(), names) == []
    assert identifiability(nes[0].modes(), names, early=True) == []
    assert identifiability(pair_estimate(nes).modes, names) == []


def test_a_clearly_negative_curvature_is_noise_not_a_degeneracy():
    v = np.array([1.0, 0.0])
    modes = [(-2.3, 1.0, v), (1.9, 0.1, v[::-1])]
    assert identifiability(modes, ["a", "b"], early=True) == []
    found = identifiability([(0.01, 0.005, v), (1.9, 0.1, v[::-1])], ["a", "b"], early=True)
    assert len(found) == 1 and "a" in found[0]["names"]      # 0.01 ± 0.005: reported


@pytest.mark.parametrize("kw, match", [({"error_bars": 1}, "error_bars"),
                                       ({"error_bars": 2.5}, "error_bars"),
                                       ({"error_spp": 0}, "error_spp"),
                                       ({"budget_clock": "cpu"}, "budget_clock"),
                                       ({"precision": 0}, "precision"),
                                       ({"precision": 1.5}, "precision"),
                                       ({"end_polish": "no"}, "end_polish")])
def test_new_options_are_validated(kw, match):
    with pytest.raises(FitError, match=match):
        fit(None, None, "alpha", **kw)


class _CountedRenders(LinearRenders):
    """LinearRenders whose renders cost spp units (a Jacobian 3 per spp: a primal and
    two tangents), counted on a clock the budget runs on: the budget's arithmetic is
    tested without timings."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.cost = 0.0

    def residual(self, theta, seed):
        self.cost += self.spp
        return super().residual(theta, seed)

    def residual_jacobian(self, theta, seed):
        self.cost += 3 * self.spp
        return super().residual_jacobian(theta, seed)


class _CostClock(Recorder):
    def __init__(self, obj):
        super().__init__(["a", "b"], 30)
        self.obj = obj

    @property
    def elapsed(self):
        return self.obj.cost


@pytest.mark.parametrize("budget", [150, 300, 700, 1500])
def test_the_budget_holds_the_whole_fit_and_its_own_error_bars(budget):
    rng = np.random.default_rng(7)
    X, y, truth = _problem(rng)
    obj = _CountedRenders(X, y, base_seed=3)
    rec = _CostClock(obj)
    u, info = run_gauss_newton(obj, truth + np.array([0.5, 0.4]), [Bound(), Bound()], rec,
                               iterations=30, spp=4, max_spp=64, seed=3, pairs=4,
                               time_budget=budget,
                               reserve=lambda spp: 8 * max(spp // 4, 4))
    # the fit's last loss evaluation at its final spp, as fit() does
    obj.spp = info.spp
    obj.residual(u, 99)
    if info.pairs is None:          # the error bars still to render: 4 pairs
        obj.spp = max(info.spp // 4, 4)
        for k in range(8):
            obj.residual_jacobian(u, 1000 + k)
    assert obj.cost <= budget, (obj.cost, info.message, [e["spp"] for e in info.log])
    assert np.all(np.isfinite(info.cov_u)) and np.all(np.diag(info.cov_u) > 0)
    if budget >= 300:               # room for a split iteration: no renders after it
        assert info.pairs is not None and info.pairs[0] == 4, info.message


def test_a_pair_that_did_not_step_is_one_of_the_next_iterations_sub_pairs():
    rng = np.random.default_rng(8)
    X, y, truth = _problem(rng)
    obj = _CountedRenders(X, y, base_seed=4)
    u, info = run_gauss_newton(obj, truth + np.array([0.05, 0.04]), [Bound(), Bound()],
                               Recorder(["a", "b"], 30), iterations=30, spp=4,
                               max_spp=64, seed=4, pairs=4)
    grown = [k for k, e in enumerate(info.log[:-1]) if "spp ->" in e.get("event", "")]
    assert grown, [e.get("event") for e in info.log]
    for k in grown:
        nxt = info.log[k + 1]
        # the next iteration renders K − 1 of its K sub-pairs: 2·spp·3/4 spp
        assert nxt["spp"] == 4 * info.log[k]["spp"] and nxt["subpairs"] == 4
        assert nxt["rendered_spp"] == 2 * nxt["spp"] * 3 // 4, nxt


def test_precision_stops_once_every_error_bar_is_small_enough():
    # the same problem to the noise floor of 64 spp, and with precision: the precise
    # stop comes sooner, at an end point whose every SE is below precision·|θ|
    rng = np.random.default_rng(9)
    X, y, truth = _problem(rng)
    runs = {}
    for precision in (None, 0.1):
        obj = _CountedRenders(X, y, base_seed=5)
        u, info = run_gauss_newton(obj, truth + np.array([0.5, 0.4]), [Bound(), Bound()],
                                   Recorder(["a", "b"], 30), iterations=30, spp=4,
                                   max_spp=64, seed=5, pairs=4, precision=precision)
        runs[precision] = (u, info, obj.cost)
    u, info, cost = runs[0.1]
    assert info.log[-1]["event"].startswith("precise enough"), info.message
    se = np.sqrt(np.diag(info.cov_u))
    assert np.all(se <= 0.1 * np.abs(u)) and info.pairs is not None
    assert cost < runs[None][2], (cost, runs[None][2])
    assert runs[None][1].log[-1]["event"].startswith("converged")
    assert info.converged and runs[None][1].converged


def test_a_fit_stopped_by_its_budget_says_it_did_not_converge():
    # stopped early, its error bars are the last step's noise: the result says so
    rng = np.random.default_rng(7)
    X, y, truth = _problem(rng)
    obj = _CountedRenders(X, y, base_seed=3)
    u, info = run_gauss_newton(obj, truth + np.array([0.5, 0.4]), [Bound(), Bound()],
                               _CostClock(obj), iterations=30, spp=4, max_spp=64, seed=3,
                               pairs=4, time_budget=150)
    assert info.message.startswith("stopped by the time budget"), info.message
    assert info.converged is False
    from mi_hypertex.fit.result import FitResult
    res = FitResult(optimizer="lm", integrator="x", loss_name="l2", spp=4, names=["a"],
                    start={"a": 0.0}, values={"a": 1.0}, loss=0.0, iterations=3,
                    evaluations=3, seconds=1.0, errors={"a": 0.1}, converged=False)
    assert "not converged" in res.table()[-1]
    res.converged = True
    assert all("not converged" not in line for line in res.table())
