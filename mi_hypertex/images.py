"""Image files through Mitsuba's own ``mi.Bitmap``: every channel of a film, EXR, PNG and
JPEG, read and written the same way.

The one home of image files for the library (:mod:`mi_hypertex.anim`), the command line
and the fits:

* :func:`film_image` — the developed film of the last render as an :class:`Image`: all
  its channels, named as Mitsuba names them (``R G B``, ``A`` with an ``rgba`` film, the
  AOVs of the ``aov`` integrator such as ``dd.y.T``, ``nn.X``…).
* :func:`write_image` — by suffix: ``.exr`` float32 with every channel; ``.png`` /
  ``.jpg`` 8-bit sRGB of the RGB channels (clamped to [0, 1], :func:`to_srgb8`).
  :func:`write_render` writes an EXR and its PNG together.  Writes are atomic
  (:mod:`mi_hypertex.atomic`): a file is the whole new image or the old one.
* :func:`read_image` — any of those formats as linear float32 with its channel names
  (8/16-bit sRGB decoded by Mitsuba); :func:`read_rgb` keeps three colour channels.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np

from .atomic import atomic_output, atomic_outputs

__all__ = ["Image", "film_image", "write_image", "write_render", "read_image", "read_rgb",
           "write_exr", "write_png", "to_srgb8", "as_rgb", "IMAGE_SUFFIXES"]

#: Suffixes :func:`write_image` and :func:`read_image` understand.
IMAGE_SUFFIXES = (".exr", ".png", ".jpg", ".jpeg")


class Image:
    """Pixels (H×W×C float32) and their channel names (C of them)."""

    def __init__(self, pixels, channels=None):
        a = np.asarray(pixels, np.float32)
        if a.ndim == 2:
            a = a[..., None]
        if a.ndim != 3:
            raise ValueError(f"an image must be H×W×C, got shape {a.shape}")
        # C order and writeable (copied only when not): mi.Bitmap refuses read-only
        # arrays, e.g. the frames Ray hands back from its object store
        self.pixels = np.require(a, requirements=["C", "W"])
        if channels is None:
            channels = {1: ["Y"], 3: list("RGB"), 4: list("RGBA")}.get(
                a.shape[-1], [f"C{i}" for i in range(a.shape[-1])])
        if len(channels) != a.shape[-1]:
            raise ValueError(f"{a.shape[-1]} channels but {len(channels)} names")
        self.channels = list(channels)

    def channel(self, name: str) -> np.ndarray:
        return self.pixels[..., self.channels.index(name)]

    def rgb(self) -> np.ndarray:
        """H×W×3: the R, G, B channels, else Y (or the first channel) three times."""
        if all(c in self.channels for c in "RGB"):
            return np.stack([self.channel(c) for c in "RGB"], -1)
        grey = self.channel("Y") if "Y" in self.channels else self.pixels[..., 0]
        return np.repeat(grey[..., None], 3, axis=-1)

    def bitmap(self):
        import mitsuba as mi
        if self.channels == list("RGB"):
            fmt = mi.Bitmap.PixelFormat.RGB
        elif self.channels == list("RGBA"):
            fmt = mi.Bitmap.PixelFormat.RGBA
        elif self.channels == ["Y"]:
            fmt = mi.Bitmap.PixelFormat.Y
        else:
            return mi.Bitmap(self.pixels, mi.Bitmap.PixelFormat.MultiChannel, self.channels)
        return mi.Bitmap(self.pixels, fmt)

    def __repr__(self):
        h, w, _ = self.pixels.shape
        return f"Image[{w}x{h}, channels={self.channels}]"


def film_image(film) -> Image:
    """The developed film of the last render (``sensor.film()``): every channel."""
    bmp = film.bitmap()
    names = [bmp.struct_()[i].name for i in range(bmp.channel_count())]
    return Image(np.array(bmp, copy=True), names)


def write_image(path, image) -> Path:
    """Write ``image`` (an :class:`Image`, or an H×W×C array) by the suffix of ``path``
    (:data:`IMAGE_SUFFIXES`), atomically.  Returns the path."""
    path = Path(path)
    image = image if isinstance(image, Image) else Image(image)
    with atomic_output(path) as tmp:
        _write(tmp, image)
    return path


def write_render(exr, image, png=None) -> tuple[Path, Path]:
    """An EXR of every channel and a tonemapped PNG (default: beside it), renamed into
    place together once both are written."""
    exr = Path(exr)
    png = Path(png) if png is not None else exr.with_suffix(".png")
    image = image if isinstance(image, Image) else Image(image)
    with atomic_outputs(png, exr) as (tmp_png, tmp_exr):
        _write(tmp_png, image)
        _write(tmp_exr, image)
    return exr, png


def read_image(path) -> Image:
    """An EXR, PNG or JPEG as linear float32 with its channel names."""
    import mitsuba as mi
    path = Path(path)
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        raise ValueError(f"image '{path}': unsupported format '{path.suffix}' (use "
                         f"{', '.join(IMAGE_SUFFIXES)})")
    with _exr_safe_pool():
        bmp = mi.Bitmap(str(path))
    names = [bmp.struct_()[i].name for i in range(bmp.channel_count())]
    linear = bmp.convert(component_format=mi.Struct.Type.Float32, srgb_gamma=False)
    return Image(np.array(linear, copy=True), names)


def read_rgb(path) -> np.ndarray:
    """:func:`read_image` as H×W×3 linear RGB."""
    return read_image(path).rgb()


def write_exr(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write an H×W×3 image as a float32 EXR with channels R, G, B (atomically)."""
    write_image(Path(path).with_suffix(".exr") if Path(path).suffix.lower() != ".exr"
                else path, Image(as_rgb(rgb)))


def write_png(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write linear RGB as an 8-bit sRGB PNG (:func:`to_srgb8`), atomically."""
    write_image(path, Image(as_rgb(rgb)))


def to_srgb8(rgb: np.ndarray) -> np.ndarray:
    """Clamp linear RGB to [0, 1] (NaN → 0) and encode with the sRGB transfer curve."""
    x = np.clip(np.nan_to_num(np.asarray(rgb, dtype=np.float64)[..., :3],
                              nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(x * 255.0).astype(np.uint8)


def as_rgb(img) -> np.ndarray:
    """A render (``mi.TensorXf``, array; 1 or ≥ 3 channels) as an H×W×3 float32 array."""
    a = np.asarray(img, dtype=np.float32)
    if a.ndim == 2:
        a = a[..., None]
    if a.shape[-1] == 1:
        a = np.repeat(a, 3, axis=-1)
    return a[..., :3]


# -- helpers -------------------------------------------------------------------------

@contextlib.contextmanager
def _exr_safe_pool():
    """Mitsuba 3.9.1's EXR writer never returns when Dr.Jit's thread pool has a single
    thread (``-t 1``, ``dr.set_thread_count(1)``; checked): give it two meanwhile."""
    import drjit as dr
    n = dr.thread_count()
    if n < 2:
        dr.set_thread_count(2)
    try:
        yield
    finally:
        if n < 2:
            dr.set_thread_count(n)


def _write(path: Path, image: Image) -> None:
    import mitsuba as mi
    suffix = Path(path).suffix.lower()
    if suffix == ".exr":
        with _exr_safe_pool():
            image.bitmap().write(str(path))
    elif suffix in (".png", ".jpg", ".jpeg"):
        bmp = mi.Bitmap(np.ascontiguousarray(to_srgb8(image.rgb())), mi.Bitmap.PixelFormat.RGB)
        bmp.set_srgb_gamma(True)
        bmp.write(str(path))
    else:
        raise ValueError(f"image '{path}': unsupported format '{suffix}' (use "
                         f"{', '.join(IMAGE_SUFFIXES)})")
