"""Optional dependencies: each lives in one extra of the package (pyproject.toml), is
imported only by the feature that needs it, and a missing one names that extra.

    skimage = require("skimage.measure", "surface", "the hard surface (marching cubes)")
"""

from __future__ import annotations

import importlib
import sys

__all__ = ["MissingExtraError", "require", "EXTRAS", "toml_loader"]

#: Top-level module -> (extra that installs it, PyPI name).
EXTRAS = {
    "skimage": ("surface", "scikit-image"),
    "matplotlib": ("preview", "matplotlib"),
    "mpl_toolkits": ("preview", "matplotlib"),
    "jax": ("fit", "jax"),
    "optimistix": ("fit", "optimistix"),
    "ray": ("anim", "ray"),
    "imageio_ffmpeg": ("anim", "imageio-ffmpeg"),
    "xuvdb": ("vdb", "xuvdb"),
    "tomli": ("", "tomli"),
}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message says which extra has it."""


def require(module: str, extra: str | None = None, feature: str | None = None):
    """Import ``module`` or raise :class:`MissingExtraError` naming the extra (looked up
    in :data:`EXTRAS` from the top-level name when not given) and the ``feature``."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        top = module.split(".")[0]
        known_extra, dist = EXTRAS.get(top, (None, top))
        extra = known_extra if extra is None else extra
        what = f"{feature} needs" if feature else "mi-hypertex needs"
        how = (f"pip install 'mi-hypertex[{extra}]' (or: pip install {dist})" if extra
               else f"pip install {dist}")
        raise MissingExtraError(f"{what} the optional package '{dist}', which is not "
                                f"installed: {how}", name=top) from e


def toml_loader():
    """The standard library's ``tomllib`` (Python ≥ 3.11), else ``tomli`` (a dependency
    of the package on 3.10)."""
    if sys.version_info >= (3, 11):
        import tomllib
        return tomllib
    return require("tomli", feature="reading .toml files on Python 3.10")
