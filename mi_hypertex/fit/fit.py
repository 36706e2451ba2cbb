"""``mi_hypertex.fit.fit``: fit scene parameters to target images."""

from __future__ import annotations

import mitsuba as mi
import numpy as np

from .adam import run_adam
from .losses import make_loss
from .objective import Objective, choose_integrator, forward_mode_error, integrator_name, \
    supports_forward
from .params import FitError, check_target, read_target, resolve
from .result import FitResult, Recorder

__all__ = ["fit", "OPTIMIZERS"]

#: Accepted optimiser names: Dr.Jit's Adam and optimistix's solvers through the bridge.
OPTIMIZERS = ("adam", "lm", "gauss-newton", "bfgs")
_ALIASES = {"levenberg-marquardt": "lm", "gn": "gauss-newton", "gauss_newton": "gauss-newton"}


def fit(scene, targets, params, *, loss="l2", optimizer: str = "adam",
        iterations: int = 100, spp: int = 4, integrator=None, max_depth: int = 6,
        lr: float = 0.05, seed: int = 1, coarse_to_fine: int = 1, rtol: float = 1e-3,
        atol: float = 1e-6, time_budget: float | None = None, progress: bool = False,
        callback=None) -> FitResult:
    """Fit ``params`` of ``scene`` so that its renders match ``targets``.

    * ``scene``: an ``mi.Scene`` (changed in place: it ends at the fitted values);
    * ``targets``: an image (H×W×3 array) or path (.exr, .png) for sensor 0, a list of
      them for sensors 0, 1, …, or a list of ``(sensor, image)`` pairs (an ``mi.Sensor``
      or its index).  Each must match its film size and be finite;
    * ``params``: names of continuous ``mi.traverse`` keys (any unambiguous suffix,
      ``name[i]`` for one component), a list or a comma-separated string;
    * ``loss``: 'l2', 'l1', 'multiscale' or a :class:`~mi_hypertex.fit.losses.Loss`;
    * ``optimizer``: 'adam' (Dr.Jit, re-seeded every step, step size ``lr`` in the
      unconstrained coordinates), or optimistix's 'lm', 'gauss-newton' (need forward
      mode) or 'bfgs' (reverse mode) on the loss at the fixed ``seed``;
    * ``iterations``: Adam steps / the solver's ``max_steps``; ``time_budget`` (s) stops
      Adam early; ``coarse_to_fine`` = K > 1 splits the iterations into K stages whose
      multiscale loss starts at its coarsest level and ends at full resolution;
    * ``integrator``: default :func:`~mi_hypertex.fit.objective.choose_integrator`.

    Returns a :class:`~mi_hypertex.fit.result.FitResult`.
    """
    optimizer = _ALIASES.get(str(optimizer).lower(), str(optimizer).lower())
    if optimizer not in OPTIMIZERS:
        raise FitError(f"fit: unknown optimizer '{optimizer}'; use one of "
                       + ", ".join(OPTIMIZERS))
    if not (isinstance(iterations, int) and iterations >= 1):
        raise FitError(f"fit: 'iterations' must be a positive integer, got {iterations!r}")
    if not (isinstance(spp, int) and spp >= 1):
        raise FitError(f"fit: 'spp' must be a positive integer, got {spp!r}")
    loss = make_loss(loss)
    stages = int(coarse_to_fine)
    if stages > 1 and loss.levels == 1:
        raise FitError("fit: coarse_to_fine needs a multiscale loss (loss='multiscale')")
    pairs = _targets(scene, targets)
    params_ = mi.traverse(scene)
    unknowns = resolve(params_, params)
    integrator = choose_integrator(scene, integrator, max_depth)
    least_squares = optimizer in ("lm", "gauss-newton")
    if least_squares and not supports_forward(integrator):
        raise forward_mode_error(integrator)
    if least_squares and not loss.least_squares:
        raise FitError(f"fit: loss '{loss.name}' is not a sum of squares; '{optimizer}' "
                       "needs 'l2' or 'multiscale' (use adam or bfgs for 'l1')")

    objective = Objective(scene, unknowns, pairs, integrator, spp, loss)
    bounds = [u.bound for u in unknowns]
    names = [u.label for u in unknowns]
    u = np.array([b.to_u(x, n) for b, x, n in zip(bounds, objective.start, names)])
    recorder = Recorder(names, iterations, progress, f"fit {optimizer}", callback)
    messages, stage_log = [], []
    try:
        per_stage = [iterations // stages + (k < iterations % stages) for k in range(stages)]
        for k, its in enumerate(per_stage):
            if its == 0:
                continue
            objective.loss = loss.stage(k, stages)
            if optimizer == "adam":
                u = run_adam(objective, u, bounds, recorder, its, lr=lr, seed=seed + 7919 * k,
                             time_budget=time_budget)
                messages.append(f"adam: {its} steps")
            else:
                from .bridge import run_optimistix
                u, msg = run_optimistix(optimizer, objective, u, bounds, recorder, its,
                                        seed=seed, rtol=rtol, atol=atol)
                messages.append(msg)
            stage_log.append({"stage": k, "loss": objective.loss.name,
                              "iterations_so_far": recorder.iteration,
                              "seconds": recorder.seconds})
        objective.loss = loss
        theta = np.array([float(b.to_theta(x)) for b, x in zip(bounds, u)])
        final = objective.value(theta, seed)
        recorder.record(final, theta)
    finally:
        recorder.close()
    return FitResult(
        optimizer=optimizer, integrator=integrator_name(integrator), loss_name=loss.name,
        spp=spp, names=names, start=dict(zip(names, objective.start.tolist())),
        values=dict(zip(names, theta.tolist())), loss=float(final),
        iterations=recorder.iteration, evaluations=objective.evaluations,
        seconds=recorder.seconds, message="; ".join(messages), curve=recorder.curve,
        stages=stage_log)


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
