"""The objective of a fit: θ ↦ rendered images ↦ loss, with derivatives from Dr.Jit.

:class:`Objective` owns the scene's parameters, the targets (one per sensor), the
integrator, the spp and the loss, and offers, all on host arrays in θ (the scene's own
values; the reparameterisation u ↦ θ lives in the optimisers):

* :meth:`loss_grad` — L and dL/dθ by one primal render and one ``render_backward`` per
  target (reverse mode, any differentiable integrator);
* :meth:`residual_jacobian` — r and J = ∂r/∂θ (m × n) by n ``render_forward`` passes per
  target, one per unknown (forward mode; ``prbvolpath`` has none, see
  :class:`ForwardModeError`);
* :meth:`residual_groups`, :meth:`residual_jacobian_groups` — the same for K independent
  renders at spp/K, as the K sample groups of one render at spp (an independent sampler:
  every sample its own random stream), developed apart (mi_hypertex.splat): the tracing
  and launches of one render, not K (:meth:`groupable` says where it applies).

Both use Mitsuba's standard integrator API (``render``, ``render_forward``,
``render_backward``) with an explicit seed, so with the same seed for the primal and the
derivative passes (common random numbers) the loss is a deterministic function and the
derivatives are those of that function — what quasi-Newton and least-squares solvers need.
With different seeds (Adam) the gradient is decorrelated from the primal, as ``mi.render``
does.
"""

from __future__ import annotations

import contextlib

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import splat
from ..validation import check_traversed
from .losses import Loss
from .params import FitError, Unknown, placements

__all__ = ["Objective", "ForwardModeError", "choose_integrator", "supports_forward",
           "floor_covariance", "precision_floor", "render_reference",
           "FORWARD_INTEGRATOR"]

#: Our volumetric path tracer with forward mode (preferred for media when registered).
FORWARD_INTEGRATOR = "hypertexture_volpath"


class ForwardModeError(FitError):
    """The integrator cannot give Jacobian columns (no forward-mode derivatives)."""


# -- integrators -------------------------------------------------------------------------
def _registered(name: str) -> bool:
    try:
        mi.load_dict({"type": name})
        return True
    except Exception:
        return False


def _is_ad(integrator) -> bool:
    return isinstance(integrator, mi.CppADIntegrator)


def _python_defines(integrator, method: str) -> bool:
    """Whether a Python class (not Mitsuba's own) in the integrator's MRO defines
    ``method`` (e.g. our ``hypertexture_volpath``, whatever its base class)."""
    for cls in type(integrator).__mro__:
        if cls.__module__.startswith("mitsuba"):
            return False
        if method in vars(cls):
            return True
    return False


def _differentiable(integrator) -> bool:
    return _is_ad(integrator) or _python_defines(integrator, "render_backward") or \
        _python_defines(integrator, "render_forward")


def supports_forward(integrator) -> bool:
    """Whether ``integrator`` has a forward mode of its own: Mitsuba's Python AD
    integrators except ``prbvolpath`` (whose ``sample`` raises in forward mode), and any
    Python integrator that defines ``render_forward``.  C++ integrators (``path``,
    ``volpath``) only offer naive AD through the whole render, which takes minutes even
    for tiny images: not counted."""
    if "PRBVolpath" in type(integrator).__name__:
        return False
    return _is_ad(integrator) or _python_defines(integrator, "render_forward")


def _has_media(scene) -> bool:
    return any(s.interior_medium() is not None or s.exterior_medium() is not None
               for s in scene.shapes())


def choose_integrator(scene, integrator=None, max_depth: int = 6):
    """The integrator a fit renders with.

    * ``integrator`` given: an ``mi.Integrator``, a plugin name or a dict for
      ``mi.load_dict``;
    * else the scene's own when it is differentiable (prb, prb_projective, prbvolpath,
      direct_projective, hypertexture_volpath, …);
    * else, for a scene with media, ``hypertexture_volpath`` when it is registered (it
      has forward mode), otherwise ``prbvolpath`` (reverse mode only); for surfaces only,
      ``prb``.  ``max_depth`` is used for these defaults.
    """
    if integrator is not None:
        if isinstance(integrator, mi.Integrator):
            return integrator
        spec = {"type": integrator} if isinstance(integrator, str) else dict(integrator)
        if spec.get("type") not in ("prb_projective", "direct_projective"):
            spec.setdefault("max_depth", max_depth)
        try:
            return mi.load_dict(spec)
        except Exception as e:
            raise FitError(f"fit: cannot create integrator {spec}: {e}") from e
    own = scene.integrator()
    if _differentiable(own):
        return own
    if _has_media(scene):
        name = FORWARD_INTEGRATOR if _registered(FORWARD_INTEGRATOR) else "prbvolpath"
    else:
        name = "prb"
    return mi.load_dict({"type": name, "max_depth": max_depth})


def integrator_name(integrator) -> str:
    name = type(integrator).__name__
    try:
        name = integrator.class_().name() if hasattr(integrator, "class_") else name
    except Exception:
        pass
    return name


# -- the objective -------------------------------------------------------------------------
class Objective:
    """L(θ) = (1/T)·Σ_t loss(render(scene, sensor_t, θ), target_t)."""

    def __init__(self, scene, unknowns: list[Unknown], targets, integrator, spp: int,
                 loss: Loss):
        self.scene = scene
        self.params = mi.traverse(scene)
        self.unknowns = unknowns                 # the n scalar unknowns
        self.targets = targets                   # [(sensor, H×W×3 float array)]
        self.integrator = integrator
        self.spp = int(spp)
        self.loss = loss
        self.evaluations = 0                     # primal renders done (per target set)
        self._theta = None
        self._keys = list(dict.fromkeys(u.key for u in unknowns if u.placement is None))
        self._base = {k: _host(self.params[k]) for k in self._keys}
        self._placements = placements(self.params, unknowns)     # to_world unknowns

    @property
    def n(self) -> int:
        return len(self.unknowns)

    @property
    def start(self) -> np.ndarray:
        return np.array([u.start for u in self.unknowns], np.float64)

    # -- writing θ into the scene ----------------------------------------------------
    def set(self, theta, grad: bool = False) -> list:
        """Write θ into the scene (``params.update()``, which re-extracts a surface on a
        new value); with ``grad`` the width-1 θ variables (returned) have gradients
        enabled and every written value is linked to them."""
        theta = np.asarray(theta, np.float64).reshape(-1)
        if not np.all(np.isfinite(theta)):
            raise FitError(f"fit: the optimiser produced non-finite values {theta}")
        variables = []
        for u, t in zip(self.unknowns, theta):
            v = dr.opaque(mi.Float, float(t))
            if grad:
                dr.enable_grad(v)
            variables.append(v)
        for key in self._keys:
            base = self._base[key]
            comps = [mi.Float(float(c)) for c in base]
            for u, v in zip(self.unknowns, variables):
                if u.key != key:
                    continue
                for i in (range(len(comps)) if u.index is None else [u.index]):
                    comps[i] = v
                    base[i] = float(v[0])
            old = self.params[key]
            if not grad:      # the one validation path (same values, with or without AD)
                try:
                    check_traversed(self.params, key, np.array(base) if len(base) > 1
                                    else float(base[0]), context="fit")
                except ValueError as e:
                    raise FitError(f"fit: {e}") from None
            self.params[key] = comps[0] if len(comps) == 1 and isinstance(old, mi.Float) \
                else type(old)(*comps)
        for place in self._placements:
            self._write_placement(place, variables, grad)
        try:
            self.params.update()
        except ValueError as e:
            raise FitError(f"fit: the scene rejected θ = {theta.tolist()}: {e}") from e
        self._theta = theta
        return variables

    def _write_placement(self, place, variables, grad):
        """T(θ) of one to_world key from its placement unknowns (fit.params.Placement)."""
        values, names = {}, {}
        for u, v in zip(self.unknowns, variables):
            if u.placement is None or u.key != place.key:
                continue
            names[u.placement] = u.name
            if u.placement == "translate":
                t = values.setdefault("translate", [0.0, 0.0, 0.0])
                for i in (range(3) if u.index is None else [u.index]):
                    t[i] = v
            else:
                values[u.placement] = v
        if not grad:
            place.check(values, lambda kind: names.get(kind, kind))
        self.params[place.key] = mi.Transform4f(place.matrix(values))

    # -- primal ----------------------------------------------------------------------
    def render(self, seed: int, sensor, full: bool = False, groups: int = 1):
        """The image (H×W×3; ``full``: every channel the film writes); ``groups`` > 1
        (:meth:`groupable` objectives): the list of the images of the one wavefront's
        ``groups`` sample groups, each at spp/groups."""
        if groups > 1:
            self._need_groups(groups)
        # hypertexture_volpath's one-walk tracking draws other random numbers than its
        # path replay: off, so that L(θ; seed) and its derivative passes share them
        walk = getattr(self.integrator, "one_walk", None)
        if walk is not None:
            self.integrator.one_walk = False
        try:
            if _replayable(self.integrator):
                img = _primal_image(self, sensor, int(seed), groups)
                if groups > 1:
                    return [i if full else i[..., :3] for i in img]
            else:
                img = np.asarray(self.integrator.render(self.scene, sensor, seed=int(seed),
                                                        spp=self.spp), np.float64)
        finally:
            if walk is not None:
                self.integrator.one_walk = walk
        return img if full else img[..., :3]

    def images(self, theta, seed: int) -> list[np.ndarray]:
        self.set(theta)
        with dr.suspend_grad():
            out = [self.render(seed, s) for s, _ in self.targets]
        self.evaluations += 1
        return out

    def value(self, theta, seed: int) -> float:
        imgs = self.images(theta, seed)
        return sum(self.loss.value(i, t) for i, (_, t) in zip(imgs, self.targets)) / \
            len(self.targets)

    # -- reverse mode ------------------------------------------------------------------
    def loss_grad(self, theta, seed: int, seed_grad: int | None = None):
        """(L, dL/dθ) with the primal rendered at ``seed`` and the backward pass at
        ``seed_grad`` (default: the same seed — the exact derivative of the deterministic
        L(θ; seed))."""
        seed_grad = seed if seed_grad is None else seed_grad
        variables = self.set(theta, grad=True)
        total, T = 0.0, len(self.targets)
        for sensor, target in self.targets:
            with dr.suspend_grad():
                img = self.render(seed, sensor, full=True)
            value, dimg = self.loss.value_and_grad(img[..., :3], target)
            total += value / T
            grad_in = _tensor(dimg / T, img.shape[2])
            self.integrator.render_backward(self.scene, self.params, grad_in, sensor,
                                            seed=int(seed_grad), spp=self.spp)
        self.evaluations += 1
        g = np.array([float(dr.grad(v)[0]) for v in variables])
        self._release(variables)
        return total, _finite_grad(g)

    # -- one wavefront as several independent renders ----------------------------------
    def groupable(self) -> bool:
        """Whether one render at spp can stand for ``groups`` independent renders at
        spp/groups (:meth:`residual_groups`, :meth:`residual_jacobian_groups`): a
        path-replay integrator (its film filled by mi_hypertex.splat) and every target
        sensor's sampler ``independent`` (each sample its own random stream; a
        stratified or low-discrepancy sampler correlates a pixel's samples) and no film
        with the ``Special`` flag."""
        if not _replayable(self.integrator):
            return False
        for sensor, _ in self.targets:
            film = sensor.film()
            if not str(sensor.sampler()).startswith("IndependentSampler") or \
                    dr.all(mi.has_flag(film.flags(), mi.FilmFlags.Special)):
                return False
        return True

    def _need_groups(self, groups: int):
        if not self.groupable():
            raise FitError("fit: sample groups need a path-replay integrator and an "
                           "independent sampler")
        if self.spp % int(groups):
            raise FitError(f"fit: {self.spp} spp do not split into {groups} groups")

    def residual_groups(self, theta, seed: int, groups: int) -> list[np.ndarray]:
        """The residuals of ``groups`` independent renders at spp/groups (the sample
        groups of one render at spp, seed ``seed``): their mean is ``residual(θ, seed)``
        up to rounding, each is distributed as a render at spp/groups is."""
        self._need_squares()
        self._need_groups(groups)
        self.set(theta)
        with dr.suspend_grad():
            imgs = [self.render(seed, s, groups=groups) for s, _ in self.targets]
        if groups == 1:
            imgs = [[i] for i in imgs]
        self.evaluations += 1
        T = len(self.targets)
        return [np.concatenate([self.loss.residual(i[k] - t) for i, (_, t) in
                                zip(imgs, self.targets)]) / np.sqrt(T)
                for k in range(groups)]

    def residual_jacobian_groups(self, theta, seed: int, groups: int) -> list:
        """[(r, J)] of ``groups`` independent renders at spp/groups: one primal pass and
        n replays at spp (seed ``seed``), developed per sample group — as
        :meth:`residual_jacobian` at spp/groups from ``groups`` seeds, for the cost of
        one call at spp (the per-render tracing and launches paid once)."""
        self._need_squares()
        self._need_groups(groups)
        T = len(self.targets)
        self.set(theta)
        per = [([], [[] for _ in range(self.n)]) for _ in range(groups)]
        for sensor, target in self.targets:
            got = _replay_columns(self, theta, sensor, int(seed), groups)
            for k, (img, tangents) in enumerate(got if groups > 1 else [got]):
                per[k][0].append(self.loss.residual(img[..., :3] - target))
                for j, d in enumerate(tangents):
                    per[k][1][j].append(self.loss.residual(d[..., :3]))
        self.evaluations += 1
        out = []
        for rs, cols in per:
            J = np.stack([np.concatenate(c) / np.sqrt(T) for c in cols], axis=1)
            out.append((np.concatenate(rs) / np.sqrt(T), np.where(np.isfinite(J), J, 0.0)))
        return out

    # -- forward mode ------------------------------------------------------------------
    def residual(self, theta, seed: int) -> np.ndarray:
        self._need_squares()
        imgs = self.images(theta, seed)
        return np.concatenate([self.loss.residual(i - t) for i, (_, t) in
                               zip(imgs, self.targets)]) / np.sqrt(len(self.targets))

    def residual_jacobian(self, theta, seed: int):
        """(r, J): r (m,) with L = Σ r², J = ∂r/∂θ (m × n) at one seed.

        For Mitsuba's path-replay integrators (``RBIntegrator``: prb, our
        hypertexture_volpath, …) the primal pass is traced and run once per target and
        its result replayed for every column (:func:`_replay_columns`): 1 primal + n
        forward replays instead of Mitsuba's ``render_forward`` (a primal and a replay
        per column) plus a separate primal for r.  Other integrators with forward mode
        use ``render_forward`` per column."""
        self._need_squares()
        if not supports_forward(self.integrator):
            raise forward_mode_error(self.integrator)
        T = len(self.targets)
        if _replayable(self.integrator):
            self.set(theta)                  # the primal pass renders the scene at θ
            rs, cols = [], [[] for _ in range(self.n)]
            for sensor, target in self.targets:
                img, tangents = _replay_columns(self, theta, sensor, int(seed))
                rs.append(self.loss.residual(img[..., :3] - target))
                for j, d in enumerate(tangents):
                    cols[j].append(self.loss.residual(d[..., :3]))
            self.evaluations += 1
            r = np.concatenate(rs) / np.sqrt(T)
            J = np.stack([np.concatenate(c) / np.sqrt(T) for c in cols], axis=1)
            return r, np.where(np.isfinite(J), J, 0.0)
        r = self.residual(theta, seed)
        cols = []
        for j in range(self.n):
            variables = self.set(theta, grad=True)
            dr.set_grad(variables[j], 1.0)
            # push the tangent through whatever links θ to the scene (e.g. the surface's
            # vertex positions) now, from every θ so that no edge from outside is left:
            # the integrator's isolated AD scope cannot cross one
            dr.enqueue(dr.ADMode.Forward, *variables)
            dr.traverse(dr.ADMode.Forward, dr.ADFlag.ClearEdges)
            col = []
            for sensor, _ in self.targets:
                try:
                    d = self.integrator.render_forward(self.scene, self.params, sensor,
                                                       seed=int(seed), spp=self.spp)
                except RuntimeError as e:
                    if "forward" in str(e).lower():
                        raise forward_mode_error(self.integrator) from e
                    raise
                col.append(self.loss.residual(np.asarray(d, np.float64)[..., :3]))
            cols.append(np.concatenate(col) / np.sqrt(T))
            self._release(variables)
        self.set(theta)
        J = np.stack(cols, axis=1)
        return r, np.where(np.isfinite(J), J, 0.0)

    # -- a cheap probe: which unknowns the image depends on ------------------------------
    def probe(self, theta, seed: int, spp: int = 1) -> np.ndarray:
        """|Jᵀz| per unknown for a random image-space direction z (one reverse-mode pass
        per target at ``spp``): exactly 0 for an unknown the renders do not depend on
        (or cannot differentiate), nonzero otherwise with probability 1."""
        variables = self.set(theta, grad=True)
        rng = np.random.default_rng(int(seed))
        for sensor, target in self.targets:
            h, w, _ = target.shape
            channels = self._channels(sensor)
            z = rng.normal(size=(h, w, 3))
            self.integrator.render_backward(self.scene, self.params, _tensor(z, channels),
                                            sensor, seed=int(seed), spp=int(spp))
        g = np.array([float(dr.grad(v)[0]) for v in variables])
        self._release(variables)
        return np.where(np.isfinite(g), np.abs(g), np.inf)

    def _channels(self, sensor) -> int:
        return _film_channels(sensor)

    # -- helpers ---------------------------------------------------------------------
    def _release(self, variables):
        for v in variables:
            dr.disable_grad(v)
        self.set(self._theta)          # drop the graph: written values without grads

    def _need_squares(self):
        if not self.loss.least_squares:
            raise FitError(f"fit: loss '{self.loss.name}' is not a sum of squares; "
                           "least-squares optimisers (lm, gauss-newton) need 'l2' or "
                           "'multiscale' (use adam or bfgs for 'l1')")


def _replayable(integrator) -> bool:
    """Whether the integrator uses Mitsuba's path-replay ``render_forward`` unchanged
    (so that its primal pass can be shared between Jacobian columns)."""
    rb = getattr(mi.ad.integrators.common, "RBIntegrator", None)
    return rb is not None and isinstance(integrator, rb) and \
        type(integrator).render_forward is rb.render_forward and \
        "PRBVolpath" not in type(integrator).__name__


def _replay_columns(obj, theta, sensor, seed: int, groups: int = 1):
    """(primal image, [tangent image per unknown]) of one sensor at one seed: Mitsuba's
    ``RBIntegrator.render_forward`` split so that the primal pass runs once and its
    radiance is replayed with each unknown's tangent (the sampler cloned at the same
    state every time, so every column sees the primal's paths).  ``groups`` > 1: lists
    of ``groups`` such images, one per sample group of the one wavefront
    (:func:`mi_hypertex.splat.develop`)."""
    integ, scene = obj.integrator, obj.scene
    film = sensor.film()
    with dr.suspend_grad():
        sampler, spp, ray, weight, pos, L, valid, aovs, state = \
            _primal_pass(obj, sensor, seed)
        # one kernel for the image and the replay's state: evaluated apart, the second
        # eval re-ran the whole primal path loop (a second primal pass per Jacobian)
        dr.eval(L, valid, aovs, state, sampler, ray, pos, weight)
        primal = _develop(film, pos, L * weight, valid, aovs, ray, spp, groups)
    out = []
    # hypertexture_volpath: the columns' replays share their derivative-NEE estimates
    # (the same detached values in every column: plugins/_in_scatter.py, DirectCache)
    keep = getattr(integ, "keep_direct_light", None)
    cache = keep(dr.width(ray)) if callable(keep) else None
    try:
        for j in range(obj.n):
            variables = obj.set(theta, grad=True)
            dr.set_grad(variables[j], 1.0)
            dr.enqueue(dr.ADMode.Forward, *variables)
            dr.traverse(dr.ADMode.Forward, dr.ADFlag.ClearEdges)
            with dr.suspend_grad():
                δL, valid_2, δaovs, _ = integ.sample(
                    mode=dr.ADMode.Forward, scene=scene, sampler=sampler.clone(), ray=ray,
                    depth=mi.UInt32(0), δL=None, δaovs=None, state_in=state,
                    active=mi.Bool(True))
                if cache is not None:
                    cache.seal()
                film.prepare(integ.aov_names())
                out.append(_develop(film, pos, δL * weight, valid_2,
                                    [a * weight for a in δaovs], ray, spp, groups))
            obj._release(variables)
    finally:
        if cache is not None:
            integ.drop_direct_light()
    obj.set(theta)
    if groups > 1:             # per group: (primal, [tangent per unknown])
        return [(primal[k], [d[k] for d in out]) for k in range(groups)]
    return primal, out


def _primal_image(obj, sensor, seed: int, groups: int = 1):
    """``integrator.render`` of a path-replay integrator (Mitsuba's ``ADIntegrator.render``:
    the same rays, samples and estimator) with the film filled in a fixed summation order
    (:func:`mi_hypertex.splat.develop`): bitwise the same image for the same seed, where
    ``ImageBlock.put``'s atomics made the fur ball's residuals differ by ~1 ulp from run
    to run and LM's accept/stop decisions with them (issue 12)."""
    with dr.suspend_grad():
        _, spp, ray, weight, pos, L, valid, aovs, _ = _primal_pass(obj, sensor, seed)
        return _develop(sensor.film(), pos, L * weight, valid, aovs, ray, spp, groups)


def _primal_pass(obj, sensor, seed: int):
    """Mitsuba's ``ADIntegrator`` primal pass of one sensor at one seed (unevaluated):
    (sampler, spp, ray, weight, pos, L, valid, aovs, state).  The pass draws from a
    clone, so the sampler is left where a replay of the same paths starts."""
    # hypertexture_volpath: its media (majorant grids, emission tables: rebuilt where a
    # step changed the field) prepared before the pass's trace, as its render() does,
    # so the pass traces one kernel whether or not this step rebuilt a grid
    prepared = getattr(obj.integrator, "media_prepared", None)
    with contextlib.nullcontext() if prepared is None else prepared(obj.scene, sensor):
        return _ad_pass(obj.integrator, obj.scene, sensor, seed, obj.spp)


def _ad_pass(integ, scene, sensor, seed: int, spp: int):
    """:func:`_primal_pass` of any ``ADIntegrator`` at ``spp``."""
    sampler, spp = integ.prepare(sensor, seed, spp, integ.aov_names())
    ray, weight, pos = integ.sample_rays(scene, sensor, sampler)
    L, valid, aovs, state = integ.sample(
        mode=dr.ADMode.Primal, scene=scene, sampler=sampler.clone(), ray=ray,
        depth=mi.UInt32(0), δL=None, state_in=None, active=mi.Bool(True))
    return sampler, spp, ray, weight, pos, L, valid, aovs, state


#: samples per pass of :func:`render_reference` when no chunk is given (the chunk's spp:
#: the largest power of two with at most this many samples in a pass, ≥ 1)
REFERENCE_SAMPLES = 2 ** 21


def render_reference(scene, spp: int, seed: int = 0, sensor=None, integrator=None,
                     chunk: int | None = None):
    """A reproducible image of ``scene`` (a fit's target, a reference): bitwise the same
    for the same arguments in any process, where ``integrator.render``'s film adds its
    samples with float atomics (``ImageBlock.put``) in an order thread timing decides.

    The samples are those of ``integrator.render`` (its rays, its estimator: a Mitsuba
    ``ADIntegrator``'s primal pass — hypertexture_volpath's with its ``one_walk``
    tracking, as in ``render``: its ``primal_render`` —, any other sampling integrator
    through its ``sample``), splatted with the film's filter in a fixed order
    (:func:`mi_hypertex.splat.block_of`; a film with the Special flag: ValueError).

    ``spp`` is rendered in passes of ``chunk`` samples per pixel (the last one the
    rest), so memory stays that of one pass; default: the largest power of two with at
    most :data:`REFERENCE_SAMPLES` samples in a pass.  Pass i renders at seed ``seed``
    (i = 0) or ``tea(seed, i)``, and the passes' image blocks are summed into the film in
    pass order before it is developed: one pass's estimator (the filter weights summed
    with the values), reproducible.  The random numbers depend on the chunk (a sampler
    draws per sample of its pass), so a chunked image is another draw of the same
    estimator, not the same bits: the result is a function of (scene, spp, seed, sensor,
    integrator, chunk) — with the default chunk, of the film's size.

    ``sensor``: an index or a ``mi.Sensor`` (one image), or None: the list of every
    sensor's image, sensor k at seed ``seed + k``.  Returns the developed image(s) as
    float64 arrays (H×W×channels, as ``integrator.render`` returns)."""
    from .gauss_newton import tea
    integ = scene.integrator() if integrator is None else integrator
    if sensor is None:
        return [render_reference(scene, spp, seed + k, s, integ, chunk)
                for k, s in enumerate(scene.sensors())]
    if isinstance(sensor, int):
        sensor = scene.sensors()[sensor]
    spp = int(spp)
    if spp < 1:
        raise FitError(f"render_reference: spp must be ≥ 1, not {spp}")
    film = sensor.film()
    if chunk is None:
        _, (gw, gh) = splat._sample_grid(film)
        chunk = 1 << max(0, (REFERENCE_SAMPLES // (gw * gh)).bit_length() - 1)
    chunk = min(int(chunk), spp)
    if chunk < 1:
        raise FitError(f"render_reference: chunk must be ≥ 1, not {chunk}")
    ad = isinstance(integ, mi.ad.integrators.common.ADIntegrator)
    blocks = []
    # render()'s own primal estimator (hypertexture_volpath: one_walk's tracking)
    # (its media collected before the passes' trace, as render() does)
    mode = getattr(integ, "primal_render", None)
    mode = contextlib.nullcontext() if mode is None else mode(scene, sensor)
    with dr.suspend_grad(), mode:
        for i, start in enumerate(range(0, spp, chunk)):
            n = min(chunk, spp - start)
            s = int(seed) if i == 0 else tea(int(seed), i)
            if ad:
                _, n, ray, weight, pos, L, valid, aovs, _ = _ad_pass(
                    integ, scene, sensor, s, n)
            else:
                _, n, ray, weight, pos, L, valid, aovs = _sampling_pass(
                    integ, scene, sensor, s, n)
            block = splat.block_of(film, pos, L * weight, valid, aovs,
                                   ray.wavelengths, n)
            dr.eval(block.tensor())
            blocks.append(block)
            del ray, weight, pos, L, valid, aovs
    film.clear()
    for block in blocks:
        film.put_block(block)
    return np.asarray(film.develop(), np.float64)


def _sampling_pass(integ, scene, sensor, seed: int, spp: int):
    """A plain ``SamplingIntegrator``'s samples of one pass (unevaluated): Mitsuba's
    ``ADIntegrator`` sampler set-up and primary rays (the order ``render`` draws them),
    then the integrator's own ``sample``: (sampler, spp, ray, weight, pos, L, valid,
    aovs)."""
    base = mi.ad.integrators.common.ADIntegrator
    sampler, spp = base.prepare(integ, sensor, seed, spp, integ.aov_names())
    ray, weight, pos = base.sample_rays(integ, scene, sensor, sampler)
    L, valid, aovs = integ.sample(scene, sampler, ray, sensor.get_medium(),
                                   mi.Bool(True))
    return sampler, spp, ray, weight, pos, L, valid, list(aovs)


def _develop(film, pos, value, valid, aovs, ray, spp, groups: int = 1):
    """The developed image (``groups`` > 1: the list of the sample groups' images),
    summed in a fixed order (mi_hypertex.splat): ImageBlock.put's atomics are not."""
    img = splat.develop(film, pos, value, valid, aovs, ray.wavelengths, spp, groups)
    if groups > 1:
        return [np.asarray(i, np.float64) for i in img]
    return np.asarray(img, np.float64)


def _film_channels(sensor) -> int:
    """Channels of the sensor's developed image (RGB, + alpha, + weights …)."""
    film = sensor.film()
    try:
        return int(film.base_channels_count())
    except Exception:
        return 3


def _host(value) -> list[float]:
    return [float(x) for x in np.asarray(dr.detach(value).numpy(), np.float64).ravel()]


def _tensor(img3: np.ndarray, channels: int):
    """An H×W×channels mi.TensorXf holding ``img3`` in its first 3 channels."""
    h, w, _ = img3.shape
    full = np.zeros((h, w, channels), np.float32)
    full[..., :3] = img3
    return mi.TensorXf(full)


def _finite_grad(g: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(g)):
        raise FitError(f"fit: the renderer returned a non-finite gradient {g.tolist()}")
    return g


def forward_mode_error(integrator) -> ForwardModeError:
    name = integrator_name(integrator)
    return ForwardModeError(
        f"fit: integrator '{name}' has no forward-mode derivatives, which Levenberg–"
        "Marquardt and Gauss–Newton need for their Jacobian columns (prbvolpath raises in "
        "forward mode; C++ integrators only have naive AD, minutes per tiny image). Use "
        f"optimizer 'bfgs' (reverse mode only) or 'adam', or an integrator with "
        f"render_forward: '{FORWARD_INTEGRATOR}' for media (when installed), 'prb' / "
        "'prb_projective' for surfaces.")


class MultiObjective:
    """Several scenes' objectives fitted together: the same unknowns (resolved by name in
    each scene), residuals stacked (each scene weighted 1/#scenes in the loss), losses
    and gradients averaged.  The same interface as :class:`Objective`."""

    def __init__(self, parts: list[Objective]):
        first = parts[0]
        for p in parts[1:]:
            if len(p.unknowns) != len(first.unknowns):
                raise FitError("fit: the scenes resolve to different numbers of unknowns")
            for a, b in zip(first.unknowns, p.unknowns):
                if abs(a.start - b.start) > 1e-6 * max(1.0, abs(a.start)):
                    raise FitError(f"fit: '{a.name}' starts at {a.start:g} in the first "
                                   f"scene but {b.start:g} in another; a fitted parameter "
                                   "is shared, so its start values must agree")
        self.parts = parts
        self.unknowns = first.unknowns
        self.integrator = first.integrator

    n = property(lambda self: self.parts[0].n)
    start = property(lambda self: self.parts[0].start)
    evaluations = property(lambda self: sum(p.evaluations for p in self.parts))

    @property
    def spp(self):
        return self.parts[0].spp

    @spp.setter
    def spp(self, value):
        for p in self.parts:
            p.spp = int(value)

    @property
    def loss(self):
        return self.parts[0].loss

    @loss.setter
    def loss(self, value):
        for p in self.parts:
            p.loss = value

    def _w(self):
        return 1.0 / len(self.parts)

    def value(self, theta, seed):
        return sum(p.value(theta, seed) for p in self.parts) * self._w()

    def loss_grad(self, theta, seed, seed_grad=None):
        out = [p.loss_grad(theta, seed, seed_grad) for p in self.parts]
        return sum(o[0] for o in out) * self._w(), sum(o[1] for o in out) * self._w()

    def residual(self, theta, seed):
        s = np.sqrt(self._w())
        return np.concatenate([p.residual(theta, seed) * s for p in self.parts])

    def residual_jacobian(self, theta, seed):
        s = np.sqrt(self._w())
        out = [p.residual_jacobian(theta, seed) for p in self.parts]
        return (np.concatenate([o[0] * s for o in out]),
                np.concatenate([o[1] * s for o in out], axis=0))

    def groupable(self):
        return all(p.groupable() for p in self.parts)

    def residual_groups(self, theta, seed, groups):
        s = np.sqrt(self._w())
        out = [p.residual_groups(theta, seed, groups) for p in self.parts]
        return [np.concatenate([o[k] * s for o in out]) for k in range(groups)]

    def residual_jacobian_groups(self, theta, seed, groups):
        s = np.sqrt(self._w())
        out = [p.residual_jacobian_groups(theta, seed, groups) for p in self.parts]
        return [(np.concatenate([o[k][0] * s for o in out]),
                 np.concatenate([o[k][1] * s for o in out], axis=0))
                for k in range(groups)]

    def probe(self, theta, seed, spp=1):
        return sum(p.probe(theta, seed, spp) for p in self.parts)


# -- the precision a target's and a fit's render noise allow ------------------------------
def floor_covariance(rs, Js, spp: int, total_spp: float) -> np.ndarray:
    """The covariance (in θ) that a render's noise at ``total_spp`` leaves the
    least-squares optimum θ* = argmin |E[r](θ)|², linearised (r ≈ J(θ − θ*) + ε):
    A⁻¹ Jᵀ Cov(ε) J A⁻¹ with A = JᵀJ, from K independent renders at θ* at ``spp`` each —
    ``Js`` (K×m×n) their Jacobians, ``rs`` (K'×m) residuals from renders independent of
    the Jacobians' (the per-pixel variance of one spp, v = spp·Var_k(r), per pixel
    independent: ε's covariance v/total_spp).

    Estimated without the bias of the Jacobians' own noise: with J̄ their mean and
    S = Σ_k (J_k − J̄)ᵀ(J_k − J̄)/(K − 1), J̄ᵀJ̄ − S/K is unbiased for JᵀJ, and
    J̄ᵀdiag(v)J̄ − Σ_k (J_k − J̄)ᵀdiag(v)(J_k − J̄)/(K(K − 1)) for Jᵀdiag(v)J (v from
    other renders than J̄).  The plain J̄ sandwich overstates the curvature by S/K and
    understates the covariance where the Jacobians are noisy (the fur ball's density:
    R₁ ≈ 120, ``benchmarks/bench_fit.py --floor fur``); a first estimate that corrected
    only A's diagonal put its 512-spp target floor at 1.5 % instead of 0.64 %: the
    columns' noise is correlated, and the valley's curvature is in the off-diagonal.

    Only the residual's noise is counted: in a fit the Jacobians' own noise adds about
    R₁/S_J of it to the gradient's variance (S_J the Jacobians' spp), and the
    curvature's noise more — a fit's reported SE is larger than this floor.

    For a target at T spp: ``total_spp`` = T; for the render part of a fit's last pair
    of sides at S spp each (g ≈ J̄ᵀ(ε_a + ε_b)/2): 2·S.  NaN where the estimate of
    JᵀJ is not positive definite (the renders' noise hides the curvature: more renders
    or spp), and for a variance estimated ≤ 0."""
    rs = np.asarray(rs, np.float64)
    Js = np.asarray(Js, np.float64)
    K = Js.shape[0]
    if K < 2 or rs.shape[0] < 2:
        raise FitError("floor_covariance: needs at least 2 Jacobians and 2 residuals")
    Jm = Js.mean(axis=0)
    D = Js - Jm
    v = float(spp) * rs.var(axis=0, ddof=1)
    S = np.einsum("kmi,kmj->ij", D, D) / (K - 1)
    A = Jm.T @ Jm - S / K
    B = (Jm.T * v) @ Jm - np.einsum("kmi,m,kmj->ij", D, v, D) / (K * (K - 1))
    A = 0.5 * (A + A.T)
    if not np.all(np.linalg.eigvalsh(A) > 0.0):
        # the renders' noise hides the curvature (too few, or too noisy): no estimate
        return np.full(A.shape, np.nan)
    Ai = np.linalg.inv(A)
    C = Ai @ (0.5 * (B + B.T)) @ Ai / float(total_spp)
    C = 0.5 * (C + C.T)
    d = np.diag(C).copy()
    C[np.diag_indices_from(C)] = np.where(d > 0.0, d, np.nan)
    return C


def precision_floor(objective, theta, renders: int = 16, spp: int | None = None,
                    target_spp: int = 512, fit_spp=(), seed: int = 1) -> dict:
    """How precisely the targets and a fit can determine the unknowns at ``theta`` (the
    truth, for a benchmark): ``renders`` independent Jacobians and as many independent
    residuals at ``theta`` at ``spp`` (default: the objective's) give
    :func:`floor_covariance`'s relative standard errors (SE/|θ|, per unknown) for a
    target rendered at ``target_spp`` — a floor no fit against that target goes under —
    and for the render part of a fit whose last pair of sides is at each S of
    ``fit_spp`` (``'fit'``: {S: relative SEs}); ``'R1'``: per column ΣVar(J)/ΣJ̄² at one
    spp.  Only the render noise is counted: a target from another renderer, or with
    noise of its own (a photograph), has its own."""
    from .gauss_newton import jacobian_noise_ratio, tea
    if spp is not None:
        objective.spp = int(spp)
    s = int(objective.spp)
    theta = np.asarray(theta, np.float64)
    Js = np.array([objective.residual_jacobian(theta, tea(seed, 9100 + k))[1]
                   for k in range(int(renders))])
    rs = np.array([objective.residual(theta, tea(seed, 9300 + k))
                   for k in range(int(renders))])
    scale = np.where(np.abs(theta) > 0, np.abs(theta), 1.0)

    def rel(total):
        C = floor_covariance(rs, Js, s, total)
        return (np.sqrt(np.diag(C)) / scale).tolist()
    R1 = jacobian_noise_ratio(Js, s)
    return {"target": rel(target_spp), "target_spp": int(target_spp),
            "fit": {int(S): rel(2 * int(S)) for S in fit_spp}, "R1": R1.tolist(),
            "spp": s, "renders": int(renders)}
