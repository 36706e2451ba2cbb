"""Image files: float32 OpenEXR, 8-bit sRGB PNG, and Mitsuba renders as H×W×3 arrays.

The one home of image output for the library (:mod:`mi_hypertex.anim`), the command line
and the fits.
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["write_exr", "write_png", "to_srgb8", "as_rgb"]


def write_exr(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write an H×W×3 image as a float32 OpenEXR file with channels R, G, B."""
    import OpenEXR
    rgb = np.ascontiguousarray(rgb[..., :3], dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"RGB": rgb}).write(str(path))


def to_srgb8(rgb: np.ndarray) -> np.ndarray:
    """Clamp linear RGB to [0, 1] (NaN → 0) and encode with the sRGB transfer curve."""
    x = np.clip(np.nan_to_num(np.asarray(rgb, dtype=np.float64)[..., :3],
                              nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(x * 255.0).astype(np.uint8)


def write_png(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write linear RGB as an 8-bit sRGB PNG (:func:`to_srgb8`)."""
    import imageio.v3 as iio
    iio.imwrite(str(path), to_srgb8(rgb))


def as_rgb(img) -> np.ndarray:
    """A render (``mi.TensorXf``, array; 1 or ≥ 3 channels) as an H×W×3 float32 array."""
    a = np.asarray(img, dtype=np.float32)
    if a.ndim == 2:
        a = a[..., None]
    if a.shape[-1] == 1:
        a = np.repeat(a, 3, axis=-1)
    return a[..., :3]
