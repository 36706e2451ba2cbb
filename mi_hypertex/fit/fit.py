"""``mi_hypertex.fit.fit``: fit scene parameters to target images."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import mitsuba as mi
import numpy as np

from ..scene_params import short_name
from .adam import run_adam
from .gauss_newton import cap_for_noise, identifiability, normal_equations, \
    pair_estimate, run_gauss_newton, tea
from .losses import make_loss
from .objective import MultiObjective, Objective, choose_integrator, forward_mode_error, \
    integrator_name, supports_forward
from .params import FitError, check_target, read_target, resolve
from .result import FitResult, Recorder

__all__ = ["fit", "OPTIMIZERS", "NotDependingError"]

#: Accepted optimiser names: Dr.Jit's Adam; Levenberg–Marquardt and Gauss–Newton on
#: unbiased normal equations (:mod:`.gauss_newton`); optimistix's BFGS and its
#: fixed-seed LM / Gauss–Newton through the JAX bridge.
OPTIMIZERS = ("adam", "lm", "gauss-newton", "bfgs", "optx-lm", "optx-gauss-newton")
_ALIASES = {"levenberg-marquardt": "lm", "gn": "gauss-newton", "gauss_newton": "gauss-newton",
            "optx-gn": "optx-gauss-newton"}
_LEAST_SQUARES = ("lm", "gauss-newton", "optx-lm", "optx-gauss-newton")


class NotDependingError(FitError):
    """Unknowns the renders do not depend on (zero derivative measured by a probe)."""

    def __init__(self, message, names):
        super().__init__(message)
        self.names = list(names)


def fit(scene, targets, params, *, loss="l2", optimizer: str = "lm",
        iterations: int | None = None, spp: int = 4, max_spp: int | None = None,
        integrator=None, max_depth: int = 6, lr: float = 0.05, seed: int = 1,
        coarse_to_fine: int = 1, rtol: float = 1e-3, atol: float = 1e-6,
        time_budget: float | None = None, progress: bool = False, callback=None,
        error_bars: bool | int = True, error_spp: int | None = None,
        pairs_step: bool = False, check_dependence: bool = True, majorant_grid="auto",
        budget_clock: str = "wall", precision: float | None = None,
        jacobian_spp: int | None = None, end_polish: bool = True,
        polish: bool | None = None) -> FitResult:
    """Fit ``params`` of ``scene`` so that its renders match ``targets``.

    * ``scene``: an ``mi.Scene`` (changed in place: it ends at the fitted values), or a
      list of scenes fitted together (the same names resolved in each; ``targets`` is
      then a list with one entry per scene, each in one of the forms below);
    * ``targets``: an image (H×W×3 array) or path (.exr, .png) for sensor 0, a list of
      them for sensors 0, 1, …, or a list of ``(sensor, image)`` pairs (an ``mi.Sensor``
      or its index).  Each must match its film size and be finite;
    * ``params``: names of continuous ``mi.traverse`` keys
      (:func:`mi_hypertex.scene_params.resolve_key`: ``alpha``, ``albedo``,
      ``perturbation.frequency``; ``name[i]`` for one component), a list or a
      comma-separated string;
    * ``loss``: 'l2', 'l1', 'multiscale' or a :class:`~mi_hypertex.fit.losses.Loss`;
    * ``optimizer``: 'lm' (default) or 'gauss-newton' on unbiased normal equations from
      two independent renders per iteration, steps accepted at common random numbers,
      spp from ``spp`` up to ``max_spp`` as the fit reaches the noise
      floor, stop at the noise floor of ``max_spp`` (:mod:`.gauss_newton`); 'adam'
      (Dr.Jit, re-seeded every step, step size ``lr`` in the unconstrained
      coordinates); optimistix's 'bfgs' (reverse mode) and fixed-seed 'optx-lm',
      'optx-gauss-newton' on the loss at ``seed``;
    * ``iterations``: the most iterations (default 30 for lm/gn, 100 for adam, 20 for
      optimistix); ``time_budget`` (s): lm/gn do not start an iteration whose predicted
      cost (and that of the error bars still to render) would end past it, so that
      the whole fit, error bars included, keeps it; the other optimisers stop after
      the step that passes it; measured by ``budget_clock``: 'wall' (default) or 'process' (this
      process's CPU time, all threads: reproducible on a shared machine);
      ``coarse_to_fine`` = K > 1 splits the iterations into K stages whose
      multiscale loss starts at its coarsest level and ends at full resolution (see
      also :func:`mi_hypertex.fit.strategies.fit_coarse_to_fine` for film resolution);
    * ``error_bars``: True (= :data:`ERROR_PAIRS` pairs), a number K ≥ 2 of pairs, or
      False: K independent pairs of Jacobians give the covariance of the gradient from
      their spread.  lm/gn at K·4 spp or more render each side of an iteration as K
      renders at spp/K, so that the last iteration's own K sub-pairs measure the
      covariance of its step's end point: no renders after the fit.  Otherwise (a fit
      stopped below K·4 spp, ``error_spp`` given, ``pairs_step``, other optimisers) K pairs
      at the result at ``error_spp`` spp each (default: the fit's final spp / K, at
      least 4), inside the time budget; ``result.errors`` holds each value's standard error (the
      sandwich M⁻¹ Cov(g) M⁻¹), ``result.error_cost`` what they cost, and
      ``result.identifiability`` the combinations of unknowns the images do not
      determine (from the measured curvature's eigen-decomposition; also checked at
      every lm/gn iteration and reported at once).  Needs forward mode and a
      least-squares loss (else no error bars).  False: no extra renders; lm/gn then
      report the sandwich of their last step alone (free, but it covered the true error
      in only 6 of 12 runs of ``benchmarks/bench_fit.py --parts cover``);
    * ``precision``: lm/gn stop as soon as every unknown's standard error (measured from
      an iteration's own sub-pairs, at K·4 spp or more) is at most ``precision`` times
      its value, instead of climbing to the noise floor of ``max_spp`` (None: off);
    * ``pairs_step`` (``polish``, its name until 2026-12-25, still accepted): with error
      bars, the result takes the Gauss–Newton step of those K pairs' mean normal
      equations (kept inside the first trust radius), and the error bars are those of
      that point.  Off by default: on the fuzzy ball's four unknowns the pairs'
      curvature (at final spp / K each) is noisier than the fit's own last one, and the
      stepped point was worse (4.6 % against 2.1 %).  Not ``end_polish`` (below);
    * ``check_dependence``: before any step, unknowns the image does not depend on raise
      :class:`NotDependingError` naming them: lm/gn look at their first pair of
      Jacobians (no extra render), the others run one reverse-mode probe (random
      image direction, 1 spp);
    * ``majorant_grid``: how ``hypertexture_volpath``'s majorant grid follows unknowns
      that change the field's bounds (α, smoothing, span, pw, noise or deformation
      parameters; density, exponent, albedo and emission only rescale it):
      'interval' proves the grid over a box of ±25 % around their current values and
      rebuilds it only when a step leaves the box (α, smoothing and, for Perlin noise
      at P, frequency, offset, amplitude; other unknowns of that kind switch the grid
      off); 'rebuild' rebuilds at every new value; 'off' (False) renders without it;
      'auto' (default) is 'interval' where the scene has the grid on and keeps it off
      otherwise.  True = 'rebuild'.  Measured in benchmarks/RESULTS.md
      (``bench_fit.py --parts grid``);
    * ``jacobian_spp``: lm/gn render the Jacobians at no more than this spp while the
      residuals follow the spp schedule (:mod:`.split_spp`: for scenes whose derivatives
      are far less noisy than their primal, e.g. emission); ≥ ``max_spp``: both alike;
    * ``end_polish`` (lm/gn): the time a budget stop leaves (the next iteration would
      not fit), or a fit that reached its noise floor at the largest spp allowed with a
      measured standard error above ``precision`` (or :data:`PLAN_PRECISION` where
      max_spp is planned), goes to residual renders and chord steps with the last
      Jacobian held, each kept where it stays in the trust radius and lowers the
      measured covariance, which is then the result's (:func:`.gauss_newton.polish_step`;
      ``result.log[-1]['polish']`` says what it did).  With a time budget it is anytime:
      stages of growing spp (the first 4× the last iteration's, each next 4×, the last
      the time then left), each stage's point an iterate of the curve, and the fit
      starts it instead of its next iteration where the last step was within its noise
      and more Jacobians would not be more precise (:mod:`.gauss_newton`'s
      ``polish_now``).  ``mi-hypertex fit --no-end-polish`` is False.
      Where max_spp is planned, the noise floor of the planned max_spp stops the fit
      only if the measured standard errors are within that precision; otherwise max_spp
      grows (up to :data:`PLAN_MAX`·spp) while the budget allows;
    * ``max_spp`` and ``jacobian_spp`` default (None) to a plan from one pair of
      Jacobians and two residuals rendered at the start at ``spp`` (:func:`plan_spp`,
      reproducible from ``seed``; ``result.spp_plan`` says what it measured): the
      Jacobians' relative noise R = ΣVar(J)/ΣJ̄² sets their cap where it is small
      (:data:`PLAN_R`), and max_spp is the smallest of 16, 64, 256·spp at which the
      predicted standard errors are all below ``precision`` or :data:`PLAN_PRECISION`
      of the values (measured at the benchmark's starts: the fuzzy ball's 1–2 unknowns
      64, 4 and 6 unknowns 1024 with the Jacobians capped at 8–32; the fireball 256,
      capped at 4; the fur ball 1024, capped at 64);

    Returns a :class:`~mi_hypertex.fit.result.FitResult`.
    """
    optimizer = _ALIASES.get(str(optimizer).lower(), str(optimizer).lower())
    if optimizer not in OPTIMIZERS:
        raise FitError(f"fit: unknown optimizer '{optimizer}'; use one of "
                       + ", ".join(OPTIMIZERS))
    if iterations is None:
        iterations = {"adam": 100, "lm": 30, "gauss-newton": 30}.get(optimizer, 20)
    if not (isinstance(iterations, (int, np.integer)) and iterations >= 1):
        raise FitError(f"fit: 'iterations' must be a positive integer, got {iterations!r}")
    iterations = int(iterations)
    if not (isinstance(spp, (int, np.integer)) and spp >= 1):
        raise FitError(f"fit: 'spp' must be a positive integer, got {spp!r}")
    if max_spp is not None:
        if not (isinstance(max_spp, (int, np.integer)) and max_spp >= 1):
            raise FitError(f"fit: 'max_spp' must be a positive integer or None (chosen "
                           f"from the measured noise), got {max_spp!r}")
        if max_spp < spp:
            raise FitError(f"fit: 'max_spp' ({max_spp}) must be >= 'spp' ({spp})")
    if jacobian_spp is not None and not (isinstance(jacobian_spp, (int, np.integer))
                                         and jacobian_spp >= 1):
        raise FitError(f"fit: 'jacobian_spp' must be a positive integer or None (chosen "
                       f"from the measured noise), got {jacobian_spp!r}")
    n_pairs = ERROR_PAIRS if error_bars is True else (0 if error_bars is False else error_bars)
    if not (isinstance(n_pairs, (int, np.integer)) and (n_pairs == 0 or n_pairs >= 2)):
        raise FitError(f"fit: 'error_bars' must be True, False or a number of pairs >= 2, "
                       f"got {error_bars!r}")
    if error_spp is not None and not (isinstance(error_spp, (int, np.integer))
                                      and error_spp >= 1):
        raise FitError(f"fit: 'error_spp' must be a positive integer, got {error_spp!r}")
    if not isinstance(end_polish, (bool, np.bool_)):
        raise FitError(f"fit: 'end_polish' must be True or False, got {end_polish!r}")
    if not isinstance(pairs_step, (bool, np.bool_)):
        raise FitError(f"fit: 'pairs_step' must be True or False, got {pairs_step!r}")
    if polish is not None:
        # the old name of pairs_step
        if not isinstance(polish, (bool, np.bool_)):
            raise FitError(f"fit: 'polish' (now 'pairs_step') must be True or False, "
                           f"got {polish!r}")
        if pairs_step and not polish:
            raise FitError("fit: 'polish' is the old name of 'pairs_step'; give one")
        pairs_step = bool(polish)
    end_polish, pairs_step = bool(end_polish), bool(pairs_step)
    if budget_clock not in ("wall", "process"):
        raise FitError(f"fit: 'budget_clock' must be 'wall' or 'process', got "
                       f"{budget_clock!r}")
    if precision is not None and not (isinstance(precision, (int, float))
                                      and 0 < float(precision) < 1):
        raise FitError(f"fit: 'precision' must be a relative standard error in (0, 1), "
                       f"got {precision!r}")
    if time_budget is not None and not (float(time_budget) > 0):
        raise FitError(f"fit: 'time_budget' must be a positive number of seconds, got "
                       f"{time_budget!r}")
    loss = make_loss(loss)
    stages = int(coarse_to_fine)
    if stages > 1 and loss.levels == 1:
        raise FitError("fit: coarse_to_fine needs a multiscale loss (loss='multiscale')")
    least_squares = optimizer in _LEAST_SQUARES
    if least_squares and not loss.least_squares:
        raise FitError(f"fit: loss '{loss.name}' is not a sum of squares; '{optimizer}' "
                       "needs 'l2' or 'multiscale' (use adam or bfgs for 'l1')")

    scenes = list(scene) if isinstance(scene, (list, tuple)) else [scene]
    per_scene = list(targets) if len(scenes) > 1 else [targets]
    if len(per_scene) != len(scenes):
        raise FitError(f"fit: {len(scenes)} scenes but {len(per_scene)} target sets; give "
                       "one (image, list or (sensor, image) pairs) per scene")
    parts, integ = [], None
    for sc, tg in zip(scenes, per_scene):
        pairs = _targets(sc, tg)
        keys = mi.traverse(sc)
        unknowns = resolve(keys, params)
        integ = choose_integrator(sc, integrator, max_depth)
        if least_squares and not supports_forward(integ):
            raise forward_mode_error(integ)
        parts.append(Objective(sc, unknowns, pairs, integ, spp, loss))
    objective = parts[0] if len(parts) == 1 else MultiObjective(parts)
    unknowns = parts[0].unknowns
    bounds = [u.bound for u in unknowns]
    names = [u.label for u in unknowns]
    keys0 = list(mi.traverse(scenes[0]).keys())
    shorts = {u.label: (short_name(u.key, keys0) +
                        ("" if u.placement is None else f".{u.placement}") +
                        ("" if u.index is None else f"[{u.index}]")) for u in unknowns}
    grid_was = _grid_policy([p.integrator for p in parts], unknowns, majorant_grid,
                            [p.params for p in parts])
    grid_was += _margin_policy([p.integrator for p in parts])
    theta0 = objective.start
    # lm/gn check their first pair of Jacobians (before any step: no extra render);
    # the others a reverse-mode probe (its backward kernels would be a compile that
    # forward-mode fits never use otherwise)
    def dead_columns(Ja, Jb):
        mag = np.abs(Ja).sum(axis=0) + np.abs(Jb).sum(axis=0)
        _raise_dead(mag, names, shorts, "the first Jacobians' columns are zero")
    columns_check = None
    if check_dependence and optimizer in ("lm", "gauss-newton"):
        columns_check = dead_columns
    elif check_dependence:
        _check_dependence(objective, theta0, names, shorts, seed)
    # the clock of the time budget and of the curve starts here: the plan's renders are
    # part of the fit (started after them, a 105 s headline fit ended 4 % past its budget)
    recorder = Recorder(names, iterations, progress, f"fit {optimizer}", callback, shorts,
                        clock=budget_clock)
    plan = None
    # the measured SEs' aim and how far max_spp may grow towards it (re-planned from
    # the fit's own renders where max_spp is the plan's)
    aim = precision if precision is not None else (PLAN_PRECISION if max_spp is None
                                                   else None)
    spp_limit = PLAN_MAX * int(spp) if max_spp is None else max_spp
    planned_cap = jacobian_spp is None      # the cap, if any, is the plan's (REPLAN_CAP)
    if optimizer in ("lm", "gauss-newton") and (max_spp is None or jacobian_spp is None):
        # the defaults: max_spp and the Jacobians' spp cap from one pair's measured
        # noise at the start (plan_spp; the dependence check on its columns)
        plan = plan_spp(objective, theta0, bounds, spp, seed,
                        ERROR_PAIRS if error_bars is True else int(n_pairs or 1),
                        len(names), precision or PLAN_PRECISION, max_spp, jacobian_spp,
                        check=columns_check)
        max_spp, jacobian_spp = plan.max_spp, plan.jacobian_spp
    if max_spp is None:
        max_spp = 16 * int(spp)
    if jacobian_spp is not None and jacobian_spp < max_spp:
        from .split_spp import SplitSpp
        objective = SplitSpp(objective, int(jacobian_spp))
    objective.spp = int(spp)
    u = np.array([b.to_u(x, n) for b, x, n in zip(bounds, theta0, names)])
    labels = [shorts.get(nm, nm) for nm in names]
    last_modes = (None, 0)

    # the error bars come from the last iteration's own K sub-pairs where it has them
    # (lm/gn at K·4 spp or more: no renders after the fit), else from K more pairs
    own_pairs = n_pairs if n_pairs and error_spp is None and not pairs_step else 0

    def reserve(cur_spp):
        # the error bars' Jacobian·spp: 2K Jacobians at error_spp (see below)
        if not n_pairs:
            return 0.0
        return 2 * n_pairs * (int(error_spp) if error_spp is not None
                              else max(cur_spp // n_pairs, 4))
    weak, error_cost = [], {}
    messages, stage_log, cov_u, gn_log, final_spp = [], [], None, [], spp
    converged = None      # LM/GN's own verdict (GNInfo.converged); None for the others
    own = None
    try:
        per_stage = [iterations // stages + (k < iterations % stages) for k in range(stages)]
        for k, its in enumerate(per_stage):
            if its == 0:
                continue
            # the recorder's clock runs from the start of the fit: every stage gets the
            # whole budget and stops once the fit as a whole passes it
            left = time_budget
            objective.loss = loss.stage(k, stages)
            if optimizer == "adam":
                u = run_adam(objective, u, bounds, recorder, its, lr=lr, seed=seed + 7919 * k,
                             time_budget=left)
                messages.append(f"adam: {its} steps")
            elif optimizer in ("lm", "gauss-newton"):
                last = k == stages - 1
                u, info = run_gauss_newton(
                    objective, u, bounds, recorder, damped=optimizer == "lm",
                    iterations=its, spp=spp, max_spp=max_spp if last else spp,
                    seed=tea(seed, 1000 + k), time_budget=left,
                    check_columns=columns_check if k == 0 else None,
                    names=labels if k == 0 else None, notify=recorder.note,
                    reserve=reserve if last else None, pairs=own_pairs if last else 0,
                    precision=precision if last and own_pairs else None,
                    end_polish=end_polish and last, aim=aim if last else None,
                    spp_limit=max(int(spp_limit), int(max_spp)) if last else None,
                    replan_cap=PLAN_R if REPLAN_CAP and planned_cap and last else None)
                weak += info.identifiability or []
                messages.append(f"{optimizer}: {info.message}")
                if last:
                    last_modes = (info.modes, info.modes_spp)
                    converged = info.converged
                cov_u, gn_log, final_spp = info.cov_u, gn_log + info.log, info.spp
                own = info.pairs if last else None
            else:
                from .bridge import run_optimistix
                name = optimizer.replace("optx-", "")
                u, msg = run_optimistix(name, objective, u, bounds, recorder, its,
                                        seed=seed, rtol=rtol, atol=atol)
                messages.append(msg)
            stage_log.append({"stage": k, "loss": objective.loss.name,
                              "iterations_so_far": recorder.iteration,
                              "seconds": recorder.seconds})
            if time_budget is not None and recorder.elapsed > time_budget:
                messages.append(f"time budget {time_budget:g} s reached")
                break
        objective.loss = loss
        if plan is not None:
            messages.append(plan.describe())
        theta = np.array([float(b.to_theta(x)) for b, x in zip(bounds, u)])
        found = []          # the combinations the images do not determine, at the result
        if own is not None:
            # the last iteration's K sub-pairs measured the covariance of its step:
            # the error bars cost nothing more
            K, spp_e = own
            error_cost = {"pairs": K, "spp": int(spp_e), "jacobians": 0,
                          "polished": False, "seconds": 0.0, "cpu_seconds": 0.0,
                          "own": True}
            found = _last_modes(last_modes, labels)
        elif n_pairs and supports_forward(integ) and loss.least_squares:
            K = int(n_pairs)
            spp_e = int(error_spp) if error_spp is not None else max(final_spp // K, 4)
            u, cov_u, found, error_cost = _error_bars(objective, u, bounds, seed, spp_e, K,
                                                      labels, pairs_step)
            if last_modes[0] is not None and last_modes[1] >= 2 * spp_e:
                # the fit's own last curvature (one pair at the final spp) is measured
                # better than the error bars' pairs (K at final spp / K): it decides
                found = _last_modes(last_modes, labels)
        elif n_pairs:
            cov_u = None        # asked for, but no forward mode / not least squares
        weak += found
        for item in found:
            recorder.note(item["message"] + " (measured at the result)")
        theta = np.array([float(b.to_theta(x)) for b, x in zip(bounds, u)])
        objective.spp = final_spp
        final = objective.value(theta, tea(seed, 99991))
        recorder.record(final, theta, spp=final_spp, kind="final")
    finally:
        recorder.close()
        for integ_, attr, was in grid_was:
            setattr(integ_, attr, was)
    errors, cov_theta = {}, None
    if cov_u is not None:
        chain = np.array([float(b.dtheta_du(x)) for b, x in zip(bounds, u)])
        cov_theta = cov_u * np.outer(chain, chain)
        errors = {n: float(np.sqrt(max(cov_theta[i, i], 0.0))) for i, n in enumerate(names)}
    return FitResult(
        optimizer=optimizer, integrator=integrator_name(integ), loss_name=loss.name,
        spp=spp, names=names, start=dict(zip(names, theta0.tolist())),
        values=dict(zip(names, theta.tolist())), loss=float(final),
        iterations=recorder.iteration, evaluations=objective.evaluations,
        seconds=recorder.seconds, message="; ".join(messages), curve=recorder.curve,
        stages=stage_log, errors=errors,
        covariance=None if cov_theta is None else cov_theta.tolist(), short_names=shorts,
        log=gn_log, final_spp=final_spp, identifiability=weak, error_cost=error_cost,
        converged=converged, spp_plan=None if plan is None else asdict(plan))


#: ``majorant_grid`` values :func:`fit` accepts (besides True/False).
GRID_MODES = ("auto", "interval", "rebuild", "off")
#: Relative half-width of the parameter box a fit's majorant grid is proved over
#: (``FieldMedium.set_majorant_slack``): v ± FIT_GRID_SLACK·|v| per fitted unknown.
#: Measured (``bench_fit.py --parts grid``, fuzzy ball 32², 16 spp, 6 LM iterations' work):
#: CPU 0.73× (α) and 0.53× (α, density, albedo, sky) of the grid off, 0.50×/0.58× of a
#: rebuild per step; 0.1 gave 1.01×/0.70× (more rebuilds, a tighter grid).
FIT_GRID_SLACK = 0.25

#: Properties whose change leaves a field medium's majorant-grid geometry (W⁺) alone.
_GRID_SAFE = ("density", "exponent", "albedo", "albedo_skeleton", "albedo_boundary",
              "emission", "emission_skeleton", "emission_boundary", "emission_scale",
              "temperature_skeleton", "temperature_boundary")


def _changes_bounds(key: str) -> bool:
    parts = [p for p in key.split(".") if p not in ("value", "data")]
    if "perturbation" in parts or "deformation" in parts:
        return True
    return parts[-1] in ("alpha", "smoothing", "span", "pw", "to_world")


#: ``null_margin`` a fit gives hypertexture_volpath when the scene did not set one: the
#: detached raised majorant (tracking.field_step), whose Jacobian columns are far less
#: noisy (density 31×, α 1.5× on the fuzzy ball); plain renders keep the tight majorant
#: (0), whose optically thick emitters are noise-free.
FIT_NULL_MARGIN = 0.2


def _margin_policy(integrators):
    """Set hypertexture_volpath's ``null_margin`` to :data:`FIT_NULL_MARGIN` for the fit
    where the scene left it at its default; returns [(integrator, attribute, previous)]."""
    out = []
    for integ in integrators:
        if any(integ is i for i, _, _ in out):
            continue
        if hasattr(integ, "null_margin") and not getattr(integ, "null_margin_given", True):
            out.append((integ, "null_margin", integ.null_margin))
            integ.null_margin = FIT_NULL_MARGIN
    return out


def check_grid_mode(mode):
    """The ``majorant_grid`` argument of :func:`fit`, normalised ('auto', 'interval',
    'rebuild', 'off'); True = 'rebuild', False = 'off'."""
    if mode is True or mode is False:
        return "rebuild" if mode else "off"
    m = str(mode).lower() if isinstance(mode, str) else None
    if m not in GRID_MODES:
        raise FitError(f"fit: 'majorant_grid' must be one of {', '.join(GRID_MODES)} "
                       f"(or True/False), got {mode!r}")
    return m


def _grid_slack(params, unknowns):
    """{medium: {name: slack}} for the unknowns that change a field medium's grid
    geometry, or None when one of them cannot be covered by a parameter box (a noise
    parameter other than frequency/offset/amplitude, a deformation, to_world, a blend,
    a skin …)."""
    out = {}
    for u in unknowns:
        if not _changes_bounds(u.key):
            continue
        node = params.properties[u.key][2] if u.key in params.properties else None
        name = [q for q in u.key.split(".") if q not in ("value", "data")][-1]
        owner = None
        for m in _field_media(params):
            if node is m or node is getattr(m, "perturbation", None):
                owner = m
        if owner is None or name not in owner.majorant_interval_params():
            return None
        out.setdefault(owner, {})[name] = FIT_GRID_SLACK
    return out


def _field_media(params):
    """The field media (with a majorant grid) among the traversed objects."""
    seen = []
    for key in params.keys():
        node = params.properties[key][2]
        if hasattr(node, "set_majorant_slack") and not any(node is m for m in seen):
            seen.append(node)
    return seen


def _grid_policy(integrators, unknowns, mode, params_list=()):
    """Set ``use_majorant_grid`` on the integrators (and a parameter box on the media)
    for the fit (see :func:`fit`); returns [(object, attribute, previous value)] to
    restore.

    'rebuild': the grid on, rebuilt at every new value of a geometry unknown; 'off': no
    grid; 'interval': the grid on, proved over a box of ±:data:`FIT_GRID_SLACK` around
    the current values of the geometry unknowns and rebuilt only when a step leaves it
    (where the medium cannot prove such a box: 'off'); 'auto': 'interval' where the
    scene has the grid on, else off (the scene's choice is kept)."""
    mode = check_grid_mode(mode)
    changes = any(_changes_bounds(u.key) for u in unknowns)
    slack = {}
    if changes and mode in ("auto", "interval"):
        for params in params_list:
            got = _grid_slack(params, unknowns)
            if got is None:
                slack = None
                break
            slack.update(got)
    out = []
    for integ in integrators:
        if not hasattr(integ, "use_majorant_grid") or any(integ is i for i, _, _ in out):
            continue
        was = integ.use_majorant_grid
        if mode == "auto":
            new = was and (not changes or slack is not None)
        elif mode == "interval":
            new = not changes or slack is not None
        else:
            new = mode == "rebuild"
        out.append((integ, "use_majorant_grid", was))
        integ.use_majorant_grid = new
    if slack and any(getattr(i, "use_majorant_grid", False) for i in integrators):
        for medium, entries in slack.items():
            out.append((medium, "majorant_slack", medium.majorant_slack))
            medium.set_majorant_slack(entries)
    return out


def _check_dependence(objective, theta, names, shorts, seed):
    """Raise :class:`NotDependingError` naming the unknowns whose derivative a cheap
    reverse-mode probe (random image direction, 1 spp) measures as exactly zero."""
    g = objective.probe(theta, tea(seed, 424242), spp=1)
    scale = np.maximum(np.abs(theta), 1.0)
    _raise_dead(g * scale, names, shorts, "a derivative probe measured zero")


def _raise_dead(mag, names, shorts, how):
    dead = [i for i, x in enumerate(mag) if not x > 1e-7 * max(float(mag.max()), 1e-30)
            or x == 0.0]
    if dead:
        listed = ", ".join(f"'{shorts.get(names[i], names[i])}' ({names[i]})" for i in dead)
        raise NotDependingError(
            f"fit: the rendered images do not depend on {listed}: {how} (not visible "
            "from the sensors, no derivative through this integrator, or a "
            "non-differentiable setting such as profile='hard' for alpha). Remove them "
            "from --params.", [names[i] for i in dead])


#: Independent pairs of Jacobians the error bars are measured from (``error_bars=True``).
ERROR_PAIRS = 4


def _last_modes(last_modes, labels):
    """The identifiability report of the last iteration's curvature ``last_modes``
    (modes, spp), as the result's."""
    modes, at = last_modes
    found = identifiability(modes, labels) if modes is not None else []
    for item in found:
        item["stage"] = f"result (last iteration, {at} spp)"
    return found


def _error_bars(objective, u, bounds, seed, spp, K, labels, polish):
    """(u, covariance in u, identifiability report, cost) at the result from K
    independent pairs of Jacobians at ``spp`` (:func:`.gauss_newton.pair_estimate`);
    with ``polish`` u takes the pairs' mean Gauss–Newton step first."""
    import time
    from .gauss_newton import _clip_u, _trust
    w0, c0 = time.perf_counter(), time.process_time()
    theta = np.array([float(b.to_theta(x)) for b, x in zip(bounds, u)])
    chain = np.array([float(b.dtheta_du(x)) for b, x in zip(bounds, u)])
    objective.spp = spp
    nes = []
    for k in range(K):
        ra, Ja = objective.residual_jacobian(theta, tea(seed, 77001 + 2 * k))
        rb, Jb = objective.residual_jacobian(theta, tea(seed, 77002 + 2 * k))
        nes.append(normal_equations(ra, Ja * chain, rb, Jb * chain))
    est = pair_estimate(nes)
    u_in = np.array(u, np.float64)
    if polish:
        scales = np.array([max(abs(float(x)), 1.0) if b.kind == "identity" else 1.0
                           for b, x in zip(bounds, u)])
        u = _clip_u(u + _trust(est.step(), 0.5, scales), bounds)
    found = identifiability(est.modes, labels)
    for item in found:
        item["stage"] = f"result ({K} pairs at {spp} spp)"
    # the optimiser's own end point and its error bar (one step's noise at these
    # pairs), kept for comparison with the polished one
    c_in = est.covariance(False) * np.outer(chain, chain)
    cost = {"pairs": K, "spp": int(spp), "jacobians": 2 * K, "polished": bool(polish),
            "seconds": time.perf_counter() - w0, "cpu_seconds": time.process_time() - c0,
            "unpolished": [float(b.to_theta(x)) for b, x in zip(bounds, u_in)],
            "unpolished_errors": np.sqrt(np.maximum(np.diag(c_in), 0.0)).tolist()}
    return u, est.covariance(polish), found, cost


def _targets(scene, targets) -> list:
    """[(sensor, H×W×3 array)] from the forms :func:`fit` accepts."""
    sensors = scene.sensors()
    if not sensors:
        raise FitError("fit: the scene has no sensor")
    if isinstance(targets, (str, np.ndarray)) or hasattr(targets, "__fspath__"):
        targets = [targets]
    targets = list(targets)
    if not targets:
        raise FitError("fit: no target image given")
    pairs = []
    for i, t in enumerate(targets):
        sensor, image = (t if isinstance(t, tuple) and len(t) == 2 else (i, t))
        if isinstance(sensor, (int, np.integer)):
            if not 0 <= sensor < len(sensors):
                raise FitError(f"fit: target {i} is for sensor {sensor}, but the scene "
                               f"has {len(sensors)} sensor(s)")
            sensor = sensors[int(sensor)]
        size = tuple(int(v) for v in sensor.film().crop_size())
        if isinstance(image, np.ndarray) or hasattr(image, "shape"):
            image = check_target(np.asarray(image), size, f"target {i}")
        else:
            image = read_target(image, size)
        pairs.append((sensor, image.astype(np.float64)))
    return pairs


# -- the spp plan of lm/gn's defaults (max_spp, jacobian_spp chosen from measured noise) ---
#: The relative standard error (SE/|θ|, every unknown) the default ``max_spp`` is chosen
#: to reach: the smallest max_spp of the schedule (spp·4^k, from :data:`PLAN_MIN` to
#: :data:`PLAN_MAX` times spp) whose predicted SEs (:func:`plan_spp`) are all below it.
PLAN_PRECISION = 0.01
#: The Jacobians' relative noise R = ΣVar(J)/ΣJ̄² (the worst column's) at which they are
#: capped: the cap is the power of two nearest (in log) to R₁/(K·PLAN_R) — the K
#: sub-renders' R₁/(K·cap) about this (g's noise then ≈ 1.25× what uncapped Jacobians
#: give; the curvature's relative noise small).  The variance × cost optimum of g alone,
#: √(R₁·S·c_r/c_J) (cap 4 on the fuzzy ball's 4 unknowns), was measured too noisy:
#: headline seed 2 ended 3.9 % off (density ± 6.6 %), since A's noise in the α–density
#: valley, which it ignores, then dominates the end point's error.
PLAN_R = 0.25
#: Re-plan the planned Jacobian cap from every iteration's own Jacobians (run_gauss_newton's
#: ``replan_cap``: raised where R₁ grows along the path).  Off: not measured better yet
#: (/work/notes/fitrepro.md); a given ``jacobian_spp`` is never re-planned.
REPLAN_CAP = False
#: max_spp is at least this times spp (the old default) and at most …
PLAN_MIN = 16
#: … this times spp
PLAN_MAX = 256


@dataclass
class SppPlan:
    """What :func:`plan_spp` measured and chose (``FitResult.spp_plan``)."""

    max_spp: int
    jacobian_spp: int | None         # None: Jacobians at the residual's spp
    spp: int                         # the probe pair's spp
    R: list                          # per unknown: ΣVar(J)/ΣJ̄² at one spp (R₁)
    predicted_se: list               # per unknown: relative SE predicted at max_spp
    precision: float
    cpu_seconds: float = 0.0

    def describe(self) -> str:
        cap = "uncapped" if self.jacobian_spp is None else f"capped at {self.jacobian_spp}"
        return (f"spp plan: max_spp {self.max_spp}, Jacobians {cap} (R₁ "
                + ", ".join(f"{r:.3g}" for r in self.R) + "; predicted relative SE at "
                f"max_spp ≤ {max(self.predicted_se):.2g}, aiming at {self.precision:g})")


def _plan_terms(ra, Ja, rb, Jb, rc, rd, block=3):
    """(R₁ per column, C₀, M) from one pair of independent renders at s₀ spp (J in u)
    and two more residuals (r_c, r_d) at independent seeds:
    R₁/s₀ = Σ½(J_a − J_b)² / ΣJ_aJ_b per column (:func:`~.gauss_newton.
    jacobian_noise_ratio`: the Jacobian's per-pixel variance against its signal, at s₀
    spp; numerator and denominator unbiased); C₀ = the
    covariance, at s₀, of the gradient's noise *at the optimum* (r̄ = 0, g's noise
    J̄ᵀε̄): with d = ½(r_c − r_d) (zero mean, the noise of a pair's mean residual in
    distribution), the blocks' cross product of J_a⊙d and J_b⊙d, symmetrised — unbiased
    for J̄ᵀCov(d)J̄ whatever the Jacobians' own noise (J_a, J_b, d independent; d from
    the pair's own residuals was not: a tangent's noise correlates with its primal's,
    which made the estimate negative for the fuzzy ball's α at 4 spp); far from the
    optimum the blocks of g
    itself carry the signal's spread and the Jacobian noise times r̄, which vanish
    there.  M: the pair's curvature at its lower confidence bound (eigenvalues less two
    standard errors).""" 
    from .gauss_newton import _block_sums, _psd_part, jacobian_noise_ratio
    ra, rb = np.asarray(ra, np.float64), np.asarray(rb, np.float64)
    Ja, Jb = np.asarray(Ja, np.float64), np.asarray(Jb, np.float64)
    R = jacobian_noise_ratio((Ja, Jb))
    d = 0.5 * (np.asarray(rc, np.float64) - np.asarray(rd, np.float64))
    Ga = _block_sums(Ja * d[:, None], block)
    Gb = _block_sums(Jb * d[:, None], block)
    C0 = _psd_part(0.5 * (Ga.T @ Gb + Gb.T @ Ga))
    # the curvature's lower confidence bound: each eigenvalue less two of its standard
    # errors (the blocks' spread), floored at 1e-4 of the largest — a direction the
    # start's pair cannot measure predicts a large SE (its regularised curvature, which
    # adds the SE, predicted the fuzzy ball's density SE 6× too small: seed 3 then
    # chose max_spp 64 and ended 3.6 % off)
    ne = normal_equations(ra, Ja, rb, Jb, block)
    w, V = np.linalg.eigh(0.5 * (ne.A + ne.A.T))
    se = ne.se_eig if ne.se_eig is not None else np.zeros_like(w)
    low = np.maximum(w - 2.0 * se, 1e-4 * max(float(w.max()), 1e-300))
    M = (V * low) @ V.T
    return R, C0, M


def plan_choice(R1, C0, A, s0, spp, rel_chain, K, n, precision=PLAN_PRECISION,
                lo=PLAN_MIN, hi=PLAN_MAX):
    """(max_spp, jacobian cap or None, predicted relative SEs at max_spp) from the
    measured noise (:func:`_plan_terms`; ``rel_chain`` = |dθ/du|/|θ| per unknown at the
    start, ``K`` the sub-pairs an iteration at max spp is split into, ``n`` unknowns).

    Near the optimum, with the residuals of a side at S spp in all and its Jacobians at
    S_J, g = ½(J_aᵀr_b + J_bᵀr_a) has the noise J̄ᵀε̄ (∝ 1/S) plus ½(E_aᵀε_b + E_bᵀε_a),
    the Jacobians' noise times the residuals', which adds R₁/S_J of it:
    Cov(g) ≈ C₀·(s₀/S)·(1 + R₁/S_J), and the end point's covariance is
    A⁻¹Cov(g)A⁻¹.  A side costs c_r·S + c_J·S_J; at a given S the product of variance
    and cost would be smallest at S_J = √(R₁·S·c_r/c_J) (c_r/c_J, a residual's cost per
    spp over an n-column Jacobian's, ≈ 1/(2(n + 1)): measured 1/11 on the fuzzy ball's 4
    columns, 1/6 on the fireball's 3), but that ignores the curvature's noise and was
    measured too low (:data:`PLAN_R`): the cap makes R₁/S_J about :data:`PLAN_R`
    (per render: /K, the nearest power of two, at least ``spp``; none where that
    reaches S/K).  max_spp: the smallest spp·4^k in
    [lo, hi]·spp whose predicted relative SEs are all below ``precision``
    (``hi``·spp where none is)."""
    R1 = np.asarray(R1, np.float64)
    Rmax = float(np.max(R1)) if np.all(np.isfinite(R1)) else np.inf
    Ai = np.linalg.inv(A)
    S0 = Ai @ C0 @ Ai
    cand, s = [], int(spp * lo)
    while s <= int(spp * hi):
        cand.append(s)
        s *= 4
    if not cand:
        cand = [int(spp * hi)]
    best = None
    for S in cand:
        k = K if K >= 2 and S % K == 0 and S // K >= 4 else 1
        per = S // k
        if np.isfinite(Rmax):
            cap = cap_for_noise(Rmax, k, spp, PLAN_R)
        else:
            cap = per
        cap = None if cap >= per else cap
        SJ = S if cap is None else k * cap
        infl = 1.0 + (Rmax / SJ if np.isfinite(Rmax) else 1.0)
        se = np.sqrt(np.maximum(np.diag(S0), 0.0) * (s0 / S) * infl) * rel_chain
        best = (S, cap, se)
        if np.all(se <= precision):
            break
    return best


def plan_spp(objective, theta, bounds, spp, seed, K, n, precision=PLAN_PRECISION,
             max_spp=None, jacobian_spp=None, check=None) -> SppPlan:
    """Render one pair of Jacobians at the start (``spp`` each, seeds from ``seed``: the
    plan is reproducible from it) and choose lm/gn's ``max_spp`` and Jacobian cap from
    their measured noise (:func:`plan_choice`); a given ``max_spp`` / ``jacobian_spp``
    is kept."""
    import time
    from .gauss_newton import _chain, tea
    c0 = time.process_time()
    chain = _chain(bounds, [b.to_u(x) for b, x in zip(bounds, theta)])
    objective.spp = int(spp)
    ra, Ja = objective.residual_jacobian(theta, tea(seed, 515151))
    rb, Jb = objective.residual_jacobian(theta, tea(seed, 515152))
    if check is not None:
        check(Ja * chain, Jb * chain)
    rc = objective.residual(theta, tea(seed, 515153))
    rd = objective.residual(theta, tea(seed, 515154))
    R, C0, A = _plan_terms(ra, Ja * chain, rb, Jb * chain, rc, rd)
    R1 = R * spp
    rel = np.abs(chain) / np.maximum(np.abs(np.asarray(theta, np.float64)), 1e-12)
    rel = np.where(np.abs(theta) > 0, rel, np.abs(chain))
    lo, hi = (PLAN_MIN, PLAN_MAX) if max_spp is None else (max_spp / spp, max_spp / spp)
    S, cap, se = plan_choice(R1, C0, A, spp, spp, rel, K, n, precision, lo, hi)
    if max_spp is not None:
        S = int(max_spp)
    if jacobian_spp is not None:
        cap = int(jacobian_spp)
    return SppPlan(int(S), None if cap is None else int(cap), int(spp),
                   [float(x) for x in R1], [float(x) for x in se], float(precision),
                   time.process_time() - c0)
