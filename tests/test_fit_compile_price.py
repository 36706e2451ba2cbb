"""The time budget's reserve for the error bars is priced at what a render costs once its
kernels exist (mi_hypertex.fit.gauss_newton.run_gauss_newton): Mitsuba compiles a
kernel per spp, and the first Jacobians at a new spp cost ~20× the later ones (the
fireball: 40 s of CPU against 2 s).  On a linear model whose renders advance a fake
clock — 100 s for the first Jacobian at each spp, 1 s after — a fit with a budget of
400 s and error bars worth 8 Jacobians per spp must go on past its first iteration (the
compile-priced reserve, 32 × 101/8 s, stopped it there) and keep its budget."""

from __future__ import annotations

import numpy as np

from mi_hypertex.fit.gauss_newton import run_gauss_newton
from mi_hypertex.fit.params import Bound

from helpers import counted_clock

M = 300


class _Compiling:
    """r(θ; seed) = Xθ + ε − y, J = X + E (noise ∝ 1/√spp); each call advances the
    clock, the first Jacobian at an spp by 100 s (the compile)."""

    def __init__(self, clock):
        x = np.linspace(-1, 1, M)
        self.X = np.stack([1.0 + 0.5 * x, np.cos(3 * x)], axis=1) * 0.1
        self.y = self.X @ np.array([0.7, -0.4])
        self.clock, self.spp, self.seen = clock, 4, set()

    def _noise(self, seed):
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, self.spp])
        s = 0.3 / np.sqrt(self.spp)
        return s * rng.normal(size=M), 0.05 * s * rng.normal(size=self.X.shape)

    def residual(self, theta, seed):
        self.clock.now += 0.1
        return self.X @ theta + self._noise(seed)[0] - self.y

    def residual_jacobian(self, theta, seed):
        self.clock.now += 1.0 if self.spp in self.seen else 100.0
        self.seen.add(self.spp)
        eps, E = self._noise(seed)
        return self.X @ theta + eps - self.y, self.X + E


def test_the_reserve_is_not_priced_at_the_compile():
    clock = counted_clock()
    obj = _Compiling(clock)
    u, info = run_gauss_newton(obj, np.array([1.2, 0.0]), [Bound(), Bound()], clock,
                               iterations=30, spp=4, max_spp=16, seed=3, time_budget=400.0,
                               reserve=lambda spp: 8 * spp)
    assert info.iterations > 1, info.message
    assert np.all(np.isfinite(u))
    # the budget still holds: the loop stopped (or converged) with room for the reserve
    # at the price of a compiled render (1 s per Jacobian, i.e. 1/spp per Jacobian·spp)
    assert clock.now + 8.0 <= 400.0 + 2.0, (clock.now, info.message)


class _Capped(_Compiling):
    """The same model with its Jacobians capped at 4 spp (as SplitSpp): a
    residual_jacobian at s spp costs a residual at s (0.01 s per spp) plus a Jacobian at
    min(s, 4) (1 s per spp)."""

    jacobian_cap = 4

    def residual(self, theta, seed):
        self.clock.now += 0.01 * self.spp
        return self.X @ theta + self._noise(seed)[0] - self.y

    def residual_jacobian(self, theta, seed):
        self.clock.now += 1.0 * min(self.spp, self.jacobian_cap) + 0.01 * self.spp
        eps, E = self._noise(seed)
        return self.X @ theta + eps - self.y, self.X + E


def test_capped_jacobians_are_priced_at_their_own_spp():
    """A 64-spp iteration of capped Jacobians costs ~9 s here; priced per nominal spp
    (~1 s each) it was predicted at ~130 s and a 60 s budget stopped the fit at 16 spp."""
    clock = counted_clock()
    obj = _Capped(clock)
    u, info = run_gauss_newton(obj, np.array([1.2, 0.0]), [Bound(), Bound()], clock,
                               iterations=30, spp=4, max_spp=64, seed=3, time_budget=60.0)
    assert any(e["spp"] == 64 for e in info.log), (info.message, [e["spp"] for e in info.log])
    assert clock.now <= 60.0 + 1.0, (clock.now, info.message)
