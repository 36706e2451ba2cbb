"""The final-pixel guard and interruptible renders, for every command and the library.

``check_pixels(image, context)`` raises :class:`NonFinitePixelsError` (a ValueError, so
the command line reports it as one line and exits 2) when an image holds NaN or Inf:
how many values, where the first ones are (x, y), and which parameter set made them
(``context``: e.g. "frame 2 (exponent = -1)").  No command writes such an image.

``pass_counts(spp, pixels)`` splits ``spp`` samples per pixel into passes of at most
:data:`PASS_SAMPLES` samples (pixels × spp) each (``mi-hypertex render`` averages them
by sample count), so Python runs between passes and Ctrl-C (KeyboardInterrupt) stops a
render within one pass, not after minutes inside one kernel.  The split depends only on
the film size and ``spp`` (never on timings), so a render is reproducible; one pass
renders with the seed itself, as ``mi.render`` would.

This module imports nothing from the package (any layer may use it).
"""

from __future__ import annotations

import numpy as np

__all__ = ["NonFinitePixelsError", "check_pixels", "pass_counts", "PASS_SAMPLES"]

#: Most samples (pixels × spp) one pass renders: about a second or two of volumetric
#: path tracing on a laptop CPU core pair, far less on a GPU.
PASS_SAMPLES = 1 << 20


class NonFinitePixelsError(ValueError):
    """An image with NaN or Inf values (``count``, ``where``: (x, y) of the first ones)."""

    def __init__(self, message, count=0, where=()):
        super().__init__(message)
        self.count, self.where = count, list(where)


def check_pixels(image, context: str = "", owner: str = "mi-hypertex") -> None:
    """Raise :class:`NonFinitePixelsError` unless every value of ``image`` (H×W×C) is
    finite; the message names the count, the first pixels and ``context``."""
    a = np.asarray(image)
    bad = ~np.isfinite(a)
    if not bad.any():
        return
    nan, inf = int(np.isnan(a).sum()), int(np.isinf(a).sum())
    pixels = bad.reshape(a.shape[0], a.shape[1], -1).any(axis=2) if a.ndim >= 2 else bad
    ys, xs = np.nonzero(np.atleast_2d(pixels))
    where = list(zip(xs[:3].tolist(), ys[:3].tolist()))
    shown = ", ".join(f"({x}, {y})" for x, y in where) + (", …" if len(xs) > 3 else "")
    ctx = f" {context}" if context else ""
    raise NonFinitePixelsError(
        f"{owner}: the image{ctx} has {nan + inf} non-finite value(s) ({nan} NaN, {inf} Inf) "
        f"in {len(xs)} of {pixels.size} pixels, first at (x, y) = {shown}; nothing was "
        "written", nan + inf, where)


def pass_counts(spp: int, pixels: int, passes: int | None = None,
                budget: int = PASS_SAMPLES) -> list[int]:
    """Samples per pixel of each pass: ``passes`` equal-ish passes when given, else as
    few as keep every pass within ``budget`` samples."""
    spp = int(spp)
    if passes is None:
        per_pass = max(1, budget // max(1, int(pixels)))
        passes = -(-spp // per_pass)
    passes = max(1, min(int(passes), spp))
    return [spp // passes + (k < spp % passes) for k in range(passes)]
