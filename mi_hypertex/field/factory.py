"""``field.build``: W of one object assembled in the order of the paper — the
pseudo-implicit field of H, S, the projection and Φ (§2), its deformation Ω⁻¹ (§3), then
the similarity that moves it as a whole (§4.1)."""

from __future__ import annotations

from .base import FieldBase
from .pseudo_implicit import Field
from .transform import TransformedField

__all__ = ["build"]


def build(boundary, skeleton, *, projection: str = "closest", smoothing=0.1,
          perturbation=None, alpha=0.5, phi_at: str = "point", span=None, attach=None,
          to_world=None, owner: str = "hypertexture") -> FieldBase:
    """The field of one object.

    ``boundary`` (a :class:`~mi_hypertex.geometry.boundary.Boundary`) and ``skeleton``
    (None for projection ``skin``), ``projection``, ``smoothing``, ``perturbation`` (a
    callable point → Φ, or None), ``alpha``, ``phi_at`` and ``span`` make the
    :class:`~.pseudo_implicit.Field`; ``attach(field)`` then binds a deformation to it
    (it sets ``field.deformation``; the deformation layer lies above this one, so the
    caller brings it); a 4×4 ``to_world`` last wraps it in a
    :class:`~.transform.TransformedField`.  Errors name ``owner``."""
    field = Field(boundary, skeleton, projection, smoothing, perturbation, alpha, phi_at,
                  owner, span)
    if attach is not None:
        attach(field)
    if to_world is not None:
        field = TransformedField(field, to_world, owner)
    return field
