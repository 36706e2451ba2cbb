"""The in-scattering derivative of ``hypertexture_volpath``'s path replay (issue 12).
Methods of the integrator (they use its ``_emitter_sample``, ``_visibility`` and
``_propagate``), traced only in derivative replays (``render_forward`` /
``render_backward``, the fit's Jacobian columns) when ``derivative_nee`` is true.

The problem.  Per unit length a free flight gains T̄·(σs·Ls + σn·L) (null scattering, μ̄
detached); the derivative holds ∂σs·Ls.  Path replay estimates it at a *real* collision
(probability σt/σ̄) by the score ∂σs/σs times the path's remaining radiance.  At the
thin edge of a profile σs → 0 while ∂σs = albedo·∂σt stays finite (the edge moves with
α and the noise), so the second moment ∝ ∫ (∂σt)²/σt diverges logarithmically: the heavy
tail of the α and amplitude columns (one pixel held 12–20 % of the summed variance).

The estimator.  Split Ls = D + R, D the direct light of the scene's emitters, R the rest.

- At every tentative collision x of a field medium (real or null; where a real
  collision would continue the path, depth + 1 < max_depth) the replay adds
  β·w·∂σs(x)·D̂(x): D̂ an emitter-sampled next-event estimate (phase × Le/pdf ×
  ratio-tracked transmittance, no MIS) drawn from a generator of its own
  (:class:`ScoreRng`, seeded by hashing the sampler's next values without advancing
  it), so the primal path and its common random numbers are unchanged.  Tentative
  collisions have density σ̄·T̄ and weight w = 1/σ̄: this term's variance is bounded by
  (∂σs/σ̄)²·D², no 1/σt.
- At a real collision the score is taken back off the direct light the path collects
  from that vertex: its next-event contribution (MIS weighted) and the MIS-weighted
  emitter its phase-sampled ray hits next.  Their expectation is D (the MIS weights of
  the two strategies sum to one), so the score is left on R only.

Unbiased: each added or removed term has the expectation of the part of ∂σs·Ls it
stands for (tests/test_fit_estimators.py: against prbvolpath and the estimator without
it).  In the spirit of Nimier-David & Jakob 2022 (differential ratio tracking: derivative
terms estimated at points drawn ∝ T rather than ∝ σt·T), restricted to the direct light
so that no second path is traced.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi


class ScoreRng:
    """A random generator with the sampler's ``next_1d``/``next_2d`` interface for the
    derivative-only estimates (a PyTree: loop state of the integrator's loops)."""

    DRJIT_STRUCT = {"pcg": mi.PCG32}

    def __init__(self, pcg=None):
        self.pcg = pcg if pcg is not None else mi.PCG32()

    def next_1d(self, active=True):
        return self.pcg.next_float32(mi.Bool(active))

    def next_2d(self, active=True):
        active = mi.Bool(active)
        return mi.Point2f(self.pcg.next_float32(active), self.pcg.next_float32(active))


class DirectCache:
    """The derivative-NEE estimates D̂ of one primal pass's tentative collisions, kept
    between the replays of its Jacobian columns.  D̂ is detached and drawn from the
    ScoreRng, whose numbers do not depend on the column: every column's replay of one
    primal traces the same collisions with the same D̂, so the first column whose σs
    depends on its parameter computes them (and writes them, with the ScoreRng's state
    after each, here), the later ones read them (``slots`` per lane; a lane's later
    collisions are computed again from the stored state: the same numbers).  Filled by
    the kernel of the column that wrote it; ``seal`` after each replay's trace."""

    #: the most D̂ kept per lane, and the most words (4 bytes) the cache may take
    SLOTS = 32
    WORDS = 1 << 25

    def __init__(self, width: int):
        self.channels = dr.size_v(mi.Spectrum)
        self.slots = max(1, min(self.SLOTS, self.WORDS // max(1, width *
                                                              (self.channels + 2))))
        n = width * self.slots
        self.values = dr.zeros(mi.Float, n * self.channels)
        self.state = dr.zeros(mi.UInt64, n)
        dr.eval(self.values, self.state)
        self.k = dr.opaque(mi.UInt32, self.slots)   # opaque: one kernel for every spp
        self.written = False      # a replay traced so far writes it
        self.filled = False       # later replays read it

    def seal(self):
        self.filled = self.filled or self.written


class InScatter:
    """The methods of :class:`HypertextureVolpath` for ``derivative_nee``, bound into its
    class body (a nanobind-derived class cannot take a second base)."""

    def _score_rng(self, sampler, width):
        """A :class:`ScoreRng` per lane (built in derivative replays only), seeded from
        the sampler's next two values read from a clone (the sampler does not advance;
        every replay of one render, forward or adjoint, draws the same numbers)."""
        u = sampler.clone().next_2d(True)
        hi = mi.UInt64(dr.reinterpret_array(mi.UInt32, u.x))
        lo = mi.UInt64(dr.reinterpret_array(mi.UInt32, u.y))
        seq = mi.UInt64(mi.sample_tea_32(mi.UInt32(hi), mi.UInt32(lo))[0])
        return ScoreRng(mi.PCG32(width, (hi << 32) | lo, seq))

    def _field_lanes(self, medium, active):
        """Lanes of ``active`` whose MediumPtr is one of the scene's field media."""
        lanes = mi.Bool(False)
        for m in self._field:
            lanes |= medium == mi.MediumPtr(m)
        return mi.Bool(active) & lanes

    def keep_direct_light(self, width: int):
        """Share the derivative-NEE estimates between the replays of one primal pass
        of ``width`` lanes (mi_hypertex.fit.objective's Jacobian columns) until
        :meth:`drop_direct_light`: the :class:`DirectCache`, or None where
        ``derivative_nee`` is off."""
        self._direct_cache = DirectCache(width) if self.derivative_nee else None
        return self._direct_cache

    def drop_direct_light(self):
        self._direct_cache = None

    def _in_scatter_direct(self, mode, scene, rng, mei, si, medium, channel, β, w,
                           collided, depth, δL, lane, slot):
        """At every tentative collision of a field medium: β·w·∂σs·D̂ with D̂ the
        emitter-sampled direct light at the collision (derivative only: no radiance);
        D̂ from the :class:`DirectCache` where one is kept and filled.  Returns (δL,
        the lane's next cache slot)."""
        if not dr.grad_enabled(mei.sigma_s):    # σs does not depend on the parameters
            return δL, slot
        lanes = self._field_lanes(medium, collided) & (depth + 1 < self.max_depth) \
            & dr.any(dr.detach(mei.sigma_s) > 0.0)
        cache = self._direct_cache
        with dr.suspend_grad():
            if cache is None:
                direct = self._direct_light(scene, rng, mei, si, medium, channel, β, w,
                                            lanes)
            else:
                kept = lanes & (slot < cache.k)
                at = lane * cache.k + slot
                C = cache.channels
                if cache.filled:
                    direct = mi.Spectrum(0.0)
                    for c in range(C):
                        direct[c] = dr.gather(mi.Float, cache.values, at * C + c, kept)
                    rng.pcg.state[kept] = dr.gather(mi.UInt64, cache.state, at, kept)
                    more = lanes & ~kept
                    direct[more] = self._direct_light(scene, rng, mei, si, medium,
                                                      channel, β, w, more)
                else:
                    direct = self._direct_light(scene, rng, mei, si, medium, channel, β,
                                                w, lanes)
                    for c in range(C):
                        dr.scatter(cache.values, direct[c], at * C + c, kept)
                    dr.scatter(cache.state, rng.pcg.state, at, kept)
                    cache.written = True
                slot = dr.select(lanes, slot + 1, slot)
        x = (mei.sigma_s - dr.detach(mei.sigma_s)) * direct
        return _propagate_keeping_edges(mode, δL, dr.select(lanes, x, 0.0)), slot

    def _direct_light(self, scene, rng, mei, si, medium, channel, β, w, lanes):
        """β·w·D̂ (detached) on ``lanes``: D̂ the emitter-sampled direct light at the
        collision, its transmittance ratio-tracked, drawn from ``rng``."""
        em_val, ds = self._emitter_sample(scene, rng, mei, si, lanes, mi.Bool(False),
                                          lanes)
        plain, self._plain = self._plain, True     # any transmittance estimate: the
        self._roulette = 0.0                       # one-walk ratio tracking (without
        try:                                       # its roulette: volpath.py, _roulette)
            tr, _ = self._visibility(dr.ADMode.Primal, scene, rng, mei, si, ds,
                                     mi.Bool(False), medium, channel, lanes)
        finally:
            self._plain = plain
            self._roulette = None
        phase = mei.medium.phase_function()
        phase_val, _ = phase.eval_pdf(mi.PhaseFunctionContext(), dr.detach(mei), ds.d,
                                      lanes)
        return dr.detach(β * w) * phase_val * em_val * tr

    def _drop_direct(self, mode, δL, score, contrib, lanes):
        """Take the score off a direct-light contribution ``contrib`` of the vertex
        (forward mode: ``score`` is the score's value, :meth:`_collision_score`)."""
        if mode == dr.ADMode.Forward:
            return δL - dr.select(lanes, score * dr.detach(contrib), 0.0)
        x = -score * dr.detach(contrib)
        if not dr.grad_enabled(x):
            return δL
        return self._propagate(mode, δL, dr.select(lanes, x, 0.0))

    def _collision_score(self, mei, lanes):
        """Forward mode: the tangent of ∂σs/σs at a real collision (a value, kept as the
        vertex's score for :meth:`_drop_direct`), read from the collision's own σs
        without consuming its graph (the real weight propagates it next)."""
        if not dr.grad_enabled(mei.sigma_s):
            return mi.Spectrum(0.0)
        s = dr.detach(mei.sigma_s)
        d = dr.forward_to(mei.sigma_s - s, flags=dr.ADFlag.ClearInterior)
        ok = mi.Bool(lanes) & (s > 0.0)
        return dr.select(ok, d / dr.select(ok, s, 1.0), 0.0)

    def _vertex_score(self, prev_medium, prev_event, lanes):
        """∂σs/σs at the last real vertex (``prev_event``, a collision in the field
        medium ``prev_medium``; 0 on other lanes), σs evaluated there again: the real
        collision's own replay has consumed the AD graph of its σs (``forward_to``
        clears the edges it traverses)."""
        score = mi.Spectrum(0.0)
        for m in self._field:
            at = mi.Bool(lanes) & (prev_medium == mi.MediumPtr(m))
            mei = dr.zeros(mi.MediumInteraction3f)
            mei.p = prev_event.p
            mei.t = prev_event.t
            mei.time = prev_event.time
            mei.wavelengths = prev_event.wavelengths
            mei.medium = dr.select(at, mi.MediumPtr(m), dr.zeros(mi.MediumPtr))
            sigma_s, _, _ = m.get_scattering_coefficients(mei, at)
            s = dr.detach(sigma_s)
            ok = at & (s > 0.0)
            score[at] = dr.select(ok, sigma_s / dr.select(ok, s, 1.0) - 1.0, 0.0)
        return score


def _propagate_keeping_edges(mode, δ, x):
    """The integrator's ``_propagate`` without deleting the traversed edges: ``x``
    shares σs's graph with the real or null weight that the same collision propagates
    next (the default flags would leave that weight without a derivative); the
    gradients of interior vertices are cleared, so nothing is counted twice."""
    if mode == dr.ADMode.Backward:
        dr.backward_from(δ * x, flags=dr.ADFlag.ClearInterior)
        return δ
    return δ + dr.forward_to(x, flags=dr.ADFlag.ClearInterior)
