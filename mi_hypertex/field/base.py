"""The declared interface of a field W (paper §2): what every field — the pseudo-implicit
:class:`~.pseudo_implicit.Field` (with or without a deformation Ω⁻¹ or a texel skin),
a :class:`~.blend.BlendField` and a :class:`~.transform.TransformedField` — offers its
consumers (the media, the surface mesher, the ray-marcher, the bounds and the bakers).

A field implements :meth:`FieldBase.eval` and :meth:`FieldBase.bbox`; :meth:`w` and
:meth:`grad` follow from ``eval``.  Its optional parts are attributes that are ``None``
where the field has none, so consumers read them instead of probing with ``getattr``:

``deformation``  the bound Ω⁻¹ model (§3), or None;
``skin``         the texel skin of projection ``skin`` (§2.2), or None;
``members``      the blended fields of a blend (§2.3), or None;
``to_local``     the inverse of a moving similarity (§4.1), or None.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..numerics import finite_or

__all__ = ["FieldBase", "spatial_gradient"]


class FieldBase:
    """Base class of the fields; see the module docstring."""

    deformation = None      # Ω⁻¹ (a bound ParticleDeformation), or None
    skin = None             # the texel skin (geometry.skin.Skin), or None
    members = None          # the blended fields, or None
    to_local = None         # world → local similarity of a moved field, or None

    def eval(self, p, active=True, spatial_grad=False, need="value"):
        """A sample at points ``p`` whose ``.w`` is W (mi.Float), traced code.  ``need``
        (``value``, ``positive``, ``sign``): how much of W the caller reads, so that a
        field may skip work where it cannot change that (see :meth:`.Field.eval`); a
        field may always return the exact value."""
        raise NotImplementedError

    def bbox(self):
        """(lo, hi) numpy arrays: a proved box of {W > 0}."""
        raise NotImplementedError

    def support_sphere(self):
        """(centre, radius) (numpy, float): a proved ball holding {W > 0}, or None where
        the field has none (then only :meth:`bbox` bounds it)."""
        return None

    def w(self, p, active=True):
        """Just W (mi.Float)."""
        return self.eval(p, active).w

    def grad(self, p):
        """(W, ∇W) at points ``p``: the spatial gradient by reverse-mode AD through the
        field (closest points, the tangent-plane GR, the noise's own derivative), one
        pass for all lanes since they are independent.  Finite everywhere: where the
        derivative does not exist (on the skeleton, on a crease of H) a one-sided value
        or zero is returned.  Top level only (it evaluates), not inside a symbolic loop.
        """
        return spatial_gradient(self, p)


def spatial_gradient(field, p):
    """(W, ∇W) of any field with ``eval(p, spatial_grad=True)`` (a :class:`Field`, a
    blend): reverse-mode AD in P, one pass for all lanes since they are independent;
    non-finite derivatives become 0.  Evaluates, so top level only."""
    p = mi.Point3f(dr.detach(p))
    dr.enable_grad(p)
    w = field.eval(p, spatial_grad=True).w
    dr.backward_from(w)
    g = finite_or(mi.Vector3f(dr.grad(p)))
    w = dr.detach(w)
    dr.eval(w, g)
    return w, g
