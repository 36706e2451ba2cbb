"""Fits for multimodal parameters: several starting points and coarse-to-fine over film
resolution, around :func:`mi_hypertex.fit.fit`.

* ``starts`` = K: the given start and K − 1 others spread about it (multiplicative
  log-normal for positive parameters, additive for unbounded ones, inside the range of
  bounded ones), each fitted; the one with the lowest loss — re-evaluated for every start
  at one common seed and spp, so that the comparison is not a comparison of noise — is
  kept and returned, every start's outcome is in ``result.starts``.  With ``ray`` the
  starts run as Ray tasks (``pip install 'mi-hypertex[anim]'``); each task reloads the
  scene with ``reload`` (a picklable callable returning the scene or scenes).
* ``film_levels`` = K: K stages at film resolutions res/2^(K−1), …, res/2, res; the
  targets are box-downsampled 2×2 per level (the film size must be divisible by
  2^(K−1)).  A coarse image has fewer, less noisy pixels per render and a wider basin in
  frequency/offset (structures finer than a pixel average out); each stage starts where
  the previous ended, and only the last stage's error bars are kept.
"""

from __future__ import annotations

import numpy as np

from .fit import _targets, fit
from .gauss_newton import tea
from .params import FitError, resolve

__all__ = ["fit_strategies", "fit_coarse_to_fine", "spread_starts"]


def fit_strategies(scene, targets, params, *, starts: int = 1, spread: float = 0.3,
                   ray: bool = False, film_levels: int = 1, reload=None, seed: int = 1,
                   **kw):
    """:func:`fit` with ``starts`` starting points and ``film_levels`` coarse-to-fine
    stages (module docstring); ``kw`` goes to :func:`fit`."""
    if starts <= 1:
        return fit_coarse_to_fine(scene, targets, params, film_levels=film_levels,
                                  seed=seed, **kw)
    scenes = scene if isinstance(scene, (list, tuple)) else [scene]
    unknowns = resolve(_params(scenes[0]), params)
    labels = [u.label for u in unknowns]
    points = spread_starts(unknowns, starts, spread, seed)
    kw = dict(kw, progress=False)
    if ray:
        outcomes = _run_ray(reload, targets, params, points, labels, film_levels, seed, kw)
    else:
        outcomes = []
        for k, point in enumerate(points):
            _write(scenes, labels, point)
            res = fit_coarse_to_fine(scene, targets, params, film_levels=film_levels,
                                     seed=seed + 101 * k, **kw)
            outcomes.append(res)
    # compare every start at one seed and spp
    spp = max((r.final_spp or r.spp) for r in outcomes)
    losses = [_loss_at(scene, targets, params, r.values, labels, spp, seed, kw)
              for r in outcomes]
    best = int(np.argmin(losses))
    result = outcomes[best]
    _write(scenes, labels, [result.values[n] for n in labels])
    result.starts = [{"start": dict(zip(labels, map(float, p))), "values": r.values,
                      "errors": r.errors, "loss": float(L), "seconds": r.seconds,
                      "kept": k == best} for k, (p, r, L) in
                     enumerate(zip(points, outcomes, losses))]
    result.message += f"; best of {starts} starts (start {best})"
    return result


def spread_starts(unknowns, k: int, spread: float, seed: int = 1) -> list[np.ndarray]:
    """The given start and k − 1 others about it (reproducible from ``seed``)."""
    rng = np.random.default_rng(seed)
    out = [np.array([u.start for u in unknowns])]
    for _ in range(k - 1):
        point = []
        for u in unknowns:
            z = rng.normal()
            b, x = u.bound, u.start
            if b.kind == "identity":
                point.append(x + spread * max(abs(x), 1.0) * z)
            elif b.kind == "log":
                point.append(b.lo + (x - b.lo) * np.exp(spread * z))
            else:
                span = b.hi - b.lo
                point.append(float(np.clip(x + spread * span * 0.5 * z,
                                           b.lo + 0.02 * span, b.hi - 0.02 * span)))
        out.append(np.array(point))
    return out


def fit_coarse_to_fine(scene, targets, params, *, film_levels: int = 1, seed: int = 1,
                       **kw):
    """:func:`fit` in ``film_levels`` stages over film resolution (module docstring)."""
    if film_levels <= 1:
        return fit(scene, targets, params, seed=seed, **kw)
    scenes = scene if isinstance(scene, (list, tuple)) else [scene]
    per_scene = targets if len(scenes) > 1 else [targets]
    pairs = [_targets(s, t) for s, t in zip(scenes, per_scene)]
    factor = 2 ** (film_levels - 1)
    for ps in pairs:
        for _, img in ps:
            if img.shape[0] % factor or img.shape[1] % factor:
                raise FitError(f"fit: film_levels={film_levels} needs the film size "
                               f"({img.shape[1]}x{img.shape[0]}) divisible by {factor}")
    stages, result, total = [], None, 0.0
    budget = kw.pop("time_budget", None)
    for level in range(film_levels - 1, -1, -1):
        f = 2 ** level
        staged = []
        for s, ps in zip(scenes, pairs):
            _set_film(s, ps, f)
            staged.append([(sensor, _down(img, f)) for sensor, img in ps])
        left = None if budget is None else max(budget - total, 1e-3)
        stage_kw = dict(kw)
        if level:                      # coarse stages: no error bars, no final spp
            stage_kw.update(error_bars=False, max_spp=kw.get("spp", 4))
        try:
            result = fit(scene, staged if len(scenes) > 1 else staged[0], params,
                         seed=seed + 31 * level, time_budget=left, **stage_kw)
        finally:
            for s, ps in zip(scenes, pairs):
                _set_film(s, ps, 1)
        total += result.seconds
        stages.append({"film": f"{pairs[0][0][1].shape[1] // f}x"
                               f"{pairs[0][0][1].shape[0] // f}",
                       "values": result.values, "seconds": result.seconds,
                       "iterations": result.iterations})
    result.stages = stages
    result.seconds = total
    result.message += f"; coarse-to-fine over {film_levels} film resolutions"
    return result


# -- helpers ---------------------------------------------------------------------------
def _params(scene):
    import mitsuba as mi
    return mi.traverse(scene)


def _write(scenes, labels, values):
    """Write θ (by label ``key`` / ``key[i]``) into every scene."""
    import mitsuba as mi
    for s in scenes:
        params = mi.traverse(s)
        unknowns = resolve(params, labels)
        for u, v in zip(unknowns, values):
            cur = np.asarray(params[u.key].numpy(), np.float64).ravel()
            if u.index is None:
                cur[:] = v
            else:
                cur[u.index] = v
            old = params[u.key]
            params[u.key] = type(old)(*map(float, cur)) if len(cur) > 1 else \
                type(old)(float(cur[0]))
        params.update()


def _loss_at(scene, targets, params, values, labels, spp, seed, kw):
    from .losses import make_loss
    from .objective import MultiObjective, Objective, choose_integrator
    scenes = scene if isinstance(scene, (list, tuple)) else [scene]
    per_scene = targets if len(scenes) > 1 else [targets]
    _write(scenes, labels, [values[n] for n in labels])
    parts = []
    for s, t in zip(scenes, per_scene):
        unknowns = resolve(_params(s), labels)
        integ = choose_integrator(s, kw.get("integrator"), kw.get("max_depth", 6))
        parts.append(Objective(s, unknowns, _targets(s, t), integ, spp,
                               make_loss(kw.get("loss", "l2"))))
    obj = parts[0] if len(parts) == 1 else MultiObjective(parts)
    return obj.value(obj.start, tea(seed, 5150))


def _set_film(scene, pairs, f):
    """Film size of each target's sensor: the target's divided by ``f`` (1: the
    original), through the sensor's traverse (its camera follows the film)."""
    import mitsuba as mi
    for sensor, img in pairs:
        w, h = img.shape[1] // f, img.shape[0] // f
        sp = mi.traverse(sensor)
        for k in ("film.size", "film.crop_size"):
            if k in sp.keys():
                sp[k] = mi.ScalarVector2u(w, h)
        sp.update()


def _down(img, f):
    if f == 1:
        return img
    h, w = img.shape[0] // f, img.shape[1] // f
    return img[:h * f, :w * f].reshape(h, f, w, f, -1).mean(axis=(1, 3))


def _run_ray(reload, targets, params, points, labels, film_levels, seed, kw):
    if reload is None:
        raise FitError("fit: starts on Ray need 'reload' (a callable that loads the "
                       "scene in each worker)")
    try:
        import ray
    except ImportError as e:
        raise FitError("fit: --ray needs Ray: pip install 'mi-hypertex[anim]'") from e
    if not ray.is_initialized():
        ray.init(num_cpus=None, include_dashboard=False, log_to_driver=False)

    @ray.remote
    def one(k, point):
        import mi_hypertex  # noqa: F401  (registers the plugins in the worker)
        sc = reload()
        sc = sc[0] if isinstance(sc, list) and len(sc) == 1 else sc
        scs = sc if isinstance(sc, list) else [sc]
        # the worker's own keys: an unnamed object's key carries its id, which differs
        # from the driver's; the user's names resolve in the same order in both
        own = [u.label for u in resolve(_params(scs[0]), params)]
        _write(scs, own, point)
        res = fit_coarse_to_fine(sc, targets, params, film_levels=film_levels,
                                 seed=seed + 101 * k, **kw)
        return _relabel(res, own, labels)

    return ray.get([one.remote(k, p) for k, p in enumerate(points)])


def _relabel(res, own, labels):
    """A worker's result with its keys ``own`` renamed to the driver's ``labels``."""
    to = dict(zip(own, labels))
    ren = lambda d: {to.get(k, k): v for k, v in d.items()}  # noqa: E731
    res.names = [to.get(n, n) for n in res.names]
    res.start, res.values, res.errors = ren(res.start), ren(res.values), ren(res.errors)
    res.short_names = ren(res.short_names)
    for c in res.curve:
        if "params" in c:
            c["params"] = ren(c["params"])
    return res
