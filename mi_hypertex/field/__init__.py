"""The field W (paper §2–§4): :class:`~.base.FieldBase` (the interface every field
implements), the pseudo-implicit field, blending, moving, profiles, emission ramps,
bounds and majorant grids; :func:`build` assembles one object's field."""

from .factory import build as build
