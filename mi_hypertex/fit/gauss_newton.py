"""Gauss–Newton and Levenberg–Marquardt for Monte Carlo renders: normal equations from
independent sample sets, steps accepted at common random numbers, an spp schedule, a
stop at the noise floor, and the covariance of the result.

**Why the usual normal equations are biased.**  A render at seed a gives the residual
r_a = r̄ + ε_a and the Jacobian J_a = J̄ + E_a (forward-mode tangents of the same
paths), with zero-mean noise ε, E.  Gauss–Newton wants A = J̄ᵀJ̄ and g = J̄ᵀr̄.  From one
render, E[J_aᵀJ_a] = J̄ᵀJ̄ + Σ_i Cov(E_i) — the per-pixel variance of the Jacobian adds to
the curvature, pixel by pixel, so the bias does not shrink with the image size: measured
on the fuzzy ball at 4 spp the α column's norm is 2.6× its 16-spp value, the step
2.6²× too short (why LM "converged" 12 % off before).  E[J_aᵀr_a] = J̄ᵀr̄ + Σ_i
Cov(E_i, ε_i), biased too (a tangent and its primal share paths).

**The estimator here.**  Two renders at independent seeds a, b:

    A = ½ (J_aᵀJ_b + J_bᵀJ_a),      g = ½ (J_aᵀr_b + J_bᵀr_a).

Independence gives E[J_aᵀJ_b] = E[J_a]ᵀE[J_b] = J̄ᵀJ̄ and E[J_aᵀr_b] = J̄ᵀr̄ exactly (each
product pairs factors from different sample sets); symmetrising keeps that and halves the
variance.  Likewise L̂ = r_aᵀr_b is unbiased for |r̄|², the loss of the *expected* image,
where |r_a|² carries the render's variance.  The step −A⁻¹g is a ratio of unbiased
estimates: its bias is second order in A's relative noise, which falls as 1/(pixels·spp),
whereas the one-render step's bias is first order and does not fall with the pixel count
(tests/test_fit_unbiased.py measures both on a slab with a closed form).  A is not
positive definite in general: in its eigenbasis, an eigenvalue within 2 of its
standard errors (from the blocks' spread) is damped by its SE, the others are kept.

**Step acceptance at common random numbers.**  A trial point is rendered at the *same*
seeds a, b; ΔL = L̂(θ') − L̂(θ) then cancels most of the noise, and its standard error is
measured from the pixel blocks' spread.  A step is rejected only when it made the loss
significantly worse (ΔL > 2·SE); LM raises its damping then, Gauss–Newton halves the step.
That test cannot see a step along the renders' own noise — ΔL at common random numbers
falls along −g of the *same* renders, so such a step always looks like progress — and
where the curvature is small against its noise that step is long: the trial step's
components that lie within their own noise are shrunk first (:func:`shrunk_step`,
positive-part James–Stein on the step's independent noise components), so the fit does
not wander along a direction the images do not yet determine.

**Noise floor, spp schedule, stop.**  z² = gᵀ C⁻¹ g measures the step against its own
render noise; C is estimated from the blocks of ½(J_aᵀr_b − J_bᵀr_a), whose two terms
have the same mean in every block, so that the difference is noise alone.  When
z² < 9n (the step is within about 3 of its standard errors) noise rather than the
distance to the optimum limits the next iterate: the spp is multiplied by ``spp_growth``
up to ``max_spp``.  When z² is within the χ²ₙ range of pure noise at ``max_spp`` the
iterate sits within its noise of the optimum: the fit takes that last step and stops.
The result's covariance is the sandwich M⁻¹ Cov(g) M⁻¹ of that last step in the
unconstrained coordinates u (mapped to θ by dθ/du).  With ``pairs`` = K, an iteration at
K·``sub_spp`` spp or more renders each side as K independent renders at spp/K (for
objectives that can, ``Objective.groupable``, all the iteration's fresh sub-renders of
both sides are the sample groups of one render: one trace of the integrator's passes
instead of 2K, 1.9× less CPU for a 16-spp iteration's Jacobians on the fuzzy ball): their
means are the iteration's J_a, J_b (the same estimator, the same samples' cost), and
their K sub-pairs measure Cov(g) as :func:`pair_estimate` does (the larger of the pixel
blocks' and the sub-pairs' spread, render noise / K, the target's noise kept) — the
error bars then cost no render after the fit.  The full pair's g has at most that
covariance: its terms linear in the noise are the same, its products of two noises
average over K² sub-pair combinations instead of K.  Without sub-pairs, Cov(g) is the
centred spread of the blocks' contributions to g (at the optimum each block's mean
contribution is zero up to the target's noise, so this covers the render noise of the
fit and the target's own noise, both reaching g through r).  Eigen-directions of A whose curvature is below
2 of its standard errors are damped by that SE (a small bias towards shorter steps, only
where A cannot be measured), which also keeps their error bars finite; measured ones are
not damped (damping every direction by the SE of A's diagonal, as before, shortened
the α–density valley's steps ~2× at 4 spp and shrank the error bars).

**Why not optimistix here.**  optimistix's least-squares solvers build their normal
equations from one linearisation of the residual (JVP and its transpose), i.e. J_aᵀJ_a;
they cannot take the cross product of two independent Jacobians, nor accept steps at
common random numbers.  The n×n systems are tiny, so NumPy solves them; optimistix
stays for ``bfgs`` and the fixed-seed ``optx-lm`` / ``optx-gauss-newton``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import FitError

__all__ = ["NormalEquations", "normal_equations", "solve_step", "run_gauss_newton",
           "covariance", "tea", "PairEstimate", "pair_estimate", "curvature_modes",
           "identifiability", "Polish", "polish_step", "combine_polish",
           "jacobian_noise_ratio", "cap_for_noise"]


def tea(a: int, b: int) -> int:
    """A hashed seed (Mitsuba's TEA): consecutive seeds give correlated samples."""
    import mitsuba as mi
    return int(mi.sample_tea_32(int(a) & 0xFFFFFFFF, int(b) & 0xFFFFFFFF)[0])


@dataclass
class NormalEquations:
    """Unbiased normal equations of one Gauss–Newton step (see the module docstring)."""

    A: np.ndarray            # n×n, ½(J_aᵀJ_b + J_bᵀJ_a)
    g: np.ndarray            # n,   ½(J_aᵀr_b + J_bᵀr_a)
    D: np.ndarray            # n,   max(diag A, its SE): LM's damping scale
    cov_g: np.ndarray        # n×n, Cov(g): render and target noise (blocks' spread)
    cov_render: np.ndarray   # n×n, the render noise's part of Cov(g) alone
    loss: float              # r_aᵀr_b (unbiased loss of the expected image)
    blocks: int
    se_A: np.ndarray | None = None   # n, standard error of A's diagonal (blocks)
    se_eig: np.ndarray | None = None  # n, standard errors of A's eigenvalues (blocks)
    _M: np.ndarray | None = None      # the regularised curvature (cached)
    block_A: np.ndarray | None = None  # nb×n×n, the blocks' parts of A (sum: A)
    H: np.ndarray | None = None       # nb×n, blocks of ½(J_aᵀr_b − J_bᵀr_a): g's noise
    K: np.ndarray | None = None       # nb×n×n, blocks of ½(J_aᵀJ_b − J_bᵀJ_a): A·δ's

    def modes(self):
        """:func:`curvature_modes` of A, SEs from the pixel blocks' spread."""
        if self.block_A is None:
            return curvature_modes(self.A, [self.A], self.D)
        return curvature_modes(self.A, self.blocks * self.block_A, self.D)

    def curvature(self) -> np.ndarray:
        """A made positive definite where it is measured, damped where it is noise:
        in A's eigenbasis an eigenvalue above 2 of its standard errors (measured from
        the blocks' spread of vᵀA_b v) is kept as it is, one below is replaced by
        max(λ, 0) + SE (a direction whose curvature is noise is damped, not inverted);
        every eigenvalue is floored at 1e-6 of the largest."""
        if self._M is None:
            self._M = _psd(self.A, se_eig=self.se_eig) if self.se_eig is not None \
                else _psd(self.A, self.se_A)
        return self._M

    @property
    def z2(self) -> float:
        """gᵀCov_render(g)⁻¹g: the gradient against the render noise of this spp (χ²ₙ
        where more samples could not tell the step from zero)."""
        return float(self.g @ _pinv(self.cov_render) @ self.g)


def _block_sums(x: np.ndarray, block: int) -> np.ndarray:
    """Sums of consecutive groups of ``block`` rows of x (m×…): a residual's pixels and
    channels grouped so that correlated entries share a block."""
    m = x.shape[0]
    nb = max(1, m // block)
    head = x[: nb * block].reshape(nb, block, *x.shape[1:]).sum(axis=1)
    if nb * block < m:
        head[-1] += x[nb * block:].sum(axis=0)
    return head


def jacobian_noise_ratio(Js, spp: float = 1) -> np.ndarray:
    """Per column: the Jacobians' per-pixel variance against their signal, ΣVar(J)/ΣJ̄²,
    times ``spp`` (the renders' spp gives R₁, the ratio at one spp), from K ≥ 2
    Jacobians (m×n each) of independent renders at one point; ``inf`` where the signal's
    estimate is not positive.  Numerator and denominator unbiased: with J̄ the mean and
    Var the per-pixel sample variance (K − 1), ΣJ̄² − ΣVar/K for ΣE[J]².  For K = 2 that
    is ½Σ(J_a − J_b)² / ΣJ_aJ_b, which is computed in that form (the spp plan's, whose
    power-of-two cap :func:`mi_hypertex.fit.fit.plan_choice` rounds from it: kept
    bit for bit); K > 2 as :func:`mi_hypertex.fit.objective.precision_floor` measures
    it at the truth."""
    K = len(Js)
    if K < 2:
        raise FitError("jacobian_noise_ratio: needs at least 2 Jacobians")
    if K == 2:
        Ja, Jb = (np.asarray(J, np.float64) for J in Js)
        var = 0.5 * np.square(Ja - Jb).sum(axis=0)
        sig = (Ja * Jb).sum(axis=0)
    else:
        Js = np.asarray(Js, np.float64)
        var = Js.var(axis=0, ddof=1).sum(axis=0)
        sig = (Js.mean(axis=0) ** 2).sum(axis=0) - var / K
    return np.where(sig > 0.0, spp * var / np.maximum(sig, 1e-300), np.inf)


def cap_for_noise(R1max: float, k: int, spp: int, target: float) -> int:
    """The Jacobians' spp cap for the worst column's noise ``R1max`` (R₁, at one spp) and
    ``k`` sub-renders a side: the power of two nearest (in log) to R₁/(k·``target``), at
    least ``spp`` — so the sub-renders' R₁/(k·cap) is about ``target``
    (:data:`mi_hypertex.fit.fit.PLAN_R`; the plan's rule, :func:`~mi_hypertex.fit.fit.
    plan_choice`, and ``run_gauss_newton(replan_cap=…)``'s)."""
    want = R1max / target / k
    return max(int(spp), 1 << max(0, int(round(np.log2(max(want, 1.0))))))


def normal_equations(ra, Ja, rb, Jb, block: int = 3) -> NormalEquations:
    """The estimator of the module docstring from two independent renders."""
    ra, rb = np.asarray(ra, np.float64), np.asarray(rb, np.float64)
    Ja, Jb = np.asarray(Ja, np.float64), np.asarray(Jb, np.float64)
    A = 0.5 * (Ja.T @ Jb + Jb.T @ Ja)
    per = 0.5 * (Ja * rb[:, None] + Jb * ra[:, None])          # m×n contributions to g
    g = per.sum(axis=0)
    G = _block_sums(per, block)
    nb = G.shape[0]
    Gc = G - g / nb
    cov_g = Gc.T @ Gc * (nb / max(nb - 1, 1))
    # J_aᵀr_b and J_bᵀr_a have the same mean block by block: their difference is pure
    # render noise (the target's noise and the signal cancel in it)
    H = _block_sums(0.5 * (Ja * rb[:, None] - Jb * ra[:, None]), block)
    cov_render = H.T @ H
    # … and of A·δ's noise: blocks of ½(J_a,i J_b,j − J_b,i J_a,j) (step_noise)
    K = _block_sums(0.5 * (Ja[:, :, None] * Jb[:, None, :]
                           - Jb[:, :, None] * Ja[:, None, :]), block)
    # the noise of A's diagonal, from the blocks' spread of J_a,ij·J_b,ij
    Ad = _block_sums(Ja * Jb, block)
    se_A = np.sqrt(nb * Ad.var(axis=0, ddof=1)) if nb > 1 else np.zeros(A.shape[0])
    # LM's damping scale: A's diagonal, at least its noise (the one-render diagonal
    # ½(J_aᵀJ_a + J_bᵀJ_b) used before carries Σ Var(J): 19× A for α at 16 spp, so
    # λ·D damped the noisy unknowns' steps ~20 % more than the others')
    D = np.maximum(np.diag(A), se_A)
    # the noise of A's eigenvalues: λ_k = Σ_b v_kᵀ A_b v_k over the blocks' parts A_b
    _, V = np.linalg.eigh(0.5 * (A + A.T))
    parts = _block_sums((Ja @ V) * (Jb @ V), block)                  # nb×n: v_kᵀA_b v_k
    se_eig = np.sqrt(nb * parts.var(axis=0, ddof=1)) if nb > 1 else None
    block_A = _block_sums(0.5 * (Ja[:, :, None] * Jb[:, None, :]
                                 + Jb[:, :, None] * Ja[:, None, :]), block)
    return NormalEquations(A, g, D, cov_g, cov_render, float(ra @ rb), nb, se_A, se_eig,
                           block_A=block_A, H=H, K=K)


def loss_change(ra0, rb0, ra1, rb1, block: int = 3):
    """(ΔL, its standard error): L̂ = r_aᵀr_b at two points rendered at the same seeds."""
    d = np.asarray(ra1) * np.asarray(rb1) - np.asarray(ra0) * np.asarray(rb0)
    blocks = _block_sums(d, block)
    nb = blocks.shape[0]
    return float(d.sum()), float(np.sqrt(nb * blocks.var(ddof=1))) if nb > 1 else 0.0


def _psd(A: np.ndarray, se=None, se_eig=None) -> np.ndarray:
    """A made positive definite: its eigenvalues floored at 1e-6 of the largest (noise
    can make the symmetrised cross product indefinite); with ``se`` (the standard
    errors of A's diagonal) A + diag(se) is used first, so that a direction whose
    curvature is not above its own noise is damped rather than inverted."""
    A = 0.5 * (A + A.T)
    if se is not None:
        A = A + np.diag(np.asarray(se))
    w, V = np.linalg.eigh(A)
    if se_eig is not None:
        se_eig = np.asarray(se_eig)
        w = np.where(w > 2.0 * se_eig, w, np.maximum(w, 0.0) + se_eig)
    top = max(float(w.max()), 0.0)
    floor = max(1e-6 * top, 1e-300)
    return (V * np.maximum(w, floor)) @ V.T


def _pinv(M):
    return np.linalg.pinv(0.5 * (M + M.T), rcond=1e-10)


def solve_step(ne: NormalEquations, lam: float = 0.0) -> np.ndarray:
    """δ = −(A⁺ + λ·diag(D))⁻¹ g, A⁺ = A with its eigenvalues floored."""
    M = ne.curvature() + lam * np.diag(np.maximum(ne.D, 1e-300))
    return -np.linalg.solve(M, ne.g)


def step_noise(ne: NormalEquations, delta) -> np.ndarray:
    """Cov of the render noise of the Newton equation's residual A·δ + g at the step δ:
    the step's error is −M⁻¹(dA·δ + dg) to first order, so this is the noise of δ seen
    through M — the curvature's noise (dA·δ: a noisy off-diagonal of A turns a long,
    well-measured step into a long one along a weak direction) as well as the
    gradient's.  A·δ + g = ½(J_aᵀρ_b + J_bᵀρ_a) with ρ = r + Jδ, the linearised residual
    at the step, so its noise is measured as Cov_render(g) is: from the blocks of the
    antisymmetric ½(J_aᵀρ_b − J_bᵀρ_a), whose mean is zero."""
    if ne.H is None:
        return ne.cov_render
    Hd = ne.H + ne.K @ np.asarray(delta, np.float64)
    return Hd.T @ Hd


def shrunk_step(ne: NormalEquations, lam: float = 0.0, matrix: bool = False):
    """(δ, factors), with ``matrix`` (δ, factors, W): the step −(M + λD)⁻¹g with its components that lie within their own
    noise shrunk.  In the directions w_k that make M_λ = M + λD and the step's noise
    C = :func:`step_noise` diagonal at once (M_λ w = μ C w, wᵀCw = 1), the step is
    Σ_k −(z_k/μ_k)·w_k with independent, unit-variance noise in each z_k (measured:
    sd 1.02–1.04 over 200 seeds of tests/test_fit_step.py's model); each z_k is shrunk by
    max(0, 1 − 1/z_k²) (positive-part James–Stein: E[z_k²] = z̄_k² + 1, the factor
    estimates the part of z_k² that is signal), so a component within its noise
    (|z_k| ≤ 1) is not stepped along at all, a 2σ one by three quarters, a clearly
    measured one — every component far from the optimum — in full.

    Why: at common random numbers ΔL ≈ 2gᵀδ + δᵀAδ *of the same renders*, so a step
    along their noise lowers the very loss it is tested with and is accepted however
    long it is — and where the curvature is small against its noise it is long.
    Measured on the 6-unknown fuzzy ball, seed 1: the 4-spp steps along the
    α–amplitude–frequency combination walked into another basin (114 % off)."""
    n = len(ne.g)
    Ml = ne.curvature() + lam * np.diag(np.maximum(ne.D, 1e-300))
    full = -np.linalg.solve(Ml, ne.g)
    C = step_noise(ne, full)
    C = 0.5 * (C + C.T) + np.eye(n) * (1e-12 * max(float(np.trace(C)) / n, 1e-300))
    L = np.linalg.cholesky(C)
    Li_M = np.linalg.solve(L, Ml)
    mu, U = np.linalg.eigh(np.linalg.solve(L, Li_M.T))      # L⁻¹ M_λ L⁻ᵀ
    z = U.T @ np.linalg.solve(L, ne.g)
    f = np.maximum(0.0, 1.0 - 1.0 / np.maximum(z * z, 1e-300))
    step = -np.linalg.solve(Ml, L @ (U @ (f * z)))
    if not matrix:
        return step, f
    # δ = −W·g with the factors held: W = M_λ⁻¹ L U diag(f) Uᵀ L⁻¹ (= M_λ⁻¹ when f = 1)
    W = np.linalg.solve(Ml, L @ (U * f) @ U.T) @ np.linalg.inv(L)
    return step, f, W


def curvature_rel(ne: NormalEquations) -> float:
    """The largest relative standard error of A's eigenvalues (SE over |λ|, from the
    pixel blocks' spread): how far a chord step with this curvature held may fall short
    of (or overshoot) the optimum along its least measured direction (∞ where unknown)."""
    if ne.se_eig is None:
        return float("inf")
    w = np.linalg.eigvalsh(0.5 * (ne.A + ne.A.T))
    return float(np.max(np.asarray(ne.se_eig) / np.maximum(np.abs(w), 1e-300)))


def covariance(ne: NormalEquations) -> np.ndarray:
    """Covariance of the Gauss–Newton step's end point: A⁻¹ Cov(g) A⁻¹ (sandwich)."""
    Ai = np.linalg.inv(ne.curvature())
    return Ai @ ne.cov_g @ Ai


def noise_level(n: int) -> float:
    """The z² below which a gradient is indistinguishable from noise: the χ²ₙ mean plus
    two of its standard deviations."""
    return n + 2.0 * math.sqrt(2.0 * n)


@dataclass
class GNInfo:
    message: str
    cov_u: np.ndarray | None
    spp: int
    iterations: int
    rejected: int
    log: list
    identifiability: list | None = None
    modes: list | None = None        # curvature_modes of the last iteration
    modes_spp: int = 0               # … measured at this spp
    #: (K, spp of each) when ``cov_u`` comes from the last iteration's own K sub-pairs
    #: (:func:`endpoint_covariance`): the error bars need no more renders
    pairs: tuple | None = None
    #: True when the fit stopped at its noise floor (the step within its own noise at
    #: max spp) or by ``precision``; False when the budget or the iteration count
    #: stopped it, where the error bars measure the last step's render noise only
    converged: bool = False
    #: the polishing step (``end_polish``): spp, groups, accepted, why, its traces
    polish: dict | None = None


#: Sample groups the polishing step's residual render is developed as (its covariance
#: from their spread: G − 1 degrees of freedom besides the pixel blocks')
POLISH_GROUPS = 8
#: The most spp of one polishing render (larger: several renders at other seeds) and of
#: the whole step
POLISH_CHUNK = 2048
POLISH_MAX_SPP = 16384
#: Without a time budget, the polishing step's spp over the last iteration's
POLISH_GROWTH = 4
#: With a time budget the polish is anytime: at most POLISH_STAGES chord steps, the
#: first from POLISH_FIRST × the last pair's spp of residuals, each next stage
#: POLISH_STAGE_GROWTH × the one before, the last from all the time then left
POLISH_STAGES = 8
POLISH_FIRST = 4
POLISH_STAGE_GROWTH = 4
#: With one, the fit may polish instead of rendering its next iteration (at s spp)
#: where the last step was within its noise, the time left pays for at least this × s
#: spp of residual, and the predicted covariance is smaller (:func:`run_gauss_newton`'s
#: ``polish_now``)
POLISH_EARLY = 4
#: … and earlier than the last iteration the budget leaves room for where the held
#: curvature is measured to this relative precision (:func:`curvature_rel`)
POLISH_CURVATURE = 0.25
#: … and, with such a curvature, right after an accepted step (not only after one
#: within its noise): the iteration that would only find the step within its noise
#: is replaced by the polish's first stage
POLISH_AFTER_STEP = True
#: … and before the Jacobians' spp cap binds where the curvature is measured so
#: (more precise Jacobians would change a step by less than that): off — the fuzzy
#: ball's 2 unknowns, seed 1, reached 2 % at 9.9 CPU s instead of 11.4 (under load);
#: on tests/test_fit_polish.py's model (80 cases, budget 12) it was better with
#: uncapped Jacobians (rms 0.0049 / 0.0072 against 0.0060 / 0.0101) but worse with
#: Jacobians capped at 8 (0.0051 / 0.0081 against 0.0039 / 0.0063)
POLISH_UNCAPPED = False


class _Pair:
    """One iteration's two independent renders at θ, each side the spp-weighted mean of
    renders at several (seed, spp) — K sub-pairs of spp/K each, one of them possibly
    the previous iteration's pair at the same θ (see :func:`run_gauss_newton`)."""

    def __init__(self, subs):
        # [((specs_a, ra, Ja), (specs_b, rb, Jb))], equal spp; a spec is (seed, spp) of
        # a render, or (seed, spp, group, groups): one sample group of a render at spp
        self.subs = subs

    @property
    def spp(self) -> int:
        return sum(_spec_spp(sp) for sp in self.subs[0][0][0]) * len(self.subs)

    def side(self, k):
        r = np.mean([sub[k][1] for sub in self.subs], axis=0)
        J = np.mean([sub[k][2] for sub in self.subs], axis=0)
        return r, J

    def specs(self, k):
        return [spec for sub in self.subs for spec in sub[k][0]]


def _spec_spp(spec) -> int:
    """The samples per pixel a spec of :class:`_Pair` stands for."""
    return spec[1] // spec[3] if len(spec) == 4 else spec[1]


def run_gauss_newton(objective, u0, bounds, recorder, *, damped: bool = True,
                     iterations: int = 30, spp: int = 4, max_spp: int = 64,
                     spp_growth: int = 4, seed: int = 1, time_budget: float | None = None,
                     max_step: float = 1.5, first_step: float = 0.5, block: int = 3,
                     check_columns=None, names=None, notify=None, reserve=None,
                     pairs: int = 0, sub_spp: int = 4, precision: float | None = None,
                     average_ends: bool = False, end_polish: bool = False,
                     aim: float | None = None, spp_limit: int | None = None,
                     polish_average: bool = False, replan_cap: float | None = None):
    """Levenberg–Marquardt (``damped``) or Gauss–Newton on the unbiased normal equations;
    returns (u, :class:`GNInfo`).  The steps are kept inside a trust radius in u that
    starts at ``first_step`` (a log parameter changes by at most e^0.5 = 1.65×), doubles
    after a step that delivered at least a quarter of its predicted decrease, up to
    ``max_step``, and shrinks to a quarter of a rejected step; ``check_columns``:
    called with the first Jacobians (u coordinates) before any step; ``names`` (the
    unknowns' names) and ``notify`` (a callable taking a message): every iteration's
    curvature is checked by :func:`identifiability` (``early``: confidently small
    directions only) and each new combination the images do not determine is reported
    at once through ``notify`` (and in ``GNInfo.identifiability``).

    **Error bars from the fit's own renders** (``pairs`` = K ≥ 2): an iteration at
    K·``sub_spp`` spp or more renders each side as K renders at spp/K (the same samples'
    worth: a render's cost is linear in its spp) whose means are that iteration's
    Jacobians — the estimator is the same — and whose K independent sub-pairs measure
    the covariance of its gradient (:func:`pair_estimate`); the covariance of the
    step's end point (:func:`endpoint_covariance`) is then the result's error bar, with
    no renders after the fit.  When the spp grows by K at a point that did not move,
    the previous iteration's pair is one of the K sub-pairs of the next: growing costs
    (K − 1)/K of an iteration, not one.

    **Time budget**: before each iteration its cost is predicted from the measured cost
    per spp of Jacobians and residuals (2 Jacobians, the trial residuals, the final
    loss, and ``reserve(spp)`` Jacobian·spp units of error-bar renders where this
    iteration gives none of its own); an iteration that would end past ``time_budget``
    is not started.

    **The mean of the end points** (``average_ends``, with sub-pairs; off by default: in
    the fuzzy ball's benchmark fits of 2026-12-25 no fit had two iterations at max spp, so
    its gain there is not measured; on tests/test_fit_step.py's model it cut the weak
    unknown's rms error 0.057 → 0.039 with error bars that cover): every iteration at
    ``max_spp`` whose undamped step lies inside the trust radius gives an end point
    u − M⁻¹g, in the linear regime u* plus that iteration's own render noise (fresh
    renders) plus the target's (common to all); with two or more, the result is their
    mean and its covariance :func:`mean_end_point`'s (the common target noise and the
    carried error of consecutive end points included as cross terms).

    **Precise enough** (``precision``): after a step from an iteration with sub-pairs,
    the fit stops when every unknown's standard error at the step's end point is at
    most ``precision``·|θ| — more samples would only refine what is already known to
    that relative precision (an unknown at θ = 0 never passes: the noise floor of
    ``max_spp`` stops the fit then).

    **Re-planned from the fit's own noise** (``aim``, ``spp_limit``): at the noise floor
    of ``max_spp`` the fit converges only where the end point's *measured* standard
    errors (:func:`endpoint_covariance` from this iteration's renders) are all within
    ``aim``·|θ|; otherwise, while ``max_spp`` < ``spp_limit`` and the grown iteration
    fits the budget, ``max_spp`` grows by ``spp_growth`` and the fit goes on (the plan's
    max_spp is a prediction from the start point: on the fuzzy ball's 4 unknowns, seed
    4, it predicted density's SE 5× too small and the fit "converged" at 256 spp with
    40 of its 105 s left, 5.1 % off).

    **The budget used to the end** (``end_polish``): where the budget stops the fit (the
    next iteration would end past it), at the iteration cap, or where it converged at
    ``spp_limit`` (or could not grow within the budget) with a measured SE above
    ``aim``, the time left (less the final loss's render) goes to one residual render
    at the largest spp it pays for — priced by the residuals' measured cost per spp,
    developed as its sample groups — and the chord step with the last iteration's
    Jacobian held (:func:`polish_step`: unbiased to first order, the Jacobian's noise
    enters at second order).  It is taken only where it stays inside the trust radius
    and its covariance (measured from that render's own groups) has a smaller relative
    trace than the current point's; the result's covariance is then the polished
    point's (``polish_average``: the best linear combination of the two points,
    :func:`combine_polish`).  With a budget the polish is anytime: chord steps in
    stages of growing spp (``POLISH_FIRST``, ``POLISH_STAGE_GROWTH``, at most
    ``POLISH_STAGES``), each stage's point recorded as an accepted iterate, each step
    from all the polish's residuals so far carried to the current point; and it may
    start in place of the next iteration (``polish_now``: POLISH_EARLY,
    POLISH_CURVATURE, POLISH_AFTER_STEP).

    **The Jacobians' cap re-planned** (``replan_cap`` = the target R, e.g. PLAN_R; off:
    None): with an objective whose Jacobians are capped (``jacobian_cap``, SplitSpp), each
    iteration's fresh Jacobians (2 or more independent renders at one point) measure R₁
    there (:func:`jacobian_noise_ratio`); where the smaller of this and the last
    iteration's R₁ asks for a larger cap (:func:`cap_for_noise`, k the sub-renders of an
    iteration at ``max_spp``) the cap is raised to it, never lowered, at most to a
    sub-render's spp at ``max_spp`` (the plan measured R₁ once, at the start: the fur
    ball's density had R₁ ≈ 27 there and ≈ 120 at the truth).  A pair whose Jacobians
    the old cap limited (and the new would not) is not carried into the next
    iteration."""
    u = np.asarray(u0, np.float64).copy()
    n = len(u)
    # the trust radius is measured in u scaled per unknown: 1 for log/logistic ones
    # (relative changes), the start's magnitude for unbounded ones (offsets, amplitudes)
    scales = np.array([max(abs(float(x)), 1.0) if b.kind == "identity" else 1.0
                       for b, x in zip(bounds, u)])
    lam = 1e-2 if damped else 0.0
    radius = float(first_step)
    log, rejected = [], 0
    cur_spp = int(spp)
    max_spp = max(int(max_spp), cur_spp)
    cov_u, message, used = None, "", None
    it = 0
    weak = []
    # budget-clock seconds per spp of one Jacobian and of one residual (last measured);
    # trial residual renders per iteration (running mean)
    rate = {"jac": None, "res": None, "trials": 1.0}

    # the first renders compile the kernels (measured: 40 s of CPU for the fireball's
    # first Jacobian, 2 s after; until 6872a6d every new spp compiled them again, since
    # then only the first does): rates are priced from renders at an spp already seen
    # (cautious now), else the error bars' reserve stopped the fit after one iteration
    priced = {"jac": set(), "res": set()}
    # an objective whose Jacobians are capped at ``jacobian_cap`` spp (SplitSpp) renders
    # a residual_jacobian at s spp as a residual at s (one render) plus a
    # Jacobian at min(s, cap): "jac" is priced per Jacobian spp, the residual's part at
    # the residual rate (pricing the whole per nominal spp predicted a 256-spp iteration
    # at 4× its cost and stopped the fit before it)
    cap = getattr(objective, "jacobian_cap", None)

    def jac_spp(s):
        return min(s, cap) if cap else s

    def res_rate():
        """Seconds per spp of a residual: measured, else a tenth of a Jacobian's."""
        return rate["res"] if rate["res"] is not None else 0.1 * rate["jac"]

    def side_cost(s):
        """Predicted budget-clock seconds of one residual_jacobian at s spp."""
        return rate["jac"] * jac_spp(s) + (res_rate() * s if cap else 0.0)

    def price(kind, spent, spp_total, spps):
        seen = priced[kind]
        if kind == "jac" and cap:
            spent -= (rate["res"] or 0.0) * spp_total
            spp_total = float(jac_spp(int(spp_total)))
            spent = max(spent, 0.0)
        if spp_total and (spps <= seen or rate[kind] is None):
            rate[kind] = spent / spp_total
        seen.update(spps)

    def timed(kind, fn, *args, spp_total, spps):
        t = recorder.elapsed
        out = fn(*args)
        price(kind, recorder.elapsed - t, spp_total, spps)
        return out

    def split(total):
        K = int(pairs)
        return K if K >= 2 and total % K == 0 and total // K >= sub_spp else 1

    def render_side(theta, chain, sd, sp):
        """One side of a fresh sub-pair: ([(seed, spp)], r, J in u)."""
        objective.spp = sp
        r, J = objective.residual_jacobian(theta, sd)
        return [(sd, sp)], np.asarray(r, np.float64), J * chain[None, :]

    # an iteration's fresh sub-pairs, both sides, as the 2F sample groups of one render
    # (one trace of the primal and of each replay, where 2F renders paid 2F; sides a and
    # b are groups 2k and 2k + 1): objectives that can (Objective.groupable: path
    # replay, an independent sampler)
    grouped = callable(getattr(objective, "residual_jacobian_groups", None)) and \
        bool(getattr(objective, "groupable", lambda: False)())

    def group_pairs(theta, chain, sd, s, F):
        """F fresh sub-pairs at s spp: one render at 2F·s, by sample group."""
        G = 2 * F
        objective.spp = G * s
        t = recorder.elapsed
        out = objective.residual_jacobian_groups(theta, sd, G)
        # priced per sub-pair side, as ahead() predicts them (side_cost)
        price("jac", (recorder.elapsed - t) / G, float(s), {jac_spp(s)})
        sides = [([(sd, G * s, k, G)], np.asarray(r, np.float64), J * chain[None, :])
                 for k, (r, J) in enumerate(out)]
        return [(sides[2 * f], sides[2 * f + 1]) for f in range(F)]

    def residual_side(theta, specs, groups=None):
        # a spec's residual: a render's, or its sample group's (one render for all the
        # groups of one render: cached in ``groups``, which both sides of a pair share),
        # weighted by the samples it stands for
        w = np.array([_spec_spp(sp) for sp in specs], np.float64)
        out = 0.0
        groups = {} if groups is None else groups
        for spec, wk in zip(specs, w / w.sum()):
            if len(spec) == 4:
                sd, sp, k, F = spec
                if (sd, sp) not in groups:
                    objective.spp = sp
                    groups[(sd, sp)] = objective.residual_groups(theta, sd, F)
                r = groups[(sd, sp)][k]
            else:
                sd, sp = spec
                objective.spp = sp
                r = objective.residual(theta, sd)
            out = out + wk * r
        return out

    def renders(theta, chain, it, carry):
        """The iteration's _Pair: K sub-pairs at cur_spp/K (the carried pair first)."""
        K = split(cur_spp)
        s = cur_spp // K
        subs = []
        # (replan_cap: a pair whose Jacobians another cap limited is not carried)
        if carry is not None and carry.spp == s and K > 1 and \
                jac_spp(s) == min(s, getattr(carry, "cap", cap) or s):
            subs.append(((carry.specs(0), *carry.side(0)), (carry.specs(1), *carry.side(1))))
        fresh = 0
        F = K - len(subs)
        if grouped and F >= 1:
            subs += group_pairs(theta, chain, tea(seed, 2 * it), s, F)
            return _mark(_Pair(subs), K - F, s), 2 * s * F
        for k in range(len(subs), K):
            sa, sb = tea(seed, 2 * it), tea(seed, 2 * it + 1)
            if k:
                sa, sb = tea(sa, k), tea(sb, k)
            # each side priced alone: side a may compile (a process's first renders), b not
            subs.append(tuple(timed("jac", render_side, theta, chain, sd, s,
                                    spp_total=float(s), spps={jac_spp(s)})
                              for sd in (sa, sb)))
            fresh += 2 * s
        return _mark(_Pair(subs), K - F, s), fresh

    def _mark(pair_, carried, s):
        pair_.cap, pair_.carried, pair_.sub = cap, carried, s
        return pair_

    last_R = [None]                 # replan_cap: the last iteration's R₁ (per column)

    def replan(pair_, entry_):
        """replan_cap: R₁ from the pair's fresh Jacobians, the cap raised to follow it."""
        nonlocal cap
        fresh_subs = pair_.subs[pair_.carried:]
        Js = [side[2] for sub in fresh_subs for side in sub]
        if len(Js) < 2:
            return
        R = jacobian_noise_ratio(Js, jac_spp(pair_.sub))
        entry_["R1"] = R.tolist()
        prev, last_R[0] = last_R[0], R
        if prev is None:
            return
        both = np.minimum(prev, R)
        if not np.all(np.isfinite(both)):
            return
        k = split(max_spp)
        top = max_spp // k
        new = min(cap_for_noise(float(np.max(both)), k, spp, replan_cap), top)
        if new > cap:
            entry_["jacobian_cap"] = new
            cap = new
            objective.jacobian_cap = new

    def residuals(theta, pair):
        # both sides timed together: where they are groups of one render, side a's call
        # renders both
        cache = {}
        return timed("res", lambda: tuple(residual_side(theta, pair.specs(k), cache)
                                          for k in (0, 1)),
                     spp_total=2.0 * pair.spp,
                     spps={jac_spp(_spec_spp(sp)) for sp in pair.specs(0)})

    def ahead(next_spp, carry_spp):
        """Predicted budget-clock seconds of the next iteration and what must follow it."""
        if rate["jac"] is None:
            return 0.0
        res = res_rate()
        if next_spp == 0:        # one more trial at this spp, then the final loss
            return 3 * cur_spp * res
        K = split(next_spp)
        s = next_spp // K
        fresh = K - (1 if K > 1 and carry_spp == s else 0)      # sub-pairs to render
        cost = 2 * fresh * side_cost(s) + (2 * rate["trials"] + 1) * next_spp * res
        if K == 1 and reserve is not None:
            cost += reserve(next_spp) * rate["jac"]
        return cost

    def over_budget(next_spp, carry_spp):
        return time_budget is not None and \
            recorder.elapsed + ahead(next_spp, carry_spp) > time_budget

    def pair_cov(pair, ne, lam_, W=None):
        """The covariance of the point the last step (δ = −W·g) reached from this pair:
        :func:`endpoint_covariance` with :func:`end_noise`."""
        nonlocal used
        if len(pair.subs) < 2:
            used = None
            if W is None and not lam_:
                return covariance(ne)
            return endpoint_covariance(ne, ne.cov_g, lam_, W)
        subs = [normal_equations(a[1], a[2], b[1], b[2], block) for a, b in pair.subs]
        used = (len(subs), pair.spp // len(subs))
        return endpoint_covariance(ne, end_noise(ne, subs), lam_, W)

    def rel_weights(at_u):
        """(dθ/du / θ)² per unknown at ``at_u`` (θ taken as 1 where it is 0): a
        covariance in u times these is relative to θ."""
        th = np.abs(_theta(bounds, at_u))
        return (_chain(bounds, at_u) / np.where(th > 0, th, 1.0)) ** 2

    def rel_se(cov, at_u):
        """Each unknown's standard error at ``at_u`` over |θ| (over 1 where θ = 0)."""
        return np.sqrt(np.maximum(np.diag(cov), 0.0) * rel_weights(at_u))

    polished = {}

    def finish(u_, cov_, why):
        """(u, covariance) after the polishing steps (``end_polish``: the docstring)."""
        if not end_polish or pair is None or ne is None or cov_ is None or \
                rate["jac"] is None:
            return u_, cov_
        at, res, G = pair.spp, res_rate(), POLISH_GROUPS
        unit = G * int(sub_spp)

        def left():
            # the time left, less the final loss's render at the fit's final spp
            return time_budget - recorder.elapsed - 1.2 * res * at

        if time_budget is not None:
            S = int(left() / (1.1 * res)) if res > 0 else 0
        else:
            S = POLISH_GROWTH * at
        S = min(S, POLISH_MAX_SPP)
        polished.update(reason=why, spp=int(max(S, 0)), accepted=False)
        if S - S % unit < max(at, unit):
            polished["event"] = f"no polishing step: the time left pays for {max(S, 0)} spp"
            return u_, cov_
        theta = _theta(bounds, u_)
        t0 = recorder.elapsed
        Ja_, Jb_ = pair.side(0)[1], pair.side(1)[1]
        Jh = 0.5 * (Ja_ + Jb_)

        def step(rs_, u0_, cov0_, shift=None):
            """(ok, pol, u, cov, …) of the chord step from u0_ with the residuals rs_."""
            pol = polish_step(Jh, ne, rs_, cov0_, block, shift=shift)
            wrel = rel_weights(u0_)
            d, cov_new = pol.delta, pol.cov
            if polish_average:
                Lam, cov_new = combine_polish(cov0_, pol, ne)
                d = Lam @ pol.delta
            tr_cur = float(np.sum(np.diag(cov0_) * wrel))
            tr_pol = float(np.sum(np.diag(cov_new) * wrel))
            length = float(np.linalg.norm(d / scales))
            ok = bool(np.all(np.isfinite(d)) and np.all(np.isfinite(cov_new))
                      and length <= radius and tr_pol < tr_cur)
            if not ok:
                return ok, pol, u0_, cov0_, tr_cur, tr_pol, length
            return ok, pol, _clip_u(u0_ + d, bounds), cov_new, tr_cur, tr_pol, length

        def render(per, c):
            """G residual groups of one render at ``per`` spp at θ (its c-th seed)."""
            sd = tea(seed, 700001 + c)
            if grouped:
                objective.spp = per
                return [np.asarray(r, np.float64)
                        for r in objective.residual_groups(theta, sd, G)]
            objective.spp = per // G
            return [np.asarray(objective.residual(theta, tea(sd, k)), np.float64)
                    for k in range(G)]

        rs, c, stages, S_stage, steps, cov_prev = [], 0, 0, 0, [], cov_
        shift_end = None
        polished["cov_start"] = np.asarray(cov_, np.float64).tolist()
        if time_budget is None:
            # one step from S spp at u, in renders of at most POLISH_CHUNK
            per = min(POLISH_CHUNK, S)
            per -= per % unit
            for _ in range(-(-S // per)):
                rs += render(per, c)
                c += 1
                S_stage += per
        else:
            # anytime stages (POLISH_STAGES chord steps at most): the first from
            # POLISH_FIRST × the last pair's spp of residuals, each next stage
            # POLISH_STAGE_GROWTH × larger, the last taking all the time then left; each
            # accepted step is where the fit stands from then on (recorded as an iterate:
            # the time to an error level sees it), the next stage renders at its end
            # point — the held curvature's noise leaves part of the distance to the
            # optimum after one step (its contraction I − M⁻¹JhᵀJ̄), which each further
            # step cuts again (the fuzzy ball's 4 unknowns, seed 4: a step of 7.6 % along
            # the α–density valley from a curvature capped at 8 spp).  No stage's samples
            # are lost: every step uses all the residuals rendered so far, each carried
            # to the current point u by the held Jacobian, r_k + Jh·(u − u_k), with the
            # gradient's part of that shift, JhᵀJh·Δ, replaced by the unbiased A·Δ
            # (½(J_aᵀJ_b + J_bᵀJ_a): JhᵀJh carries the Jacobians' own variance) — so the
            # last step is that of all the polish's samples, as one stage's would be.
            # All renders have one spp (the groups are then equal: their plain mean is
            # the efficient one, their spread its covariance)
            size = max(POLISH_FIRST * at, unit)
            size -= size % unit
            per = max(min(POLISH_CHUNK, size // 4) // unit * unit, unit)
            cost_spp = 1.1 * res
            kept = []           # (u_k, its renders' groups), every render of the polish
            bias = Jh.T @ Jh - ne.A

            def carried():
                """Every group carried to u_, and the gradient's correction."""
                out, du = [], np.zeros(len(u_))
                for uk, gs in kept:
                    shift = Jh @ (u_ - uk)
                    out += [r + shift for r in gs]
                    du = du + len(gs) * (u_ - uk)
                return out, -bias @ (du / max(len(out), 1))

            S_all = 0
            while True:
                R = int(left() / cost_spp) if cost_spp > 0 else 0
                R = min(R, POLISH_MAX_SPP - S_all)
                R -= R % per
                if R < per:
                    break
                last = stages + 1 >= POLISH_STAGES or R < 2 * size
                # the last stage renders while another render fits by its own measured
                # cost (the priced rate, from the fit's smaller renders, carries their
                # per-render overhead: 2× too dear on tests/test_fit_polish.py's model),
                # with half a render to spare (a render's cost varies under load: at
                # 1.05 the headline fits ended 0.2 s past their 105 CPU s)
                n_r = max((R if last else size) // per, 1)
                done, new = 0, []
                while done < n_r or last:
                    if done and (1.5 * cost_spp * per > left() or
                                 S_all + per > POLISH_MAX_SPP):
                        break
                    t1 = recorder.elapsed
                    new += render(per, c)
                    c += 1
                    done += 1
                    S_stage += per
                    S_all += per
                    cost_spp = max((recorder.elapsed - t1) / per, 1e-300)
                if not done:
                    break
                kept.append((u_.copy(), new))
                rs, shift = carried()
                ok, pol, u_s, cov_s, *_ = step(rs, u_, cov_, shift)
                if ok and not last:
                    recorder.record(pol.loss, _theta(bounds, u_s), spp=S_all,
                                    kind="accepted")
                    steps.append(S_all)
                    cov_prev = cov_
                    u_, cov_, theta = u_s, cov_s, _theta(bounds, u_s)
                    S_stage, stages = 0, stages + 1
                size *= POLISH_STAGE_GROWTH
                if last:
                    break
            rs, shift_end = carried() if kept and S_stage else ([], None)
        total = S_stage if time_budget is None else S_all
        objective.spp = at

        def record(groups, accepted, n_stages, cov_before, **last_step):
            """What the polish did (``polished``: one shape with or without a last
            render; ``last_step``: that render's step, where there is one)."""
            polished.update(spp=int(total), groups=groups, **last_step,
                            radius=float(radius), accepted=accepted,
                            theta_before=theta.tolist(), stages=n_stages,
                            cov_before=np.asarray(cov_before, np.float64).tolist())
        if not rs:
            # every stage's step taken (the time left paid for no last render)
            record(0, bool(steps), stages, cov_prev)
            polished["event"] = (f"polished: chord steps after {', '.join(map(str, steps))}"
                                 " spp of residuals in all, the last Jacobian held"
                                 if steps else "no polishing step: no render fitted")
            return u_, cov_
        price("res", recorder.elapsed - t0, float(total), {jac_spp(per // G)})
        ok, pol, u_new, cov_new, tr_cur, tr_pol, length = step(rs, u_, cov_, shift_end)
        record(len(rs), ok or bool(steps), stages + int(ok), cov_, length=length,
               trace_before=tr_cur, trace_after=tr_pol, rho=pol.rho)
        earlier = (f"chord steps after {', '.join(map(str, steps))} spp, then "
                   if steps else "")
        if not ok:
            why_not = ("outside the trust radius" if length > radius else
                       "its covariance is not smaller" if np.isfinite(tr_pol) else
                       "not finite")
            polished["event"] = (f"polishing: {earlier}the step at {total} spp "
                                 f"rejected: {why_not}")
            recorder.record(pol.loss, _theta(bounds, _clip_u(u_ + np.nan_to_num(
                pol.delta), bounds)), spp=total, kind="trial")
            return u_, cov_
        polished["event"] = (f"polished: {earlier}residuals at {total} spp "
                             f"({c} render(s) in all, {len(rs)} groups), the last "
                             "Jacobian held")
        recorder.record(pol.loss, _theta(bounds, u_new), spp=total,
                        kind="accepted")
        return u_new, cov_new

    def polish_now():
        """Whether to polish now rather than render the next iteration (``end_polish``
        with a budget), where the last iteration found its step within its noise (z² <
        9n: it grew the spp and took no step), the next iteration's Jacobians would
        be no more precise than the last (their spp cap binds already) and it would be
        the last that fits the budget: by the predicted trace (relative to θ)
        of the end point's covariance, its render part M⁻¹RM⁻¹ (R = the last pair's
        Cov_render(g), as of 2·its spp of residual samples) scaled to the polish's
        residual spp, plus the held curvature's part M⁻¹·Cov(dA·δ)·M⁻¹ (δ the pending
        step), against the next iteration's — its pair's residual samples or the
        polish it leaves time for, whichever is larger, and its curvature noise scaled
        by the Jacobians' spp (capped or not).  The target's noise is common to both."""
        if not (end_polish and time_budget is not None and
                (noise_step or (POLISH_AFTER_STEP and stepped)) and
                pair is not None and ne is not None and rate["jac"] is not None
                and ne.K is not None):
            return False
        if not noise_step and not curvature_rel(ne) <= POLISH_CURVATURE:
            # after a step (not yet known to be within its noise): only with a
            # well-measured curvature
            return False
        res = res_rate()
        if not res > 0:
            return False
        left = time_budget - recorder.elapsed - 1.2 * res * pair.spp
        S_now = left / (1.1 * res)
        if S_now < POLISH_EARLY * cur_spp:
            return False
        if left > ahead(cur_spp, pair.spp) + ahead(cur_spp, 0) and \
                not curvature_rel(ne) <= POLISH_CURVATURE:
            # while two more iterations fit, only a well-measured curvature is held
            # for the anytime polish (the fuzzy ball's 2 unknowns, seed 2, polished
            # from 16 spp at 8 CPU s reached 2 % at 68 CPU s instead of 10.6)
            return False
        S_next = max(left - ahead(cur_spp, pair.spp), 0.0) / (1.1 * res)
        Mi = np.linalg.inv(ne.curvature())
        w = rel_weights(u)
        tr_R = float(np.sum(w * np.diag(Mi @ ne.cov_render @ Mi)))
        Kd = ne.K @ solve_step(ne, 0.0)
        tr_A = float(np.sum(w * np.diag(Mi @ (Kd.T @ Kd) @ Mi)))

        def jac_total(sp):
            k = split(sp)
            return k * jac_spp(sp // k)

        # after a step the next iteration renders at this spp, and the one after it (if
        # that finds the step within its noise) at the grown spp: compare with that
        grown = cur_spp if noise_step else min(max_spp, cur_spp * spp_growth)
        jr = jac_total(pair.spp) / max(jac_total(grown), 1)
        if jr < 1.0 and not (POLISH_UNCAPPED and curvature_rel(ne) <= POLISH_CURVATURE):
            # the next iteration's Jacobians would be more precise (not yet at their
            # cap): its curvature and the distance it covers are worth more than a
            # residual's samples (measured: the fuzzy ball's 2 unknowns polished from a
            # 4-spp pair ended 3.4 % off, from a 16-spp pair reached 2 % at 77 CPU s
            # instead of 15.6)
            return False
        now = 2.0 * pair.spp / S_now * tr_R + tr_A
        nxt = 2.0 * pair.spp / max(S_next, 2.0 * cur_spp) * tr_R + jr * tr_A
        return now < nxt

    carry, pair, ne, trials = None, None, None, 0
    ends = []            # (end point u, pair, ne) of the iterations at max spp
    noise_step = False   # the last iteration grew the spp instead of taking its step
    stepped = False      # the last iteration took a step
    W_step = None        # the last step's −∂δ/∂g (endpoint_covariance)
    converged = False
    for it in range(iterations):
        early = bool(it) and polish_now()
        if it and (early or over_budget(cur_spp, carry.spp if carry is not None else 0)):
            message = (f"stopped by the time budget after {it} iterations (the next, at "
                       f"{cur_spp} spp, would end past it)") if not early else (
                f"stopped after {it} iterations to polish: the last step was "
                + ("within its noise" if noise_step else "taken with a curvature "
                   "measured to its precision (curvature_rel)")
                + f", and a residual with the time left is predicted to give a "
                f"smaller covariance than the next iteration at {cur_spp} spp")
            if noise_step:
                # the last iteration grew the spp and did not step: its step is the
                # estimate now (a noise-sized one; its covariance is the error bar)
                u = _clip_u(u + _trust(solve_step(ne, 0.0), radius, scales), bounds)
                log[-1]["event"] += "; stepped at the budget's end"
                cov_u = pair_cov(pair, ne, 0.0)
            else:
                cov_u = pair_cov(pair, ne, log[-1].get("lambda_step", 0.0), W_step)
            u, cov_u = finish(u, cov_u, "budget")
            break
        noise_step = stepped = False
        theta = _theta(bounds, u)
        chain = _chain(bounds, u)
        pair, fresh = renders(theta, chain, it, carry)
        carry = None
        ra, Ja = pair.side(0)
        rb, Jb = pair.side(1)
        if it == 0 and check_columns is not None:
            check_columns(Ja, Jb)
        ne = normal_equations(ra, Ja, rb, Jb, block)
        entry_cap = {}
        if replan_cap is not None and cap:
            replan(pair, entry_cap)
        if names is not None:
            # every iteration until reported: a confidently small curvature (its upper
            # bound below `small`), named as soon as the spp can show it
            for item in identifiability(ne.modes(), names, early=True):
                if any(set(item["names"]) == set(w["names"]) for w in weak):
                    continue
                item["stage"] = f"iteration {it + 1} ({cur_spp} spp)"
                weak.append(item)
                if notify is not None:
                    notify(f"{item['message']} (measured at iteration {it + 1}, "
                           f"{cur_spp} spp)")
        recorder.step()
        recorder.record(ne.loss, theta, spp=cur_spp)
        z2 = ne.z2
        entry = {"iteration": it, "spp": cur_spp, "loss": ne.loss, "z2": z2, "lambda": lam,
                 "theta": theta.tolist(), "subpairs": len(pair.subs),
                 "rendered_spp": fresh, "curvature_rel": curvature_rel(ne), **entry_cap}
        if average_ends and cur_spp >= max_spp and len(pair.subs) >= 2:
            # this iteration's undamped end point u − M⁻¹g: in the linear regime (the
            # step inside the trust radius) u* + its own render noise (+ the target's)
            full = solve_step(ne, 0.0)
            if float(np.linalg.norm(full / scales)) <= radius:
                ends.append((_clip_u(u + full, bounds), pair, ne))
                entry["end_point"] = _theta(bounds, ends[-1][0]).tolist()
        if z2 < noise_level(n) and cur_spp >= max_spp:
            # at the noise floor of the largest spp: the last (noise-sized) GN step
            # is the estimate; its sandwich covariance is the error bar
            u_end = _clip_u(u + _trust(solve_step(ne, 0.0), radius, scales), bounds)
            cov_end = pair_cov(pair, ne, 0.0)
            worst_se = float(np.max(rel_se(cov_end, u_end))) if aim is not None else 0.0
            imprecise = aim is not None and not worst_se <= aim
            grow = min(int(spp_limit or 0), cur_spp * spp_growth)
            if imprecise and grow > cur_spp and not over_budget(grow, pair.spp):
                # the measured SEs, not the plan's prediction, decide: more samples
                max_spp = cur_spp = grow
                carry, noise_step = pair, True
                entry["event"] = (f"at the noise floor but the measured relative SE "
                                  f"{worst_se:.3g} > {aim:g}: max spp -> {cur_spp}, "
                                  "no step")
                log.append(entry)
                continue
            u, cov_u = u_end, cov_end
            entry["event"] = "converged: step within its noise at max spp"
            log.append(entry)
            message = (f"converged after {it + 1} iterations: the step is within its "
                       f"own noise at {cur_spp} spp (z² = {z2:.3g} < "
                       f"{noise_level(n):.3g})")
            converged = True
            if imprecise:
                u, cov_u = finish(u, cov_u, f"measured relative SE {worst_se:.3g} > {aim:g}")
            break
        if z2 < 9.0 * n and cur_spp < max_spp:
            # the step is within ~3 of its standard errors: noise, not the distance to
            # the optimum, limits the next iterate — more samples from here on, and no
            # step on this noise (measured: such steps at 4 spp sent density from 7 %
            # to 15 % off, then cost an iteration at 16 spp to undo); this pair stays
            # one of the next iteration's sub-pairs (trying its shrunk step all the same
            # was measured worse on the 2-unknown fuzzy ball, seed 1: 22.3 against 17.1
            # CPU s to 2 % — the small step lost the carried pair)
            cur_spp = min(max_spp, cur_spp * spp_growth)
            carry, noise_step = pair, True
            entry["event"] = f"step within 3 SE of its noise: spp -> {cur_spp}, no step"
            log.append(entry)
            continue
        # trial steps at common random numbers, inside a trust radius in u, along the
        # step's measured part (its components within their noise shrunk: shrunk_step)
        accepted, trials = False, 0
        W_step = np.zeros((n, n))      # the step's −∂δ/∂g (none taken: 0)
        for _ in range(6):
            if trials and over_budget(0, 0):
                break           # one more trial and the final loss would not fit
            step, _, W_try = shrunk_step(ne, lam, matrix=True)
            delta = _trust(step, radius, scales)
            u_try = _clip_u(u + delta, bounds)
            ra1, rb1 = residuals(_theta(bounds, u_try), pair)
            trials += 1
            dL, se = loss_change(ra, rb, ra1, rb1, block)
            pred = float(-(ne.g @ delta + 0.5 * delta @ ne.curvature() @ delta))
            # better at common random numbers, or both the change and the predicted
            # change lie within the noise (the noise floor: no test can tell)
            ok = dL <= 0.0 or (dL < se and pred < 2.0 * se)
            # an accepted trial is where the fit stands from now on (recorded as such
            # at once, not only after the next iteration's Jacobians: the curve's time
            # to an error level counted those renders too)
            recorder.record(ne.loss + dL, _theta(bounds, u_try), spp=cur_spp,
                            kind="accepted" if ok else "trial")
            if ok:
                accepted = True
                entry.update(dL=dL, se=se, pred=pred, accepted=True, lambda_step=lam)
                lam_step = lam
                # the trust radius scales the whole step: so does it −∂δ/∂g
                sn = float(np.linalg.norm(step))
                W_step = W_try * (float(np.linalg.norm(delta)) / sn if sn > 0 else 1.0)
                if dL < 0.0 and -dL > 0.25 * pred:
                    radius = min(2.0 * radius, max_step)
                    lam = max(lam / 3.0, 1e-7) if damped else 0.0
                u, stepped = u_try, True
                break
            rejected += 1
            radius = max(0.25 * float(np.linalg.norm(delta / scales)), 1e-4)
            if damped:
                lam = max(lam * 4.0, 1e-3)
        rate["trials"] = 0.5 * (rate["trials"] + trials)
        if accepted and precision is not None and len(pair.subs) >= 2:
            cov_end = pair_cov(pair, ne, lam_step, W_step)
            se_theta = np.sqrt(np.maximum(np.diag(cov_end), 0.0)) * np.abs(_chain(bounds, u))
            if np.all(se_theta <= precision * np.abs(_theta(bounds, u))):
                cov_u = cov_end
                entry["event"] = f"precise enough: every SE below {precision:g}·|value|"
                log.append(entry)
                message = (f"precise enough after {it + 1} iterations: every standard "
                           f"error is below {precision:g} of its value ({cur_spp} spp)")
                converged = True
                break
        if not accepted:
            entry["event"] = "no step accepted"
            if cur_spp < max_spp:
                cur_spp = min(max_spp, cur_spp * spp_growth)
                carry = pair            # u did not move: this pair is still at θ
        log.append(entry)
    else:
        message = f"stopped after {iterations} iterations (not converged)"
        if iterations:
            # the last iteration grew the spp and took no step: W = 0
            cov_u = pair_cov(pair, ne, log[-1].get("lambda_step", 0.0),
                             np.zeros((n, n)) if noise_step else W_step)
            u, cov_u = finish(u, cov_u, "iterations")
    if polished.get("event"):
        log[-1]["event"] = "; ".join(e for e in (log[-1].get("event"), polished["event"])
                                     if e)
        log[-1]["polish"] = dict(polished)
        message += "; " + polished["event"]
    if len(ends) >= 2:
        # the mean of the iterations' end points at max spp (each u* + independent
        # render noise): the result, with the covariance of that mean
        alone = _theta(bounds, u).tolist()
        u, cov_u = mean_end_point(ends, block)
        used = (len(ends[-1][1].subs), ends[-1][1].spp // len(ends[-1][1].subs))
        log[-1]["averaged"] = {"end_points": len(ends), "alone": alone}
        message += f"; the mean of {len(ends)} end points at {max_spp} spp"
    last = ne.modes() if iterations else None
    # the spp of the last renders (not the next, grown one): the fit's final spp
    at = pair.spp if pair is not None else cur_spp
    return u, GNInfo(message, cov_u, at, it + 1, rejected, log, weak, last, at, used,
                     converged, dict(polished) or None)


def endpoint_covariance(ne: NormalEquations, cov_g: np.ndarray, lam: float = 0.0,
                        W: np.ndarray | None = None):
    """Covariance of the end point of the step δ = −W·g taken from ``ne`` at u (W =
    (M + λD)⁻¹ for the plain damped step, :func:`shrunk_step`'s matrix for a shrunk
    one, 0 where no step was taken), with ``cov_g`` the covariance of g's noise η
    (:func:`end_noise`).  Linearised about the optimum u*, g = A(u − u*) + η, so the
    end point's error is (I − W·A)(u − u*) − W·η: the second term's covariance W·C·Wᵀ,
    the first — what the step leaves of the start's own error: a damped or shrunk
    direction, the whole of it where no step was taken — with u − u* taken as one
    full step's noise S = M⁻¹CM⁻¹ of this spp (the fit came to u by such steps),
    independent of η (fresh renders).  For the full undamped step this is S."""
    n = len(ne.g)
    Ml = ne.curvature() + lam * np.diag(np.maximum(ne.D, 1e-300))
    Mi = np.linalg.inv(ne.curvature())
    S = Mi @ cov_g @ Mi
    W = np.linalg.inv(Ml) if W is None else np.asarray(W, np.float64)
    P = np.eye(n) - W @ ne.A
    out = W @ cov_g @ W.T + P @ S @ P.T
    return 0.5 * (out + out.T)


def end_noise(ne: NormalEquations, subs: list[NormalEquations]) -> np.ndarray:
    """Cov of the noise of the full pair's gradient g (``ne``: the mean of K sub-pairs'
    renders per side) for its end point's error bar.

    The render part is the full pair's own blocks' (``ne.cov_render``, many degrees of
    freedom): it has the products of two noises (J's times r's) at the level of the full
    pair — averaged over K² sub-pair combinations, where the sub-pairs' covariance / K
    counts them at K (measured on tests/test_fit_errors.py's model: error / SE had an
    rms of 0.6 with that, 0.9 with this).  What pixel blocks miss — noise correlated
    across blocks — the sub-pairs' spread measures: the ratio ρ = tr(V·P)/tr(V·R̄) of
    their gradients' sample covariance P to their blocks' render covariance R̄ (in the
    end point's metric V = M⁻²) scales the render part where it is above 1 by more than
    two of its standard deviations (√(2·tr((VR̄)²)/(K − 1))/tr(VR̄) were the blocks
    exact: a noisy ρ taken wherever it is above 1 made the error bars 10–20 % too
    large on that model).  The
    target's own noise (the same in every render, so absent from P) is the full pair's
    blocks' total less their render part."""
    render = 0.5 * (ne.cov_render + ne.cov_render.T)
    target = _psd_part(ne.cov_g - ne.cov_render)
    if len(subs) >= 2:
        n = len(ne.g)
        G = np.array([x.g for x in subs])
        P = np.cov(G.T, ddof=1).reshape(n, n)
        Rbar = np.mean([x.cov_render for x in subs], axis=0)
        Mi = np.linalg.inv(ne.curvature())
        V = Mi @ Mi
        X = V @ Rbar
        den = float(np.trace(X))
        rho = float(np.trace(V @ P)) / den if den > 0 else 1.0
        # ρ's spread if the blocks missed nothing (P Wishart with K − 1 dof about R̄)
        sd = math.sqrt(2.0 * max(float(np.trace(X @ X)), 0.0) / (len(subs) - 1)) / den \
            if den > 0 else 0.0
        if rho > 1.0 + 2.0 * sd:
            render = render * rho
    return render + target


@dataclass
class Polish:
    """A final step with the Jacobian held (:func:`polish_step`)."""

    delta: np.ndarray        # the step in u
    cov: np.ndarray          # covariance of u + δ
    cov_g: np.ndarray        # covariance of the held-Jacobian gradient (render + target)
    rho: float               # the groups' spread over the blocks' (1: blocks trusted)
    loss: float              # unbiased |r̄|² from the groups' cross products
    groups: int
    target: np.ndarray | None = None   # cov_g's target part


def polish_step(Jh, ne: NormalEquations, rs, cov_cur, block: int = 3,
                shift=None) -> Polish:
    """The chord (Gauss–Newton with a held Jacobian) step from u with fresh residuals
    ``rs`` at u — G ≥ 2 independent renders (a render's sample groups) — and the
    Jacobian ``Jh`` (m×n, in u) and curvature ``ne`` of the fit's last iteration:
    δ = −M⁻¹Jhᵀr̄, M = ``ne.curvature()``.

    Linearised about the optimum u*, r̄ = J̄(u − u*) + ε + τ (ε: the fresh render noise,
    τ: the target's), so the end point's error is (I − M⁻¹JhᵀJ̄)(u − u*) − M⁻¹Jhᵀ(ε + τ).
    Jh's own noise enters only through JhᵀJ̄ − A, times the distance u − u*: second
    order near the optimum (its part through M, M⁻¹·dA·δ, is added to the covariance
    from the last pair's blocks, as :func:`step_noise` measures it), so the step needs
    no new Jacobian — only residuals, a
    fraction of a Jacobian's cost per spp — and is unbiased to first order.  Its
    covariance: M⁻¹(R + T)M⁻¹ + P·C·Pᵀ with P = I − M⁻¹A (what a damped direction's
    step leaves of the current point's error, C = ``cov_cur``), R the render part of
    Jhᵀε̄'s covariance given Jh — from the blocks of the groups' deviations from
    their mean, Σ_b Σ_k d_bk d_bkᵀ/(G(G − 1)) (many degrees of freedom; the target and
    the signal cancel in them), scaled by ρ = tr(V·P_G)/tr(V·R) of the groups' own
    gradients' sample covariance P_G where that is above 1 by more than two of its
    standard deviations (noise correlated across blocks) — and T the target's part:
    the blocks' centred spread of Jh⊙r̄ (render and target noise) less R.  ``shift``
    (n): added to the gradient Jhᵀr̄ (the staged polish's correction of residuals
    carried from earlier points: −(JhᵀJh − A)·Δ̄)."""
    Jh = np.asarray(Jh, np.float64)
    R_ = np.array([np.asarray(r, np.float64) for r in rs])
    G = len(R_)
    if G < 2:
        raise FitError("fit: a polishing step needs at least 2 independent residuals")
    n = Jh.shape[1]
    rbar = R_.mean(axis=0)
    g = Jh.T @ rbar
    if shift is not None:
        # a correction of the gradient (the staged polish's carried residuals)
        g = g + np.asarray(shift, np.float64)
    M = ne.curvature()
    Mi = np.linalg.inv(M)
    delta = -Mi @ g
    D = np.array([_block_sums(Jh * (r - rbar)[:, None], block) for r in R_])  # G×nb×n
    render = np.einsum("kbi,kbj->ij", D, D) / (G * (G - 1))
    Gk = R_ @ Jh                                                     # G×n: g_k
    PG = np.cov(Gk.T, ddof=1).reshape(n, n) / G
    V = Mi @ Mi
    den = float(np.trace(V @ render))
    rho = 1.0
    if den > 0:
        rho_m = float(np.trace(V @ PG)) / den
        X = V @ render
        sd = math.sqrt(2.0 * max(float(np.trace(X @ X)), 0.0) / (G - 1)) / den
        if rho_m > 1.0 + 2.0 * sd:
            rho = rho_m
    # the target's part: the blocks' centred spread of Jh⊙r̄ (render + target noise,
    # the render's small at this spp) less the render part — the last pair's own
    # estimate, psd(Cov(g) − Cov_render(g)), is the difference of two noisy matrices
    # at its lower spp (measured 1.5× too large on tests/test_fit_polish.py's model)
    Bt = _block_sums(Jh * rbar[:, None], block)
    nb = Bt.shape[0]
    Bc = Bt - g / nb
    total = Bc.T @ Bc * (nb / max(nb - 1, 1))
    render = rho * 0.5 * (render + render.T)
    target = _psd_part(total - render)
    cov_g = render + target
    P = np.eye(n) - Mi @ ne.A
    cov = Mi @ cov_g @ Mi + P @ np.asarray(cov_cur, np.float64) @ P.T
    if ne.K is not None:
        # the held curvature's noise times the step, M⁻¹·dA·δ: second order near the
        # optimum, not where the step is long along a direction A hardly measures
        # (from the last pair's blocks of ½(J_a,i J_b,j − J_b,i J_a,j), as step_noise)
        Kd = ne.K @ delta
        cov = cov + Mi @ (Kd.T @ Kd) @ Mi
    tot = R_.sum(axis=0)
    loss = float((tot @ tot - np.einsum("ki,ki->", R_, R_)) / (G * (G - 1)))
    return Polish(delta, 0.5 * (cov + cov.T), cov_g, rho, loss, G, target)


def combine_polish(cov_cur, pol: Polish, ne: NormalEquations):
    """(Λ, Cov) of the best linear combination u + Λ·δ of the current point (error
    e_c, covariance C = ``cov_cur``) and the polished one (e_p = P·e_c − M⁻¹Jhᵀ(ε + τ),
    covariance D = ``pol.cov``): Cov(e_c, e_p) = C·Pᵀ + M⁻¹T·M⁻¹ (the target's noise τ
    is in both: the current point's part of it taken as M⁻¹TM⁻¹), d = e_p − e_c,
    Λ = −Cov(e_c, d)·Cov(d)⁻¹, Cov = C − Λ·Cov(d)·Λᵀ."""
    C = np.asarray(cov_cur, np.float64)
    n = C.shape[0]
    Mi = np.linalg.inv(ne.curvature())
    P = np.eye(n) - Mi @ ne.A
    T = pol.target
    X = C @ P.T + Mi @ T @ Mi
    Cd = C + pol.cov - X - X.T
    Ced = X - C
    Lam = -Ced @ np.linalg.pinv(0.5 * (Cd + Cd.T), rcond=1e-10)
    cov = C - Lam @ Cd @ Lam.T
    return Lam, 0.5 * (cov + cov.T)


def mean_end_point(ends, block: int = 3):
    """(ū, Cov(ū)): the mean of k end points e_i = u_i − M_i⁻¹g_i of iterations at one
    spp, each with its K sub-pairs (``ends``: [(e_i, _Pair, NormalEquations)]).
    Linearised about u*, e_i − u* = −M_i⁻¹η_i + P_i(u_i − u*), P_i = I − M_i⁻¹A_i, with
    η_i = ρ_i + τ: ρ_i the iteration's render noise (fresh renders: independent across
    iterations), τ the target's noise (the same in every iteration).  So
    Cov(ē) = (1/k²) Σ_ij C_ij with C_ii = S_i + P_i S_i P_iᵀ (S_i = M_i⁻¹(R_i + T)M_i⁻¹,
    the point's own error taken as one step's noise, as :func:`endpoint_covariance`),
    C_ij = M_i⁻¹ T M_j⁻¹ for i ≠ j (the common target noise), and, since an iteration
    starts about where the last one ended (u_{i+1} ≈ e_i), C_{i+1,i} += P_{i+1} S_i.
    R_i (render noise of the mean of K sub-pairs) and T (target) as :func:`pair_estimate`
    separates them."""
    k = len(ends)
    es = np.array([e for e, _, _ in ends])
    Mi, R, T, P = [], [], [], []
    for _, pair, ne in ends:
        subs = [normal_equations(a[1], a[2], b[1], b[2], block) for a, b in pair.subs]
        pe = pair_estimate(subs)
        m = np.linalg.inv(ne.curvature())
        Mi.append(m)
        R.append(pe.cov_render)
        T.append(pe.cov_target)
        P.append(np.eye(len(ne.g)) - m @ ne.A)
    Tm = np.mean(T, axis=0)
    S = [m @ (r + Tm) @ m.T for m, r in zip(Mi, R)]
    C = np.zeros((len(es[0]), len(es[0])))
    for i in range(k):
        C += S[i] + P[i] @ S[i] @ P[i].T
        for j in range(k):
            if j != i:
                C += Mi[i] @ Tm @ Mi[j].T
        if i:
            X = P[i] @ S[i - 1]
            C += X + X.T
    return es.mean(axis=0), C / (k * k)


def _trust(delta, radius, scales=None):
    """δ shortened to ``radius`` in the metric |δ/scales|."""
    norm = float(np.linalg.norm(delta if scales is None else delta / scales))
    return delta if norm <= radius or norm == 0 else delta * (radius / norm)


def _clip_u(u, bounds):
    """u of a bounded parameter beyond ±30 is θ on its bound to float precision: keep
    exp() finite (and the scene's value strictly inside its range)."""
    return np.array([x if b.kind == "identity" else min(max(x, -30.0), 30.0)
                     for b, x in zip(bounds, u)])


def _theta(bounds, u):
    return np.array([float(b.to_theta(x)) for b, x in zip(bounds, u)])


def _chain(bounds, u):
    return np.array([float(b.dtheta_du(x)) for b, x in zip(bounds, u)])


def check_finite(u, names):
    bad = [n for n, x in zip(names, u) if not np.isfinite(x)]
    if bad:
        raise FitError(f"fit: non-finite values for {', '.join(bad)}")


# -- error bars from independent pairs at the result ---------------------------------------
@dataclass
class PairEstimate:
    """K independent pairs of renders at one point (the result of a fit): their mean
    normal equations and the covariance of the mean gradient measured from the pairs'
    spread (see :func:`pair_estimate`)."""

    A: np.ndarray            # n×n, mean of the pairs' ½(J_aᵀJ_b + J_bᵀJ_a)
    g: np.ndarray            # n,   mean of the pairs' gradients
    cov_g: np.ndarray        # n×n, Cov of that mean gradient (render noise / K + target)
    M: np.ndarray            # the curvature used: A, damped in unmeasured directions
    modes: list              # [(λ, SE, v)] of the scaled curvature, weakest first
    pairs: int
    cov_render: np.ndarray | None = None  # cov_g's render part (of the mean of K pairs)
    cov_target: np.ndarray | None = None  # … and the target's own noise

    def step(self) -> np.ndarray:
        return -np.linalg.solve(self.M, self.g)

    def covariance(self, polished: bool) -> np.ndarray:
        """Covariance of the point after the step (``polished``) or of the point itself
        (taken as within one final-spp step's noise of the optimum)."""
        Mi = np.linalg.inv(self.M)
        S = Mi @ self.cov_g @ Mi
        if not polished:
            return S
        # what a damped direction's step leaves of the point's own error, (I − M⁻¹A)·e,
        # with e of the size of one step's noise: added, not assumed away
        P = np.eye(len(self.g)) - Mi @ self.A
        return S + P @ S @ P.T


def pair_estimate(nes: list[NormalEquations], threshold: float = 3.0) -> PairEstimate:
    """Combine K ≥ 2 :class:`NormalEquations` of independent seed pairs at one point.

    Cov(g) of one pair is measured two ways: the sample covariance of the K pairs'
    gradients (exact in expectation, whatever the tails of the derivative noise, but
    only K − 1 degrees of freedom) and the pixel blocks' spread (many degrees of
    freedom; it misses what is correlated across pixels).  In every direction the
    larger of the two is used (conservative), then the render noise is divided by K
    (the mean of K pairs) while the target's own noise — the blocks' total minus their
    pure render part, the same in every pair — is not.  The curvature is the pairs'
    mean A, whose eigenvalues' standard errors come from the pairs' spread: one within
    ``threshold`` of them is damped by its SE (and reported by :func:`identifiability`)."""
    K = len(nes)
    if K < 2:
        raise FitError("fit: error bars from independent pairs need at least 2 pairs")
    n = len(nes[0].g)
    A = np.mean([ne.A for ne in nes], axis=0)
    A = 0.5 * (A + A.T)
    G = np.array([ne.g for ne in nes])
    g = G.mean(axis=0)
    P = np.cov(G.T, ddof=1).reshape(n, n)                       # one pair, K − 1 dof
    B = np.mean([ne.cov_g for ne in nes], axis=0)               # one pair, blocks
    R = np.mean([ne.cov_render for ne in nes], axis=0)
    C1 = _larger(B, P)
    target = _psd_part(B - R)
    render = _psd_part(C1 - target)
    cov_g = render / K + target
    d_se = np.sqrt(np.var([np.diag(ne.A) for ne in nes], axis=0, ddof=1) / K)
    modes = curvature_modes(A, [ne.A for ne in nes], np.maximum(np.diag(A), d_se))
    # the curvature: A in its own eigenbasis, eigenvalues within `threshold` SE damped
    w, V = np.linalg.eigh(A)
    se = np.sqrt(np.array([np.var([v @ ne.A @ v for ne in nes], ddof=1) for v in V.T]) / K)
    w = np.where(w > threshold * se, w, np.maximum(w, 0.0) + se)
    w = np.maximum(w, max(1e-6 * float(w.max()), 1e-300))
    M = (V * w) @ V.T
    return PairEstimate(A, g, cov_g, M, modes, K, render / K, target)


def _larger(B, P):
    """The PSD matrix that is, in every direction of B's metric, the larger of B and P."""
    w, V = np.linalg.eigh(0.5 * (B + B.T))
    w = np.maximum(w, 1e-12 * max(float(w.max()), 1e-300))
    H = V * np.sqrt(w)                                   # B = H Hᵀ
    Hi = np.linalg.pinv(H)
    s, U = np.linalg.eigh(Hi @ (0.5 * (P + P.T)) @ Hi.T)
    T = H @ U
    return (T * np.maximum(s, 1.0)) @ T.T


def _psd_part(X):
    w, V = np.linalg.eigh(0.5 * (X + X.T))
    return (V * np.maximum(w, 0.0)) @ V.T


def curvature_modes(A, parts, scale=None):
    """[(λ, SE, v)] of the scaled curvature S·A·S (S = ``scale``^-½, by default diag(A):
    λ is free of the parameters' units and Σλ ≈ n; pass max(diag A, its SE) where the
    diagonal itself may be noise), weakest first; SE of each λ from the
    spread of ``parts`` (independent estimates of A whose mean is A: K pairs, or the
    pixel blocks of one pair scaled so that their sum is A)."""
    A = 0.5 * (np.asarray(A) + np.asarray(A).T)
    d = np.diag(A) if scale is None else np.asarray(scale)
    s = 1.0 / np.sqrt(np.maximum(d, 1e-300 + 1e-12 * max(float(np.max(d)), 0.0)))
    As = A * np.outer(s, s)
    w, V = np.linalg.eigh(As)
    K = len(parts)
    vals = np.array([[v @ (np.asarray(p) * np.outer(s, s)) @ v for v in V.T] for p in parts])
    se = np.sqrt(vals.var(axis=0, ddof=1) / K) if K > 1 else np.zeros(len(w))
    return [(float(w[k]), float(se[k]), V[:, k].copy()) for k in range(len(w))]


def identifiability(modes, names, threshold: float = 3.0, small: float = 0.05,
                    early: bool = False, loose: float = 0.25) -> list:
    """The combinations of unknowns that the images do not determine, from the modes of
    the scaled curvature (:func:`curvature_modes`: eigenvalues sum to n, so a typical
    one is 1).  A mode is reported when it is *confidently small* — its eigenvalue's
    magnitude plus two standard errors is below ``small`` — or, unless ``early``, when it is
    below ``loose`` and within ``threshold`` of its standard errors (the images at this
    spp cannot tell it from zero; a direction whose curvature is a sizeable part of the
    typical one is noisy, not degenerate, and is not reported).  ``early`` (the first
    iterations, few spp): only the first kind, so that a direction that is merely not
    yet measured is not reported.  Returns [] or one
    {"names", "directions", "message"}: ``names`` those with weight ≥ 0.3 in a weak
    mode's unit vector (in the order of ``names``), ``directions`` [{"weights",
    "eigenvalue", "se"}] per weak mode."""
    def weak_mode(lam, se):
        # confidently small: |λ| + 2 SE below `small` (a clearly negative λ is noise
        # whose SE fell short, not a measured degeneracy)
        return abs(lam) + 2.0 * se < small or \
            (not early and lam < threshold * se and lam < loose)
    weak = [(lam, se, v) for lam, se, v in modes if len(names) >= 2 and weak_mode(lam, se)]
    if not weak:
        return []
    who, directions, parts = [], [], []
    for lam, se, v in weak:
        order = [i for i in np.argsort(-np.abs(v)) if abs(v[i]) >= 0.3]
        if len(order) < 2:
            order = list(np.argsort(-np.abs(v))[:2])
        who += [names[i] for i in order if names[i] not in who]
        directions.append({"weights": {names[i]: float(v[i]) for i in order},
                           "eigenvalue": lam, "se": se})
        combo = " ".join(f"{'+' if v[i] >= 0 else '−'} {abs(v[i]):.2f}·{names[i]}"
                         for i in order).lstrip("+ ")
        parts.append(f"{combo}: {lam:.2g} ± {se:.2g}")
    who.sort(key=names.index)                  # the user's order
    listed = ", ".join(who[:-1]) + " and " + who[-1] if len(who) > 1 else who[0]
    strong = [lam for lam, se, v in modes if not weak_mode(lam, se) and lam > 0]
    ref = f"; the determined directions' {min(strong):.2g} or more" if strong else ""
    many = "directions" if len(weak) > 1 else "direction"
    message = (f"{listed} are determined only as a combination here: the curvature "
               f"(scaled, its eigenvalues sum to {len(names)}) in the {many} "
               + "; ".join(parts) + f" is below {small:g}, or below {loose:g} and within "
               f"{threshold:g} of its standard errors{ref}; fix one of them or add a view")
    return [{"names": who, "directions": directions, "message": message}]
