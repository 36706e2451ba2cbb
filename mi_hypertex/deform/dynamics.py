r"""Time stepping of the mass-spring particles (paper §3), all particles in one kernel.

Each particle i is tied to its rest position xᵢ(0) by a linear spring-damper; with the
displacement u = xᵢ − xᵢ(0) the paper's equation  m ẍ = m g − k x − f ẋ + F  reads

    ü = −ω² u − γ u̇ + a(x, t),     ω² = kᵢ/m,  γ = f/m,  a = g + (F + wind + burn)/m.

The forcing a is held constant over a sub-step h (evaluated at its start).  Schemes:

* ``exact``: the closed-form solution of the linear spring-damper over h (matrix
  exponential, under-, critically and over-damped, written without overflow or
  cancellation, in float64).  Unconditionally stable (its eigenvalues have modulus
  e^{−γh/2} ≤ 1) and exact for piecewise-constant forcing.  The default.
* ``semi_implicit_euler``: v ← v + h·(−ω²u − γv + a), u ← u + h·v.  Stable iff
  h²ω² + 2hγ < 4, i.e. h < 4 / (γ + √(γ² + 4ω²)) (symplectic, energy bounded at γ = 0).
* ``explicit_euler`` (the paper's Eulerian scheme): u ← u + h·v, v ← v + h·(…).  Stable
  iff |1 + hλ| < 1 for both eigenvalues λ: h < γ/ω² (under-damped) or
  h < 2/(γ/2 + √(γ²/4 − ω²)) (over-damped).  With springs and no friction it is unstable
  at every step size, so that combination is refused, never run.

The sub-step count per frame is the larger of the user's minimum and the stability limit
(with a safety factor); a count above ``max_substeps`` is refused with a clear error.
The sub-step loop is a symbolic Dr.Jit loop over all particles: one kernel per frame
whatever the count, and the count is an opaque variable (no recompilation).
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

SCHEMES = ("exact", "semi_implicit_euler", "explicit_euler")

#: Fraction of the stability limit a conditionally stable scheme may use.
SAFETY = 0.5


class UnstableSchemeError(ValueError):
    """A conditionally stable scheme cannot be run stably for these parameters."""


def stability_limit(scheme: str, omega2_min: float, omega2_max: float, gamma: float) -> float:
    """Largest stable sub-step over every particle (ω² ∈ [omega2_min, omega2_max]);
    ``inf`` when unconditionally stable, 0 when no step size is stable."""
    if scheme == "exact":
        return math.inf
    if scheme == "semi_implicit_euler":   # decreasing in ω²: the stiffest particle
        w2 = omega2_max
        return math.inf if gamma == 0 and w2 == 0 else 4.0 / (gamma + math.sqrt(gamma * gamma + 4 * w2))

    def explicit(w2):
        a = 0.5 * gamma
        if w2 == 0:
            return math.inf if gamma == 0 else 2.0 / gamma
        if w2 > a * a:
            return gamma / w2          # under-damped (0 without friction)
        return 2.0 / (a + math.sqrt(a * a - w2))
    # h(ω²) rises then falls: its minimum over an interval is at an end
    return min(explicit(omega2_min), explicit(omega2_max))


def substep_count(scheme: str, dt: float, omega2_min: float, omega2_max: float,
                  gamma: float, minimum: int, maximum: int,
                  owner: str = "particle_deformation") -> int:
    """Sub-steps per frame of length ``dt``: at least ``minimum``, and enough for the
    scheme's stability limit; raises :class:`UnstableSchemeError` above ``maximum``."""
    limit = stability_limit(scheme, omega2_min, omega2_max, gamma)
    if limit == 0.0:
        raise UnstableSchemeError(
            f"{owner}: scheme '{scheme}' is unstable at every step size for springs "
            f"without friction (k/m up to {omega2_max:g}, friction 0); set 'friction' > 0 "
            "or use scheme 'exact' (unconditionally stable) or 'semi_implicit_euler'")
    need = 1 if math.isinf(limit) else math.ceil(dt / (SAFETY * limit))
    n = max(int(minimum), need)
    if n > maximum:
        raise UnstableSchemeError(
            f"{owner}: scheme '{scheme}' needs {n} sub-steps per frame to stay stable "
            f"(k/m up to {omega2_max:g}, friction/mass {gamma:g}, frame {dt:g} s), more "
            f"than 'max_substeps' = {maximum}; use scheme 'exact' (unconditionally "
            "stable), or raise 'max_substeps'")
    return n


def advance(scheme: str, u, v, rest, omega2, gamma, acceleration, t0, dt, n):
    """(u, v) after one frame of ``dt`` seconds in ``n`` sub-steps, from time ``t0``.

    ``u``, ``v``, ``rest``: mi.Vector3d/Point3d of width N; ``omega2``: mi.Float64 (N);
    ``gamma``, ``t0``, ``dt``: mi.Float64 (opaque, width 1); ``n``: mi.UInt32 (opaque);
    ``acceleration(x, t) -> mi.Vector3d`` the forcing at positions x and time t.
    """
    h = dt / mi.Float64(n)
    coeffs = exact_coefficients(omega2, gamma, h) if scheme == "exact" else None

    def body(i, u, v):
        t = dr.fma(h, mi.Float64(i), t0)
        a = acceleration(mi.Point3d(rest + u), t)
        if scheme == "exact":
            cu, s, cv, i_force = coeffs
            u_new = cu * u + s * v + i_force * a
            v_new = (-omega2 * s) * u + cv * v + s * a
        elif scheme == "semi_implicit_euler":
            v_new = v + h * (a - omega2 * u - gamma * v)
            u_new = u + h * v_new
        else:
            u_new = u + h * v
            v_new = v + h * (a - omega2 * u - gamma * v)
        return i + 1, u_new, v_new

    i0 = dr.zeros(mi.UInt32, dr.width(u))
    _, u, v = dr.while_loop((i0, mi.Vector3d(u), mi.Vector3d(v)),
                            lambda i, u, v: i < n, body, label="deformation_substeps")
    return u, v


def exact_coefficients(omega2, gamma, h):
    """The exact step of ü = −ω²u − γu̇ + a over h, a constant:

        u' = (C + ½γS)·u + S·v + I·a,   v' = −ω²S·u + (C − ½γS)·v + S·a

    with C = e^{−γh/2}·cos βh, S = e^{−γh/2}·sin(βh)/β (β² = ω² − γ²/4; cosh/sinh when
    β² < 0) and I = ∫₀ʰ S = (1 − C − ½γS)/ω².  Over-damped terms are written with the
    two decay rates λ₁ = ω²/(½γ + b), λ₂ = ½γ + b (b² = γ²/4 − ω²) so no exponential
    overflows; I falls back to the friction-only h²·q(γh) where ω²h² < 1e-8.
    Returns (C + ½γS, S, C − ½γS, I), mi.Float64."""
    a = 0.5 * gamma
    disc = omega2 - a * a
    under = disc > 0
    bh = dr.sqrt(dr.maximum(disc, 0.0)) * h
    decay = dr.exp(-a * h)
    c_under, s_under = decay * dr.cos(bh), decay * h * _sinc(bh)
    b = dr.sqrt(dr.maximum(-disc, 0.0))
    lam2 = a + b
    lam1 = omega2 / dr.select(lam2 > 0, lam2, 1.0)
    e1, e2 = dr.exp(-lam1 * h), dr.exp(-lam2 * h)
    c_over, s_over = 0.5 * (e1 + e2), e1 * h * _one_minus_exp_over(2.0 * b * h)
    c = dr.select(under, c_under, c_over)
    s = dr.select(under, s_under, s_over)
    spring = omega2 * h * h >= 1e-8
    i_force = dr.select(spring, (1.0 - c - a * s) / dr.select(spring, omega2, 1.0),
                        h * h * _free_response(gamma * h))
    return c + a * s, s, c - a * s, i_force


def _sinc(x):
    """sin(x)/x."""
    small = dr.abs(x) < 1e-4
    return dr.select(small, 1.0 - x * x / 6.0, dr.sin(x) / dr.select(small, 1.0, x))


def _one_minus_exp_over(x):
    """(1 − e^{−x})/x for x ≥ 0."""
    small = x < 1e-4
    return dr.select(small, 1.0 - x * (0.5 - x / 6.0),
                     (1.0 - dr.exp(-x)) / dr.select(small, 1.0, x))


def _free_response(x):
    """(x − 1 + e^{−x})/x² for x ≥ 0 (displacement of a damped free particle under a
    unit constant acceleration, over h², at x = γh)."""
    small = x < 1e-3
    series = 0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x / 120.0))
    xs = dr.select(small, 1.0, x)
    return dr.select(small, series, (xs - 1.0 + dr.exp(-xs)) / (xs * xs))


def energy(u, v, omega2):
    """Mechanical energy per unit mass, Σ ½(|v|² + ω²|u|²) (a Python float)."""
    e = 0.5 * (dr.squared_norm(v) + omega2 * dr.squared_norm(u))
    return float(dr.sum(e)[0]) if dr.width(e) else 0.0
