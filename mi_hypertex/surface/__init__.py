"""The W = 0 isosurface of a hypertexture field as a triangle mesh (see :mod:`.extract`)."""

from .extract import extract_surface

__all__ = ["extract_surface"]
