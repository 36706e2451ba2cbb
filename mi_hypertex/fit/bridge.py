"""optimistix on a Dr.Jit objective, through a JAX bridge.

``dr.wrap`` does not map JAX to Dr.Jit, so the bridge is a ``jax.custom_jvp`` whose rule
calls the renderer on the host through ``jax.pure_callback``:

* least squares (Levenberg–Marquardt, Gauss–Newton): the rule returns r(u) and J(u)
  (m × n, n forward-mode passes, see :meth:`Objective.residual_jacobian`); the tangent
  J·t is computed in JAX, so ``jax.jvp``/``jax.linearize`` cost one Jacobian and
  ``jax.grad``/``jax.vjp`` work by transposing J·t;
* minimisation (BFGS): the rule returns L(u) and ∇L(u) from one reverse-mode pass
  (:meth:`Objective.loss_grad`), the tangent ∇L·t in JAX; only reverse mode is needed.

The seed is fixed (common random numbers), so the function optimistix sees is
deterministic and its derivatives are exactly those of that function.  JAX (64-bit) and
optimistix are imported only here, when such an optimiser is chosen.
"""

from __future__ import annotations

import numpy as np

from .params import FitError

__all__ = ["residual_function", "loss_function", "run_optimistix", "SOLVERS", "import_jax"]

#: Optimiser names → (optimistix class name, least squares?).
SOLVERS = {"lm": ("LevenbergMarquardt", True), "gauss-newton": ("GaussNewton", True),
           "bfgs": ("BFGS", False)}


def import_jax():
    try:
        import jax
        import optimistix
    except ImportError as e:
        raise FitError("fit: optimisers lm, gauss-newton and bfgs need JAX and optimistix: "
                       "pip install 'mi-hypertex[fit]' (or: pip install jax optimistix)"
                       ) from e
    jax.config.update("jax_enable_x64", True)
    return jax, optimistix


class _Host:
    """Host-side evaluations in u with a one-entry cache each, and the first error
    raised inside a callback (re-raised after the solver returns)."""

    def __init__(self, objective, bounds, seed, recorder, scale=1.0):
        self.obj, self.bounds, self.seed, self.rec = objective, bounds, int(seed), recorder
        self.scale = float(scale)          # r and L as optimistix sees them, ×scale
        self.error = None
        self.best = None                   # (loss, u) of the best evaluation so far
        self._values = {}                  # u bytes -> loss
        self._cache = {}

    def theta(self, u):
        return np.array([float(b.to_theta(x)) for b, x in zip(self.bounds, u)])

    def chain(self, u):
        return np.array([float(b.dtheta_du(x)) for b, x in zip(self.bounds, u)])

    def _cached(self, kind, u, fn, shapes):
        u = np.asarray(u, np.float64).reshape(-1)
        key = (kind, u.tobytes())
        if key in self._cache:
            return self._cache[key]
        if self.error is not None:
            return tuple(np.full(s, np.nan) for s in shapes)
        try:
            out = fn(u)
        except Exception as e:  # surfaced after the solve
            self.error = e
            return tuple(np.full(s, np.nan) for s in shapes)
        self._cache = {k: v for k, v in self._cache.items() if k[0] != kind}
        self._cache[key] = out
        return out

    def note(self, u, loss):
        u = np.asarray(u, np.float64).reshape(-1)
        self._values[u.tobytes()] = float(loss)
        if self.best is None or loss < self.best[0]:
            self.best = (float(loss), u.copy())

    def value_at(self, u) -> float:
        return self._values.get(np.asarray(u, np.float64).reshape(-1).tobytes(), np.inf)

    # -- least squares ---------------------------------------------------------------
    def r(self, u, m):
        def go(u):
            theta = self.theta(u)
            r = self.obj.residual(theta, self.seed)
            self.rec.record(float(r @ r), theta)
            self.note(u, float(r @ r))
            return (r * self.scale,)
        return self._cached("r", u, go, [(m,)])[0]

    def rj(self, u, m, n):
        def go(u):
            theta = self.theta(u)
            r, J = self.obj.residual_jacobian(theta, self.seed)
            self.rec.step()
            self.rec.record(float(r @ r), theta)
            self.note(u, float(r @ r))
            return r * self.scale, J * (self.scale * self.chain(u))[None, :]
        return self._cached("rj", u, go, [(m,), (m, n)])

    # -- minimisation ----------------------------------------------------------------
    def f(self, u):
        def go(u):
            theta = self.theta(u)
            value = self.obj.value(theta, self.seed)
            self.rec.record(value, theta)
            self.note(u, value)
            return (np.asarray(value * self.scale),)
        return self._cached("f", u, go, [()])[0]

    def fg(self, u, n):
        def go(u):
            theta = self.theta(u)
            value, g = self.obj.loss_grad(theta, self.seed)
            self.rec.step()
            self.rec.record(value, theta)
            self.note(u, value)
            return np.asarray(value * self.scale), g * self.scale * self.chain(u)
        return self._cached("fg", u, go, [(), (n,)])


def residual_function(host: _Host, m: int, n: int):
    """u ↦ r(u) as a JAX function with a custom JVP (r, J·t)."""
    jax, _ = import_jax()
    import jax.numpy as jnp
    f64 = jnp.float64

    @jax.custom_jvp
    def r(u):
        return jax.pure_callback(lambda u: np.asarray(host.r(u, m), np.float64),
                                 jax.ShapeDtypeStruct((m,), f64), u,
                                 vmap_method="sequential")

    @r.defjvp
    def r_jvp(primals, tangents):
        (u,), (t,) = primals, tangents
        value, J = jax.pure_callback(
            lambda u: tuple(np.asarray(a, np.float64) for a in host.rj(u, m, n)),
            (jax.ShapeDtypeStruct((m,), f64), jax.ShapeDtypeStruct((m, n), f64)), u,
            vmap_method="sequential")
        return value, J @ t

    return r


def loss_function(host: _Host, n: int):
    """u ↦ L(u) as a JAX function with a custom JVP (L, ∇L·t)."""
    jax, _ = import_jax()
    import jax.numpy as jnp
    f64 = jnp.float64

    @jax.custom_jvp
    def f(u):
        return jax.pure_callback(lambda u: np.asarray(host.f(u), np.float64),
                                 jax.ShapeDtypeStruct((), f64), u,
                                 vmap_method="sequential")

    @f.defjvp
    def f_jvp(primals, tangents):
        (u,), (t,) = primals, tangents
        value, g = jax.pure_callback(
            lambda u: tuple(np.asarray(a, np.float64) for a in host.fg(u, n)),
            (jax.ShapeDtypeStruct((), f64), jax.ShapeDtypeStruct((n,), f64)), u,
            vmap_method="sequential")
        return value, jnp.dot(g, t)

    return f


def run_optimistix(name: str, objective, u0, bounds, recorder, iterations: int,
                   seed: int = 1, rtol: float = 1e-3, atol: float = 1e-6,
                   first_step: float = 0.3):
    """Run optimistix's ``name`` (lm | gauss-newton | bfgs) for at most ``iterations``
    steps on the fixed-seed objective; returns (u, message).

    The residual (or loss) is multiplied by a constant, which leaves the minimiser
    alone: for least squares 1/|r(u0)| (image losses are small numbers, 1e-3 …, against
    which LM's initial damping would make the first steps tiny); for BFGS the constant
    that makes its first step, −∇L(u0), ``first_step`` long in u.
    ``rtol``/``atol`` are optimistix's Cauchy tolerances on u and on that scaled loss."""
    if name not in SOLVERS:
        raise FitError(f"fit: unknown optimistix optimiser '{name}' "
                       f"(one of {', '.join(SOLVERS)})")
    jax, optx = import_jax()
    import jax.numpy as jnp
    cls, least_squares = SOLVERS[name]
    host = _Host(objective, bounds, seed, recorder)
    n = len(u0)
    y0 = jnp.asarray(np.asarray(u0, np.float64))
    solver = getattr(optx, cls)(rtol=rtol, atol=atol)
    if least_squares:
        theta0 = host.theta(np.asarray(u0))
        r0 = objective.residual(theta0, seed)
        recorder.record(float(r0 @ r0), theta0)
        host.note(u0, float(r0 @ r0))
        m = int(r0.shape[0])
        host.scale = 1.0 / max(float(np.linalg.norm(r0)), 1e-30)
        fn = residual_function(host, m, n)
        sol = optx.least_squares(lambda y, args: fn(y), solver, y0, max_steps=iterations,
                                 throw=False)
    else:
        # BFGS starts with the identity Hessian, i.e. a first step of -∇L: scale L so
        # that this step is ``first_step`` long in u (a 30 % change of a log-
        # parameterised one), instead of a jump to extreme values that render slowly
        theta0 = host.theta(np.asarray(u0))
        value0, g0 = objective.loss_grad(theta0, seed)
        recorder.record(value0, theta0)
        host.note(u0, value0)
        gu = np.linalg.norm(g0 * host.chain(np.asarray(u0)))
        host.scale = first_step / max(gu, 1e-30)
        u0 = np.asarray(u0, np.float64).reshape(-1)      # the first fg call reuses it
        host._cache[("fg", u0.tobytes())] = (np.asarray(value0 * host.scale),
                                             g0 * host.scale * host.chain(u0))
        recorder.step()
        fn = loss_function(host, n)
        sol = optx.minimise(lambda y, args: fn(y), solver, y0, max_steps=iterations,
                            throw=False)
    if host.error is not None:
        raise host.error
    # the loss is deterministic: return the best point evaluated (a line search may end
    # on a rejected trial's predecessor when the renderer's derivative is only that of
    # the expected loss, e.g. prbvolpath's delta-tracking decisions)
    if host.best is not None and host.best[0] < host.value_at(np.asarray(sol.value)):
        return host.best[1], _message(optx, cls, sol) + "; returned the best evaluated point"
    return np.asarray(sol.value, np.float64), _message(optx, cls, sol)


def _message(optx, cls, sol) -> str:
    steps = int(sol.stats.get("num_steps", -1))
    ok = sol.result == optx.RESULTS.successful
    return (f"optimistix {cls}: " + (f"converged after {steps} steps" if ok else
            f"stopped after {steps} steps (not converged: step limit or no progress)"))
