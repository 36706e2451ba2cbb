"""Step control of the unbiased Gauss–Newton / LM (mi_hypertex.fit.gauss_newton, issue 12):
a fit must not wander along a direction the images do not determine, must not slow
down where they do, and the mean of its end points at max spp keeps honest error bars.

The model is a synthetic least-squares problem with Monte Carlo-like noise: r(θ; seed) =
Xθ + ε − y, J = X + E, ε and E zero-mean with variance ∝ 1/spp.  With ``weak`` = 0 the
second unknown does not reach the residual at all: its curvature is Jacobian noise
alone (J_aᵀJ_b of two independent noises), its gradient the product of two noises — a
flat direction whose noise, at common random numbers, always looks like progress (the
step is chosen from the same noise that the trial's loss change is measured with).
"""

from __future__ import annotations

import numpy as np
import pytest

from mi_hypertex.fit.gauss_newton import (normal_equations, run_gauss_newton, shrunk_step,
                                          solve_step, step_noise)
from mi_hypertex.fit.params import Bound

from helpers import counted_clock

M = 300
TRUTH = np.array([0.7, -0.4])


class _Model:
    """r = Xθ + ε − y, J = X + E; X's second column ``weak``·cos(3x); ε sd ``rn``/√spp,
    E's columns sd (``jn0``, ``jn``)/√spp."""

    def __init__(self, clock, weak=0.0, jn=0.02, rn=0.3, jn0=0.0):
        x = np.linspace(-1, 1, M)
        self.X = np.stack([0.1 * (1.0 + 0.5 * x), weak * np.cos(3 * x)], axis=1)
        self.y = self.X @ TRUTH
        self.clock, self.spp = clock, 4
        self.jn, self.rn, self.jn0 = jn, rn, jn0

    def _noise(self, seed):
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, self.spp])
        s = 1.0 / np.sqrt(self.spp)
        E = s * rng.normal(size=self.X.shape) * np.array([self.jn0, self.jn])
        return self.rn * s * rng.normal(size=M), E

    def residual(self, theta, seed):
        self.clock.now += 0.1
        return self.X @ theta + self._noise(seed)[0] - self.y

    def residual_jacobian(self, theta, seed):
        self.clock.now += 1.0
        eps, E = self._noise(seed)
        return self.X @ theta + eps - self.y, self.X + E


def _fit(seed, start=(2.0, 0.0), **model):
    clock = counted_clock()
    return run_gauss_newton(_Model(clock, **model), np.array(start), [Bound(), Bound()],
                            clock, iterations=30, spp=4, max_spp=64, seed=seed)


def test_the_fit_does_not_wander_along_a_flat_direction():
    """The largest |θ₂| any iteration started from (before the last, noise-sized step
    that is the estimate), over 20 seeds: 3.34 on average with the old rule (every
    trial whose loss fell at common random numbers accepted, the step unshrunk),
    1.31 with its components within their noise shrunk."""
    wander = []
    for seed in range(1, 21):
        _, info = _fit(seed)
        wander.append(max(abs(e["theta"][1]) for e in info.log))
    assert np.mean(wander) < 2.0, wander


def test_the_step_noise_is_calibrated():
    """Over independent seeds at one point, the step's components divided by their
    standard error from :func:`step_noise` have unit spread — for the flat unknown
    (whose step is noise alone) and with Jacobian noise in both columns (the curvature's
    noise, dA·δ, is then part of the step's)."""
    for cfg, theta in (({}, [0.7, 0.0]), ({"jn": 0.3, "jn0": 0.3, "weak": 0.1}, [1.5, 0.0])):
        z = []
        for s in range(200):
            model = _Model(counted_clock(), **cfg)
            ra, Ja = model.residual_jacobian(np.array(theta), 2 * s)
            rb, Jb = model.residual_jacobian(np.array(theta), 2 * s + 1)
            ne = normal_equations(ra, Ja, rb, Jb)
            full = solve_step(ne)
            Mi = np.linalg.inv(ne.curvature())
            z.append(full[1] / np.sqrt((Mi @ step_noise(ne, full) @ Mi)[1, 1]))
        assert 0.85 < np.std(z) < 1.2, (cfg, np.std(z))


def test_a_measured_step_is_not_shrunk():
    """Far from the optimum of a problem whose both unknowns are measured, the step is
    the Newton step (the shrinkage costs the well-posed fits nothing)."""
    model = _Model(counted_clock(), weak=0.1, jn=0.003, rn=0.03)
    theta = np.array([2.0, 1.0])
    ra, Ja = model.residual_jacobian(theta, 11)
    rb, Jb = model.residual_jacobian(theta, 12)
    ne = normal_equations(ra, Ja, rb, Jb)
    step, f = shrunk_step(ne)
    assert np.all(f > 0.98), f
    np.testing.assert_allclose(step, solve_step(ne), rtol=0.02)


@pytest.mark.parametrize("seed", [3])
def test_the_mean_of_end_points_and_its_error_bars(seed):
    """With sub-pairs (``pairs`` = 4) and ``average_ends`` the iterations at max spp each
    give an end point; the result is their mean, its standard errors cover the truth (within 3 SE on each
    of 30 seeds, about 2 of 3 within 1 SE or more: the cross terms make them
    conservative, never too small), and over the seeds it is no farther from the
    truth than the last end point alone."""
    z, err_mean, err_alone = [], [], []
    for s in range(seed, seed + 30):
        clock = counted_clock()
        model = _Model(clock, weak=0.1, jn=0.3, rn=0.3, jn0=0.3)
        u, info = run_gauss_newton(model, np.array([2.0, 0.0]), [Bound(), Bound()], clock,
                                   iterations=30, spp=4, max_spp=16, seed=s, pairs=4,
                                   average_ends=True)
        av = info.log[-1].get("averaged")
        if av is None:
            continue
        se = np.sqrt(np.diag(info.cov_u))
        z.append((u - TRUTH) / se)
        err_mean.append(u - TRUTH)
        err_alone.append(np.array(av["alone"]) - TRUTH)
    z = np.abs(np.array(z))
    assert len(z) >= 20
    assert np.all(z < 3.0), z.max()
    assert np.mean(z < 1.0) > 0.6, np.mean(z < 1.0)
    rms = lambda e: np.sqrt(np.mean(np.square(e), axis=0))     # noqa: E731
    assert np.all(rms(err_mean) <= 1.05 * rms(err_alone)), (rms(err_mean), rms(err_alone))


@pytest.mark.parametrize("budget", [None, 20.0])
def test_the_error_bars_of_the_returned_point_match_the_spread_of_the_end_points(budget):
    """Oracle: over 60 seeds of a linear problem with known noise (Jacobian noise as
    large as the residual's, so that g's products of two noises matter), the reported
    standard errors of the point the fit returns match the spread of its errors —
    Σ(error/SE)² over 120 values is a χ²₁₂₀ for exact SEs (mean 1 ± 0.13): bounds
    [0.5, 1.6] fail SEs 1.4× too large or 1.25× too small.  At convergence (no budget)
    and stopped by a budget after a shrunk step (``budget`` = 20 units: 3–5 iterations).
    Before the point's own covariance (2026-12-25: the unshrunk step's end point, g's
    noise from the sub-pairs' covariance / K) the mean of z² was 0.37 and 0.32."""
    z, stops = [], set()
    for s in range(1, 61):
        clock = counted_clock()
        model = _Model(clock, weak=0.1, jn=0.3, rn=0.3, jn0=0.3)
        u, info = run_gauss_newton(model, np.array([2.0, 0.0]), [Bound(), Bound()], clock,
                                   iterations=30, spp=4, max_spp=64, seed=s, pairs=4,
                                   time_budget=budget)
        stops.add(info.message.split(" after")[0])
        se = np.sqrt(np.diag(info.cov_u))
        assert np.all(se > 0) and np.all(np.isfinite(se))
        z.append((u - TRUTH) / se)
    z = np.array(z)
    assert stops == ({"converged"} if budget is None else {"stopped by the time budget"}), stops
    m = float(np.mean(z ** 2))
    assert 0.5 <= m <= 1.6, m
    assert 0.55 <= float(np.mean(np.abs(z) < 1.0)) <= 0.9, np.mean(np.abs(z) < 1.0)
