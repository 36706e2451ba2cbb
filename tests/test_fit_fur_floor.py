"""The precision floor a target's render noise leaves a fit (fit.objective.precision_floor,
floor_covariance): on a linear model with Gaussian pixel noise and noisy Jacobians the
closed form is A⁻¹Jᵀdiag(σ²/T)JA⁻¹, A = JᵀJ; the estimate from a few noisy renders
must match it, where the plain mean-Jacobian sandwich (no bias correction) does not."""

import numpy as np
import pytest

from mi_hypertex.fit.objective import FitError, floor_covariance, precision_floor


class LinearRenders:
    """r(θ) = J(θ − θ*) + σ·z/√spp per pixel; its Jacobian renders J + τ·z'/√spp."""

    def __init__(self, m=400, tau=1.0):
        x = np.linspace(0.0, 1.0, m)
        # two correlated columns (a valley), pixel noise that varies over the image
        self.J = np.stack([np.exp(-3 * x), np.exp(-3 * x) + 0.3 * np.sin(7 * x)], axis=1)
        self.sd = 0.05 + 0.1 * x
        self.tau = tau
        self.theta = np.array([0.9, 30.0])
        self.spp = 4

    def residual(self, theta, seed):
        z = np.random.default_rng([seed, 1]).normal(size=len(self.sd))
        return self.J @ (np.asarray(theta) - self.theta) + self.sd * z / np.sqrt(self.spp)

    def residual_jacobian(self, theta, seed):
        rng = np.random.default_rng([seed, 2])
        r = self.J @ (np.asarray(theta) - self.theta) + \
            self.sd * rng.normal(size=len(self.sd)) / np.sqrt(self.spp)
        return r, self.J + self.tau * rng.normal(size=self.J.shape) / np.sqrt(self.spp)

    def exact(self, T):
        Ai = np.linalg.inv(self.J.T @ self.J)
        C = Ai @ (self.J.T * self.sd ** 2) @ self.J @ Ai / T
        return np.sqrt(np.diag(C)) / np.abs(self.theta)


def _naive(model, seed, K, T):
    """The plain sandwich at the mean Jacobian (what floor_covariance corrects)."""
    Js = np.array([model.residual_jacobian(model.theta, (seed, 91, k))[1] for k in range(K)])
    rs = np.array([model.residual(model.theta, (seed, 93, k)) for k in range(K)])
    Jm, v = Js.mean(axis=0), model.spp * rs.var(axis=0, ddof=1)
    Ai = np.linalg.inv(Jm.T @ Jm)
    return np.sqrt(np.diag(Ai @ (Jm.T * v) @ Jm @ Ai / T)) / np.abs(model.theta)


def test_floor_matches_the_closed_form_where_the_plain_sandwich_does_not():
    model, T, K, reps = LinearRenders(), 512, 16, 40
    exact = model.exact(T)
    # each column's Jacobian noise against its signal, at one spp: R₁ ≈ 4–6 (a render at
    # 4 spp: R ≈ 1–1.5); measured: the estimate's ratio to the closed form 1.01 ± 0.015,
    # the plain sandwich's 0.66 ± 0.004
    got = np.array([precision_floor(model, model.theta, renders=K, target_spp=T,
                                    seed=s)["target"] for s in range(reps)])
    naive = np.array([_naive(model, s, K, T) for s in range(reps)])
    ratio, ratio_naive = got / exact, naive / exact
    mean, se = ratio.mean(axis=0), ratio.std(axis=0, ddof=1) / np.sqrt(reps)
    assert np.all(np.abs(mean - 1.0) < 4.0 * se + 0.03), (mean, se)
    # the test can fail: the uncorrected sandwich is far off at these Jacobians' noise
    mean_n, se_n = ratio_naive.mean(axis=0), ratio_naive.std(axis=0, ddof=1) / np.sqrt(reps)
    assert np.any(np.abs(mean_n - 1.0) > 4.0 * se_n + 0.03), (mean_n, se_n)


def test_fit_part_is_the_floor_of_twice_its_spp_and_errors_are_named():
    model = LinearRenders(tau=0.5)     # (R₁ ≈ 1.5)
    out = precision_floor(model, model.theta, renders=6, target_spp=512, fit_spp=(256,),
                          seed=3)
    assert out["fit"][256] == pytest.approx(out["target"], rel=1e-12)
    assert len(out["R1"]) == 2 and all(r > 0 for r in out["R1"])
    with pytest.raises(FitError):
        floor_covariance(np.zeros((1, 4)), np.zeros((1, 4, 2)), 4, 512)


def test_a_curvature_hidden_by_noise_gives_nan_not_a_number_that_looks_precise():
    # two Jacobians far noisier than their signal: J̄ᵀJ̄ − S/K is not positive definite
    model = LinearRenders(tau=40.0)
    out = precision_floor(model, model.theta, renders=2, target_spp=512, seed=5)
    assert all(x != x for x in out["target"])
