"""The budget used to the end (mi_hypertex.fit.gauss_newton: ``end_polish``, issue 12):
a final chord step from one residual render at the largest spp the time left pays for,
the last iteration's Jacobian held, with the covariance of the point it returns.

The model is a linear least-squares problem with Monte Carlo-like noise whose cost is
linear in the spp (as a render's): r(θ; seed) = Xθ + ε − y, J = X + E, ε and E zero mean
with variance ∝ 1/spp, Jacobian noise as large as the residual's (so that the held
Jacobian's noise matters), and a target y = Xθ* + τ with its own noise τ drawn per case
(common to every render of a fit, as a rendered target's is).
"""

from __future__ import annotations

import numpy as np

from mi_hypertex.fit.gauss_newton import normal_equations, polish_step, run_gauss_newton
from mi_hypertex.fit.params import Bound

from helpers import counted_clock

M = 300
TRUTH = np.array([0.7, -0.4])
#: clock units per spp of a residual and of a 2-column Jacobian (+ a per-render overhead)
RES, JAC, OVER = 0.002, 0.01, 0.01


class _Model:
    """``cap``: the Jacobians' spp cap (as SplitSpp's ``jacobian_cap``): a residual at
    spp, its Jacobian's noise and cost at min(spp, cap)."""

    def __init__(self, clock, case, rn=0.3, jn=0.3, tn=0.02, cap=None):
        x = np.linspace(-1, 1, M)
        self.X = np.stack([0.1 * (1.0 + 0.5 * x), 0.1 * np.cos(3 * x)], axis=1)
        self.tau = tn * np.random.default_rng([case, 99]).normal(size=M)
        self.y = self.X @ TRUTH + self.tau
        self.clock, self.spp = clock, 4
        self.rn, self.jn = rn, jn
        if cap is not None:
            self.jacobian_cap = int(cap)

    def _noise(self, seed):
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, self.spp])
        s = 1.0 / np.sqrt(self.spp)
        sj = 1.0 / np.sqrt(min(self.spp, getattr(self, "jacobian_cap", self.spp)))
        return self.rn * s * rng.normal(size=M), self.jn * sj * rng.normal(size=self.X.shape)

    def residual(self, theta, seed):
        self.clock.now += OVER + RES * self.spp
        return self.X @ theta + self._noise(seed)[0] - self.y

    def residual_jacobian(self, theta, seed):
        cap = getattr(self, "jacobian_cap", None)
        self.clock.now += OVER + (JAC * self.spp if cap is None else
                                  RES * self.spp + JAC * min(self.spp, cap))
        eps, E = self._noise(seed)
        return self.X @ theta + eps - self.y, self.X + E

    def optimum(self):
        """θ* of the noisy target (what a fit converges to with infinite samples)."""
        return np.linalg.lstsq(self.X, self.y, rcond=None)[0]


def _fit(case, budget, polish, tn=0.02, cap=None, **kw):
    clock = counted_clock()
    model = _Model(clock, case, tn=tn, cap=cap)
    u, info = run_gauss_newton(model, np.array([2.0, 0.0]), [Bound(), Bound()], clock,
                               iterations=30, spp=4, max_spp=kw.pop("max_spp", 64),
                               seed=case, pairs=4, time_budget=budget, end_polish=polish,
                               **kw)
    return u, info, clock.now


def test_the_held_jacobian_step_has_the_variance_it_predicts():
    """Oracle (χ²-style over 300 cases): from a point u = u* + e, e drawn from a known
    covariance C, the chord step with a Jacobian pair at 16 spp held and 8 residual
    groups at 256 spp in all lands at an error whose spread matches the predicted
    covariance (mean z² over 600 values: 1 ± 0.06 for exact SEs; bounds [0.8, 1.25]) and
    is far below C, as predicted (the empirical variance over the predicted one within
    [0.75, 1.3] per unknown).  Fails if the held Jacobian's noise, the target's, or the
    groups' covariance were mis-counted."""
    C = np.diag([0.03, 0.05]) ** 2
    z, errs, pred = [], [], []
    for case in range(300):
        model = _Model(counted_clock(), case)
        opt = model.optimum()
        rng = np.random.default_rng([case, 7])
        u = opt + rng.multivariate_normal(np.zeros(2), C)
        model.spp = 16
        ra, Ja = model.residual_jacobian(u, 10 * case + 1)
        rb, Jb = model.residual_jacobian(u, 10 * case + 2)
        ne = normal_equations(ra, Ja, rb, Jb)
        model.spp = 32
        rs = [model.residual(u, 10 * case + 3 + 1000 * k) for k in range(8)]
        pol = polish_step(0.5 * (Ja + Jb), ne, rs, C)
        e = u + pol.delta - TRUTH             # against the truth: the target's noise counts
        se = np.sqrt(np.diag(pol.cov))
        z.append(e / se)
        errs.append(e)
        pred.append(np.diag(pol.cov))
    z = np.array(z)
    assert 0.8 <= float(np.mean(z ** 2)) <= 1.25, np.mean(z ** 2, axis=0)
    ratio = np.var(errs, axis=0) / np.mean(pred, axis=0)
    assert np.all((ratio > 0.75) & (ratio < 1.3)), ratio
    assert np.all(np.mean(pred, axis=0) < 0.5 * np.diag(C)), (np.mean(pred, axis=0), C)


def test_a_budget_stop_spends_the_budget_and_lowers_the_error():
    """Stopped by the budget (the next iteration would not fit), the fit spends the time
    left on the polishing render: it ends within the budget less the final loss's render
    and a tenth, never past it by more than one render; without the step it ends ≥ 15 %
    early.  Over 40 cases the polished points' rms error is lower than the unpolished
    ones' (same cases, same trajectories up to the stop)."""
    budget = 30.0
    e_on, e_off = [], []
    for case in range(1, 41):
        u1, info1, t1 = _fit(case, budget, True, max_spp=1024)
        u0, info0, t0 = _fit(case, budget, False, max_spp=1024)
        assert info1.message.startswith(("stopped by the time budget",
                                         "stopped after")), info1.message
        assert np.all(np.isfinite(u1)) and np.all(np.isfinite(info1.cov_u))
        if info1.polish and info1.polish.get("groups"):
            # the final loss's render at the fit's last spp is the caller's: left over
            final = OVER + RES * info1.spp
            assert budget - final - 0.1 * budget <= t1 <= budget, (t1, info1.polish)
        assert t0 < 0.85 * budget, t0
        e_on.append(u1 - TRUTH)
        e_off.append(u0 - TRUTH)
    rms = lambda e: np.sqrt(np.mean(np.square(e), axis=0))     # noqa: E731
    assert np.all(rms(e_on) < rms(e_off)), (rms(e_on), rms(e_off))


def test_the_error_bars_are_those_of_the_returned_point():
    """Over 60 budget-stopped cases with the polishing step (the target's noise small,
    so that the step's render noise is most of the error), the reported standard
    errors match the spread of the returned points' errors against the truth: mean z²
    over 120 values within [0.6, 1.5] (χ²₁₂₀/120 is 1 ± 0.13; measured 0.80, 0.85); the
    step was taken in most cases.  The covariance of the point before the step, reported
    for the polished point, fails (measured mean z² 0.12–0.16: SEs ~2.6× too large)."""
    z, z_old, taken = [], [], 0
    for case in range(1, 61):
        u, info, _ = _fit(case, 30.0, True, tn=0.005, max_spp=1024)
        se = np.sqrt(np.diag(info.cov_u))
        assert np.all(se > 0) and np.all(np.isfinite(se))
        z.append((u - TRUTH) / se)
        if info.polish and info.polish.get("accepted"):
            taken += 1
            before = np.sqrt(np.diag(np.array(info.polish["cov_start"])))
            z_old.append((u - TRUTH) / before)
    m = float(np.mean(np.square(z)))
    assert 0.6 <= m <= 1.5, m
    assert taken >= 40, taken
    assert float(np.mean(np.square(z_old))) < 0.4, np.mean(np.square(z_old))


def test_the_measured_error_replans_max_spp():
    """With ``aim`` and ``spp_limit`` and no budget, the noise floor of a max_spp too low
    for the aim does not stop the fit: max_spp grows while the measured relative SE is
    above the aim (up to the limit); with a loose aim it stops there as before."""
    clock = counted_clock()
    model = _Model(clock, 5)
    bounds = [Bound(), Bound()]
    u, info = run_gauss_newton(model, np.array([2.0, 0.0]), bounds, clock, iterations=30,
                               spp=4, max_spp=16, seed=5, pairs=4, aim=1e-3,
                               spp_limit=256, end_polish=True)
    grown = [e for e in info.log if "max spp ->" in e.get("event", "")]
    assert grown and info.spp == 256, [e.get("event") for e in info.log]
    assert info.polish is not None and info.polish["spp"] >= 256, info.polish
    clock = counted_clock()
    u2, info2 = run_gauss_newton(_Model(clock, 5), np.array([2.0, 0.0]), bounds, clock,
                                 iterations=30, spp=4, max_spp=16, seed=5, pairs=4,
                                 aim=0.5, spp_limit=256, end_polish=True)
    assert info2.spp == 16 and info2.polish is None, (info2.spp, info2.message)
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(u2))


def test_never_nan_at_the_edge_of_a_range():
    """A bounded unknown whose optimum lies on its bound (u → ∞): the polished result
    and its covariance stay finite."""
    clock = counted_clock()
    model = _Model(clock, 3)
    bounds = [Bound(0.0, 0.7000001), Bound()]
    u0 = np.array([bounds[0].to_u(0.5), 0.0])
    u, info = run_gauss_newton(model, u0, bounds, clock, iterations=30, spp=4,
                               max_spp=256, seed=3, pairs=4, time_budget=20.0,
                               end_polish=True)
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(info.cov_u)), info.message
    assert 0.0 < bounds[0].to_theta(u[0]) < 0.7000001


def test_polishing_early_is_chosen_by_the_predicted_covariance(monkeypatch):
    """With a budget, where the last step was within its noise and the Jacobians' spp
    cap binds already (the next iteration's would be no more precise), the fit polishes
    instead of rendering its next iteration when the predicted covariance is smaller
    (``polish_now``).  Jacobians capped at 8 spp, 80 cases at a tight budget: the end
    points' rms error is below never polishing early's (measured 0.0037 / 0.0057
    against 0.0053 / 0.0075).  Uncapped Jacobians (each iteration's more precise):
    never early — polishing from the 4-spp pair's curvature there was 3–8× worse.
    (Not covered: Jacobians capped at 4 spp, R/S_J ≈ 2, where early polishing was
    worse, 0.0117 against 0.0074 for the second unknown.)"""
    import mi_hypertex.fit.gauss_newton as gn

    def run(early, cap):
        monkeypatch.setattr(gn, "POLISH_EARLY", early)
        errs, stops = [], 0
        for case in range(1, 81):
            u, info, _ = _fit(case, 12.0, True, tn=0.005, cap=cap, max_spp=1024)
            errs.append(u - TRUTH)
            stops += info.message.startswith("stopped after")
        return np.sqrt(np.mean(np.square(errs), axis=0)), stops

    rms_early, early_stops = run(4, 8)
    rms_late, late_stops = run(10 ** 9, 8)
    assert late_stops == 0 and early_stops >= 40, (early_stops, late_stops)
    assert np.all(rms_early <= 0.9 * rms_late), (rms_early, rms_late)
    _, uncapped_stops = run(4, None)
    assert uncapped_stops == 0, uncapped_stops


def test_a_second_chord_step_cuts_what_a_noisy_held_curvature_leaves():
    """Oracle for the staged polish (``POLISH_STAGES``): on an ill-conditioned problem
    (two nearly collinear columns, as the fuzzy ball's α–density valley) from a point
    far along the weak direction, with a held Jacobian pair at 4 spp, one chord step
    leaves part of the distance (I − M⁻¹JhᵀJ̄ is not 0 where M's weak eigenvalue is
    noisy); a first step from a third of the residual samples and a second from the
    other two thirds at its end point land closer to the optimum over 200 cases (rms
    error of the weak combination). Fails if the second step restarted from the first
    point or if a single step already removed the offset."""
    x = np.linspace(-1, 1, M)
    X = np.stack([0.1 * (1.0 + 0.5 * x), 0.1 * (1.0 + 0.2 * x) + 0.05 * np.cos(3 * x)],
                 axis=1)
    weak = np.linalg.svd(X)[2][-1]
    one, two = [], []
    for case in range(200):
        rng = np.random.default_rng([case, 11])
        y = X @ TRUTH
        opt = np.linalg.lstsq(X, y, rcond=None)[0]
        u = opt + 0.3 * weak

        def residual(at, spp):
            return X @ at + 0.3 / np.sqrt(spp) * rng.normal(size=M) - y

        sj = 0.3 / np.sqrt(4)
        Ja, Jb = X + sj * rng.normal(size=X.shape), X + sj * rng.normal(size=X.shape)
        ne = normal_equations(residual(u, 4), Ja, residual(u, 4), Jb)
        Jh = 0.5 * (Ja + Jb)
        C = np.outer(weak, weak) * 0.09
        single = polish_step(Jh, ne, [residual(u, 96) for _ in range(8)], C)
        first = polish_step(Jh, ne, [residual(u, 32) for _ in range(8)], C)
        u1 = u + first.delta
        second = polish_step(Jh, ne, [residual(u1, 64) for _ in range(8)], first.cov)
        one.append(float(weak @ (u + single.delta - opt)))
        two.append(float(weak @ (u1 + second.delta - opt)))
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))     # noqa: E731
    # measured 0.151 against 0.199 (a single step with noise-free residuals: 0.193 —
    # the held curvature, shrunk where its noise is large, leaves most of the offset)
    assert rms(two) < 0.85 * rms(one), (rms(two), rms(one))
    assert rms(one) > 0.15, rms(one)


def test_a_budget_stop_polishes_in_stages(monkeypatch):
    """With a time budget the polish takes chord steps in stages of growing spp, at
    most ``POLISH_STAGES`` (here 2: a first step, then the last from the time then
    left): a budget-stopped fit reports both steps, ends within its budget, finite;
    with one stage, one step."""
    import mi_hypertex.fit.gauss_newton as gn
    for stages in (2, 1):
        monkeypatch.setattr(gn, "POLISH_STAGES", stages)
        seen = 0
        for case in range(1, 11):
            u, info, t = _fit(case, 30.0, True, max_spp=1024)
            assert np.all(np.isfinite(u)) and t <= 30.0
            if info.polish and info.polish.get("accepted"):
                assert info.polish["stages"] <= stages, info.polish
                staged = "chord steps after" in info.polish["event"]
                assert staged or stages == 1 or info.polish["stages"] <= 1
                assert not (staged and stages == 1), info.polish["event"]
                seen += staged if stages == 2 else info.polish["stages"] == 1
        assert seen >= 5, (stages, seen)


class _StampedClock:
    """A counted clock whose curve entries carry the clock's reading ('clock')."""

    def __new__(cls):
        from mi_hypertex.fit.result import Recorder

        class Stamped(Recorder):
            now = 0.0

            @property
            def elapsed(self):
                return self.now

            def record(self, loss, theta, spp=None, kind="iterate"):
                super().record(loss, theta, spp, kind)
                self.curve[-1]["clock"] = self.now
        return Stamped(["a", "b"], 30)


def test_the_anytime_polish_stands_nearer_sooner_and_ends_as_near(monkeypatch):
    """Oracle for the anytime polish (stages of growing spp, every stage's point an
    iterate, every step from all the polish's residuals carried to the current point):
    over 40 budget-stopped cases (the target's noise small, so that the render noise
    is most of the error; stages doubling, so that the last holds only about half of
    the polish's samples), the point the fit stands on at half and at 70 % of the budget
    is nearer the truth than with a single polishing step at the end (rms over cases and
    unknowns: measured 0.0074 / 0.0048 against 0.0165), and the end point is as near as
    the single step's (measured 0.00182 / 0.00325 against 0.00182 / 0.00325: the earlier
    stages' samples are not lost).  Fails if the stages' points were not recorded (the
    curve would show the pre-polish point until the end), or if each step used only its
    own stage's residuals (measured 0.00229 / 0.00401: 1.26× / 1.23×)."""
    import mi_hypertex.fit.gauss_newton as gn

    def run(stages):
        monkeypatch.setattr(gn, "POLISH_STAGES", stages)
        # stages doubling (not ×4): the last holds about half of the polish's samples,
        # so that a step from its own alone would be clearly worse
        monkeypatch.setattr(gn, "POLISH_STAGE_GROWTH", 2)
        ends, mids, multi = [], [], 0
        for case in range(1, 41):
            clock = _StampedClock()
            model = _Model(clock, case, tn=0.0005)
            u, info = run_gauss_newton(model, np.array([2.0, 0.0]), [Bound(), Bound()],
                                       clock, iterations=30, spp=4, max_spp=1024,
                                       seed=case, pairs=4, time_budget=30.0,
                                       end_polish=True)
            pts = [(c["clock"], np.array(list(c["params"].values())))
                   for c in clock.curve if c["kind"] != "trial"]
            at = []
            for f in (0.5, 0.7):
                cur = pts[0][1]
                for t, th in pts:
                    if t <= f * 30.0:
                        cur = th
                at.append(cur - TRUTH)
            ends.append(u - TRUTH)
            mids.append(at)
            multi += bool(info.polish) and (info.polish.get("stages") or 0) >= 2
        rms = lambda e: np.sqrt(np.mean(np.square(e), axis=0))     # noqa: E731
        return rms(np.array(ends)), np.sqrt(np.mean(np.square(np.array(mids)),
                                                    axis=(0, 2))), multi

    end_any, mid_any, multi = run(8)
    end_one, mid_one, _ = run(1)
    assert multi >= 30, multi
    assert np.all(mid_any < 0.7 * mid_one), (mid_any, mid_one)
    assert np.all(end_any <= 1.1 * end_one), (end_any, end_one)
