"""Residuals at more samples than their Jacobians (``fit(jacobian_spp=…)``).

A Gauss–Newton step δ = −A⁻¹g, g = ½(J_aᵀr_b + J_bᵀr_a), is as noisy as its two factors:
where the Jacobian is nearly noise-free and the residual is not, the samples belong in
the residual.  The fireball is such a scene: its Jacobian columns (temperatures, emission
scale) have R = ΣVar(J)/ΣJ̄² ≈ 0.002 at 64 spp, while the primal's emission estimate is
heavy-tailed (per-pixel kurtosis ≈ 35) and a residual costs a sixth of a 3-column
Jacobian per spp (``benchmarks/bench_fit.py --parts fire``).  :class:`SplitSpp` renders
the residual at the fit's current spp (the schedule of :mod:`.gauss_newton`) and the
Jacobian at ``min(spp, jacobian_spp)`` from a seed derived from the residual's; at or
under the cap the Jacobian's own primal is the residual (one render, not a residual and a
Jacobian at two seeds: about a fifth of a 4-spp LM iteration on the fuzzy ball).  The
residual is one render at the full spp: a new spp compiles no kernel
(tests/test_fit_spp_kernels.py), and one 256-spp render of the fuzzy ball costs 2.3 CPU s
against 3.0 for sixteen at 16 spp (the per-render tracing and launch overhead).

Unbiasedness is kept: g pairs J_a with r_b, both from independent sample sets (J_a and
r_a need not share paths; only the cross products are used), and A = ½(J_aᵀJ_b + J_bᵀJ_a)
is unchanged.  Trial points are compared at common random numbers as before: the
residual of ``residual_jacobian(θ, s)`` is exactly ``residual(θ, s)``.  What the split
gives up is the Jacobian's own accuracy: where R is not small (the fuzzy ball's α: R ≈ 2
at 16 spp) it makes A and the error bars noisier, so it is off by default.
"""

from __future__ import annotations

__all__ = ["SplitSpp"]

#: the salt that derives the Jacobian's seed from the residual's
_SALT = 0x5A17


class SplitSpp:
    """An objective whose residuals use its ``spp`` and whose Jacobians use at most
    ``jacobian_spp`` (module docstring); everything else is the wrapped objective's."""

    def __init__(self, objective, jacobian_spp: int):
        object.__setattr__(self, "_inner", objective)      # the wrapped objective
        object.__setattr__(self, "_cap", int(jacobian_spp))  # the Jacobian's spp cap
        object.__setattr__(self, "_spp", int(objective.spp))  # the residual's spp

    @property
    def spp(self) -> int:
        return self._spp

    @property
    def jacobian_cap(self) -> int:
        """The Jacobians' spp cap (the fit's time budget prices renders by it)."""
        return self._cap

    @spp.setter
    def spp(self, value):
        object.__setattr__(self, "_spp", int(value))
        self._inner.spp = int(value)

    def residual(self, theta, seed):
        """The residual at the current spp (one render)."""
        self._inner.spp = self._spp
        return self._inner.residual(theta, seed)

    def residual_jacobian(self, theta, seed):
        from .gauss_newton import tea
        if self._spp <= self._cap:
            # under the cap the Jacobian's own primal is the residual: one render (its
            # residual is ``residual(θ, seed)``, the trials' common random numbers), not
            # a residual and a Jacobian from two seeds — only the cross products J_aᵀr_b
            # of independent sides are used, so r and J of one side may share paths
            self._inner.spp = self._spp
            return self._inner.residual_jacobian(theta, seed)
        r = self.residual(theta, seed)
        self._inner.spp = min(self._spp, self._cap)
        try:
            _, J = self._inner.residual_jacobian(theta, tea(seed, _SALT))
        finally:
            self._inner.spp = self._spp
        return r, J

    def groupable(self) -> bool:
        return self._inner.groupable() if hasattr(self._inner, "groupable") else False

    def residual_groups(self, theta, seed, groups):
        """The residuals of ``groups`` sample groups of one render at the current spp."""
        self._inner.spp = self._spp
        return self._inner.residual_groups(theta, seed, groups)

    def residual_jacobian_groups(self, theta, seed, groups):
        """:meth:`residual_jacobian` of ``groups`` independent renders at spp/groups as
        sample groups of one wavefront: at or under the cap one Jacobian render at spp;
        above it one residual render at spp and one Jacobian render at groups·cap
        (each group's Jacobian at the cap, from the Jacobian's own seed)."""
        from .gauss_newton import tea
        s = self._spp // int(groups)
        if s <= self._cap:
            self._inner.spp = self._spp
            return self._inner.residual_jacobian_groups(theta, seed, groups)
        rs = self.residual_groups(theta, seed, groups)
        self._inner.spp = int(groups) * self._cap
        try:
            Js = [J for _, J in self._inner.residual_jacobian_groups(
                theta, tea(seed, _SALT), groups)]
        finally:
            self._inner.spp = self._spp
        return list(zip(rs, Js))

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def __setattr__(self, name, value):
        if name == "spp":
            type(self).spp.fset(self, value)
        elif name == "jacobian_cap":     # re-planned (run_gauss_newton's replan_cap)
            object.__setattr__(self, "_cap", int(value))
        else:                        # loss stages and the like belong to the objective
            setattr(self._inner, name, value)

    def __repr__(self):
        return (f"SplitSpp[\n  jacobian_spp = {self._cap},\n  spp = {self._spp},\n"
                f"  objective = {self._inner!r}\n]")
