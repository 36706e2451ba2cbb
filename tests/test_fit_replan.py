"""The Jacobians' spp cap re-planned from the fit's own Jacobians
(``run_gauss_newton(replan_cap=…)``; off by default, fit.REPLAN_CAP).

The model is test_fit_polish's linear least-squares problem with render-like noise
(variance ∝ 1/spp, the Jacobian's at min(spp, cap)), except that the Jacobian's noise
grows towards the optimum — as the fur ball's density column does (R₁ ≈ 27 at the start,
≈ 120 at the truth) — so a cap planned at the start is too small at the end.  R₁ in
closed form: jn(θ)²·M / ΣX_j² per column j (at one spp; u = θ, identity bounds)."""

from __future__ import annotations

import numpy as np

from helpers import counted_clock
from mi_hypertex.fit.fit import PLAN_R
from mi_hypertex.fit.gauss_newton import cap_for_noise, run_gauss_newton
from mi_hypertex.fit.params import Bound
from mi_hypertex.fit.split_spp import SplitSpp

M = 300
TRUTH = np.array([0.7, -0.4])
START = np.array([2.0, 0.0])


class _Model:
    """r = Xθ + ε − y, J = X + E; Var ε = rn²/spp, Var E = jn(θ)²/min(spp, cap),
    jn(θ) = jn0·(1 + grow·exp(−|θ − θ*|²/(2·0.3²))): ``grow`` = 3 makes the Jacobian
    4× noisier (R₁ 16×) at the optimum than at the start."""

    def __init__(self, clock, case, grow=3.0, cap=16, rn=0.3, jn0=0.3):
        x = np.linspace(-1, 1, M)
        self.X = np.stack([0.1 * (1.0 + 0.5 * x), 0.1 * np.cos(3 * x)], axis=1)
        self.y = self.X @ TRUTH + 0.02 * np.random.default_rng([case, 99]).normal(size=M)
        self.clock, self.spp, self.jacobian_cap = clock, 4, int(cap)
        self.rn, self.jn0, self.grow = rn, jn0, grow

    def jn(self, theta):
        d2 = float(np.sum((np.asarray(theta) - TRUTH) ** 2))
        return self.jn0 * (1.0 + self.grow * np.exp(-d2 / (2 * 0.3 ** 2)))

    def R1(self, theta):
        """The closed form, per column."""
        return self.jn(theta) ** 2 * M / np.sum(self.X ** 2, axis=0)

    def _noise(self, theta, seed):
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, self.spp])
        sj = 1.0 / np.sqrt(min(self.spp, self.jacobian_cap))
        return (self.rn / np.sqrt(self.spp) * rng.normal(size=M),
                self.jn(theta) * sj * rng.normal(size=self.X.shape))

    def residual(self, theta, seed):
        self.clock.now += 0.01 + 0.002 * self.spp
        return self.X @ theta + self._noise(theta, seed)[0] - self.y

    def residual_jacobian(self, theta, seed):
        self.clock.now += 0.01 + 0.002 * self.spp + 0.01 * min(self.spp, self.jacobian_cap)
        eps, E = self._noise(theta, seed)
        return self.X @ theta + eps - self.y, self.X + E


def _fit(case, replan, **model):
    clock = counted_clock()
    m = _Model(clock, case, **model)
    u, info = run_gauss_newton(m, START.copy(), [Bound(), Bound()], clock,
                               iterations=30, spp=4, max_spp=1024, seed=case, pairs=4,
                               replan_cap=PLAN_R if replan else None)
    return m, u, info


def test_the_cap_follows_the_noise_where_it_grows():
    """Planned at the start (R₁ ≈ 19 on the worst column: cap 16), the cap is raised as
    R₁ grows along the path, to the rule's cap at the optimum's R₁ (≈ 300: 256, the top
    at max spp 1024 in 4 sub-renders) within one power of two; each iteration's logged R₁
    agrees with the closed form at its point (the median ratio within 0.7–1.4); off, the
    cap stays where it was."""
    ratios, finals = [], []
    for case in range(6):
        m, u, info = _fit(case, True)
        want = cap_for_noise(float(np.max(m.R1(TRUTH))), 4, 4, PLAN_R)
        finals.append(m.jacobian_cap)
        assert want == 256
        assert want // 2 <= m.jacobian_cap <= 256, (case, m.jacobian_cap)
        raised = [e for e in info.log if "jacobian_cap" in e]
        assert raised and all(b["jacobian_cap"] > a["jacobian_cap"]
                              for a, b in zip(raised, raised[1:]))
        for e in info.log:
            if "R1" in e:
                ratios.append(np.array(e["R1"]) / m.R1(e["theta"]))
        assert np.max(np.abs(u - TRUTH)) < 0.2          # it still fits
        off, _, info_off = _fit(case, False)
        assert off.jacobian_cap == 16
        assert not any("R1" in e or "jacobian_cap" in e for e in info_off.log)
    med = np.median(np.array(ratios), axis=0)
    assert np.all((med > 0.7) & (med < 1.4)), med
    print("final caps", finals, "median R1 ratio", med)


def test_a_constant_noise_keeps_the_cap():
    """Where R₁ does not grow (R₁ ≈ 19 throughout: the rule's cap 16), the two-iteration
    minimum keeps the measured R₁'s noise from ratcheting the cap up: at most one power
    of two above 16 in any of 6 fits, and 16 in most."""
    caps = [_fit(case, True, grow=0.0)[0].jacobian_cap for case in range(6)]
    assert max(caps) <= 32 and sum(c == 16 for c in caps) >= 4, caps


def test_split_spp_takes_a_new_cap():
    """SplitSpp (the fit's capped objective): the cap set by the re-plan is the one its
    Jacobians render at (the wrapped objective sees min(spp, cap))."""
    seen = []

    class Inner:
        spp = 4

        def residual(self, theta, seed):
            return np.zeros(3)

        def residual_jacobian(self, theta, seed):
            seen.append(self.spp)
            return np.zeros(3), np.zeros((3, 1))

    s = SplitSpp(Inner(), 16)
    s.spp = 256
    s.residual_jacobian(np.zeros(1), 1)
    s.jacobian_cap = 64
    assert s.jacobian_cap == 64
    s.residual_jacobian(np.zeros(1), 1)
    assert seen == [16, 64]
