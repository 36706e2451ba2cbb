"""Blending several perturbed objects into one (paper §2.3).

    W(P) = Σ mᵢ·Wᵢ(P) / Σ mᵢ,     mᵢ = (σᵢ·GᵢRᵢ / GᵢP)^(1/pw)

Each object i has its own boundary, skeleton, projection and perturbation (a
:class:`~.pseudo_implicit.Field`).  We weigh by the *perturbed* radius σᵢGᵢRᵢ (the paper
writes GᵢRᵢ, i.e. σ = 1), so that mᵢ is a monotone function of Wᵢ alone:
σᵢGᵢRᵢ/GᵢP = 1/(1 − Wᵢ).  Consequences:

- pw → 0 puts all the weight on the object with the largest Wᵢ: W → maxᵢ Wᵢ, the
  unblended union (CSG max);
- the weighted mean of W with weights ∝ rᵢ^β, rᵢ = 1/(1 − Wᵢ), grows with β = 1/pw
  (dE_β[W]/dβ = Cov_β(W, log r) ≥ 0, both increasing in r), so W decreases pointwise as
  pw grows: objects shrink, as the paper observes;
- W is a convex combination of the Wᵢ, so W > 0 needs some Wᵢ > 0 and the bounds are
  the union of the members' bounds.

Computed in log space, mᵢ = exp((log σᵢGᵢRᵢ − log GᵢP)/pw − max_j(…)), so nothing
overflows for small pw; GᵢP = 0 (on a skeleton) is clamped to a tiny length, so that
object's weight → 1, with no NaN/Inf.  A member whose ray missed its H (GR = inf) gets
weight 0; where every member missed, W = W_MISS.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..validation import validate
from .base import FieldBase
from .pseudo_implicit import W_MISS

#: GP below this length counts as "on the skeleton" in the weights.
GP_MIN = 1e-12


@dataclass
class BlendSample:
    w: object           # mi.Float, the blended field
    members: list       # the members' FieldSamples
    weights: list       # mi.Float per member, normalised (Σ = 1 where some member hit)


class BlendField(FieldBase):
    """W of several objects blended with exponent ``pw`` (§2.3); the interface of
    :class:`~.pseudo_implicit.Field` that the consumers use: :meth:`eval`, :meth:`w`,
    :meth:`grad`, :meth:`bbox`, :attr:`params` (``pw``, an opaque JIT variable) and
    :attr:`members` (the member fields, whose own params stay theirs)."""

    def __init__(self, fields, pw=0.5, owner="hypertexture_blend"):
        fields = list(fields)
        if len(fields) < 2:
            raise ValueError(f"{owner}: blending needs at least 2 objects, got {len(fields)}")
        validate("hypertexture_blend", "pw", pw, owner)
        self.owner = owner
        self.members = fields
        self.perturbation = None          # the members hold theirs
        self.params = {"pw": dr.opaque(mi.Float, pw)}

    def eval(self, p, active=True, spatial_grad=False, need="value") -> BlendSample:
        # (``need`` is accepted for the medium's sake and ignored: the blend weighs the
        # members' values, so each is evaluated exactly)
        samples = [f.eval(p, active, spatial_grad) for f in self.members]
        inv_pw = 1.0 / self.params["pw"]
        exps, hits = [], []
        for s in samples:
            hit = dr.isfinite(s.gr)
            radius = dr.maximum(s.sigma * dr.select(hit, s.gr, 1.0), GP_MIN)
            exps.append((dr.log(radius) - dr.log(dr.maximum(s.gp, GP_MIN))) * inv_pw)
            hits.append(hit)
        e_max = mi.Float(-dr.inf)
        for e, hit in zip(exps, hits):
            e_max = dr.select(hit, dr.maximum(e_max, e), e_max)
        any_hit = dr.isfinite(e_max)
        # W does not depend on the shift: detach it (smaller AD graph, same derivative)
        shift = dr.detach(dr.select(any_hit, e_max, 0.0))
        ms = [dr.select(hit, dr.exp(dr.select(hit, e, shift) - shift), 0.0)
              for e, hit in zip(exps, hits)]
        # sums built anew (``total = ms[0]; total += m`` would add in place into ms[0])
        total = ms[0] + 0.0
        num = ms[0] * dr.select(hits[0], samples[0].w, 0.0)
        for m, hit, s in zip(ms[1:], hits[1:], samples[1:]):
            total = total + m
            num = num + m * dr.select(hit, s.w, 0.0)
        ok = any_hit & (total > 0)
        inv_total = 1.0 / dr.select(ok, total, 1.0)
        w = dr.select(ok, num * inv_total, W_MISS)
        weights = [m * inv_total for m in ms]
        if not dr.flag(dr.JitFlag.SymbolicScope):
            dr.eval(w)
        return BlendSample(w, samples, weights)

    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        """Union of the members' bounds: W is a convex combination of the Wᵢ, so W > 0
        only where some Wᵢ > 0."""
        boxes = [f.bbox() for f in self.members]
        return (np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0))

    def support_sphere(self):
        """A ball around the members' balls (W > 0 only where some Wᵢ > 0), or None
        where a member has none."""
        balls = [f.support_sphere() for f in self.members]
        if any(b is None for b in balls):
            return None
        lo = np.min([c - r for c, r in balls], axis=0)
        hi = np.max([c + r for c, r in balls], axis=0)
        centre = 0.5 * (lo + hi)
        return centre, max(float(np.linalg.norm(c - centre)) + r for c, r in balls) \
            * (1.0 + 1e-6)
