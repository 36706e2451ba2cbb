"""Adam on a re-seeded stochastic loss (the usual Mitsuba practice).

Each step renders with a new seed and back-propagates with a decorrelated one, so the
gradient is an unbiased estimate independent of the primal's noise; Dr.Jit's own
``drjit.opt.Adam`` takes the step in the unconstrained coordinates u (θ = bound(u)).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

__all__ = ["run_adam"]


def run_adam(objective, u0: np.ndarray, bounds, recorder, iterations: int, lr: float = 0.05,
             seed: int = 0, time_budget: float | None = None,
             average: float = 0.25, final_lr: float = 0.1) -> np.ndarray:
    """Adam for ``iterations`` steps (or until ``time_budget`` seconds).

    The step size follows a cosine from ``lr`` down to ``final_lr``·lr, and the result is
    the mean of u over the last ``average`` fraction of the run (iterate averaging):
    a stochastic gradient leaves the iterates jittering about the optimum by about the
    step size, and both shrink that jitter.  The run's progress is the larger of the
    steps' and the time budget's fraction, so that a budget that ends the run before
    ``iterations`` still gets the decayed step size and the averaged tail (before, a
    budget that stopped 400 planned steps after 100 left the step size at its start and
    returned the last, jittering iterate)."""
    opt = dr.opt.Adam(lr=lr)
    keys = [f"u{j}" for j in range(len(u0))]
    for k, u in zip(keys, u0):
        opt[k] = mi.Float(float(u))
    u = np.asarray(u0, np.float64)
    tail = []
    for it in range(iterations):
        theta = _theta(bounds, u)
        # primal and gradient at hashed seeds, as mi.render does: consecutive seeds give
        # correlated samples (measured: a biased α gradient with seed_grad = seed + 1)
        s = _tea(seed, it)
        loss, g = objective.loss_grad(theta, seed=s, seed_grad=_tea(s, 1))
        recorder.record(loss, theta)
        gu = g * np.array([b.dtheta_du(x) for b, x in zip(bounds, u)])
        for k, gk in zip(keys, gu):
            dr.set_grad(opt[k], float(gk))
        progress = it / max(iterations - 1, 1)
        if time_budget is not None:
            progress = min(max(progress, recorder.elapsed / time_budget), 1.0)
        opt.set_learning_rate(lr * (final_lr + (1 - final_lr) * 0.5 *
                                    (1 + np.cos(np.pi * progress))))
        opt.step()
        u = np.array([float(opt[k][0]) for k in keys])
        recorder.step()
        if progress >= 1.0 - average or it == iterations - 1:
            tail.append(u)
        if time_budget is not None and recorder.elapsed > time_budget:
            break
    return np.mean(tail, axis=0) if tail else u


def _tea(a: int, b: int) -> int:
    return int(mi.sample_tea_32(int(a) & 0xFFFFFFFF, int(b) & 0xFFFFFFFF)[0])


def _theta(bounds, u):
    return np.array([float(b.to_theta(x)) for b, x in zip(bounds, u)])
