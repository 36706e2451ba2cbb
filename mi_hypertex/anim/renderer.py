"""One frame of an animation: the job (:class:`FrameJob`, picklable), its per-frame
seed (:func:`frame_seed`), the compiled-kernel counter (:class:`KernelCounter`) and
:class:`FrameRenderer`, which loads a scene once and renders its frames.  Used by
:mod:`.frames` (frames here) and :mod:`.farm` (frames on Ray workers).

Per frame ``i`` the timeline's values are written through ``mi.traverse`` (opaque JIT
variables), the scene is rendered with the seed :func:`frame_seed` ``(seed, i)`` and
Dr.Jit's kernel history counts the kernels *compiled* during that frame (history
entries of type JIT whose ``cache_hit`` is false; kernels found in Dr.Jit's in-memory or
on-disk cache are not compilations).  Frames 2…N of a timeline over continuous
parameters compile none.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .timeline import Timeline

PROG = "mi-hypertex animate"


# ----------------------------------------------------------------------- the job
@dataclass
class FrameJob:
    """Everything a process needs to render frames of one animation (picklable: Ray
    workers receive it)."""

    scene: str                                  # scene XML path
    timeline: Timeline | None = None
    spp: int | None = None                      # None: the scene's sampler
    res: tuple[int, int] | None = None          # (W, H) through $resx/$resy
    defaults: dict[str, str] = field(default_factory=dict)
    seed: int = 0                               # base seed; frame i uses frame_seed
    variant: str | None = None                  # None: the active/default variant

    def key(self) -> str:
        return json.dumps([os.path.abspath(self.scene), self.spp, self.res,
                           sorted(self.defaults.items()), self.seed, self.variant,
                           repr(self.timeline)])


def frame_seed(seed: int, frame: int) -> int:
    """Deterministic, decorrelated 32-bit seed of ``frame`` (a splitmix-style hash of
    the base seed and the frame number): the same frame always gets the same samples,
    wherever and in whatever order it is rendered."""
    x = (int(seed) * 0x9E3779B97F4A7C15 + int(frame) + 0x632BE59BD9B4E019) % (1 << 64)
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) % (1 << 64)
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) % (1 << 64)
    return int((x ^ (x >> 31)) & 0xFFFFFFFF)


class KernelCounter:
    """``with KernelCounter() as k: …`` → ``k.compiled`` (JIT kernels compiled, not
    found in a cache), ``k.compile_seconds`` (their code generation), ``k.from_disk``
    (loaded from the on-disk cache), ``k.launched``."""

    def __enter__(self):
        import drjit as dr
        self._was = dr.flag(dr.JitFlag.KernelHistory)
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()                     # drop what came before
        return self

    def __exit__(self, *exc):
        import drjit as dr
        dr.sync_thread()
        jit = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
        dr.set_flag(dr.JitFlag.KernelHistory, self._was)
        self.launched = len(jit)
        fresh = [k for k in jit if not k.get("cache_hit", False)]
        self.compiled = len(fresh)
        # Dr.Jit's own code-generation + backend (LLVM/PTX) time of those, in seconds
        self.compile_seconds = sum(k.get("codegen_time", 0.0) + k.get("backend_time", 0.0)
                                   for k in fresh) / 1000.0
        self.from_disk = sum(1 for k in jit if k.get("cache_hit") and k.get("cache_disk"))
        return False


class FrameRenderer:
    """One loaded scene and its bound timeline; :meth:`render` makes one frame."""

    def __init__(self, job: FrameJob):
        import mitsuba as mi

        import mi_hypertex

        from ..scene import load_scene
        if job.variant:
            mi_hypertex.set_variant(job.variant)
        self.job = job
        self.scene, self.sensor, self.size = load_scene(job.scene, job.defaults, job.res)
        self.params = mi.traverse(self.scene)
        timeline = job.timeline if job.timeline is not None else Timeline()
        self.timeline = timeline.bind(self.params)
        self.spp = job.spp if job.spp is not None else int(self.sensor.sampler().sample_count())

    def check_timeline(self, frames) -> None:
        """Validate the timeline's values at ``frames`` before any frame renders."""
        self.timeline.check(frames)

    def render(self, frame: int) -> tuple[np.ndarray, dict]:
        """(H×W×C float32 image, stats entry) of ``frame``: C = 3 (R, G, B), or every
        channel of the film (alpha, the ``aov`` integrator's AOVs; their names in the
        entry's ``channels``)."""
        import drjit as dr
        import mitsuba as mi

        from ..guard import check_pixels
        from ..images import as_rgb, film_image
        from ..scene import ClippedMediumWarning, check_scene
        seed = frame_seed(self.job.seed, frame)
        t0 = time.perf_counter()
        with KernelCounter() as kernels:
            values = self.timeline.apply(frame)
            with warnings.catch_warnings(record=True) as caught:
                # a growing alpha can push a medium out of its container: say so
                warnings.simplefilter("always", ClippedMediumWarning)
                check_scene(self.scene)
            img = mi.render(self.scene, sensor=self.sensor, spp=self.spp, seed=seed)
            dr.eval(img)
        # every channel of the film (alpha, AOVs) when it starts with R, G, B, else RGB
        full = film_image(self.sensor.film())
        image = full.pixels if full.channels[:3] == list("RGB") else as_rgb(img)
        seconds = time.perf_counter() - t0
        check_pixels(image, f"of frame {frame}" + _describe(values), PROG)
        entry = {"frame": int(frame), "seconds": round(seconds, 6),
                 "size": [int(image.shape[1]), int(image.shape[0])],
                 "kernels_compiled": kernels.compiled,
                 "compile_seconds": round(kernels.compile_seconds, 6),
                 "kernels_from_disk_cache": kernels.from_disk,
                 "kernels_launched": kernels.launched, "seed": seed}
        if image.shape[-1] > 3:
            entry["channels"] = full.channels
        if caught:
            entry["warnings"] = [str(w.message) for w in caught]
        return image, entry


def _describe(values: dict) -> str:
    """' (key = value, …)': the parameter set the timeline gave a frame."""
    if not values:
        return ""
    def show(v):
        a = np.asarray(v, dtype=np.float64).ravel()
        return f"{a[0]:g}" if a.size == 1 else "[" + ", ".join(f"{x:g}" for x in a[:4]) + \
            (", …" if a.size > 4 else "") + "]"
    shown = ", ".join(f"{k} = {show(v)}" for k, v in list(values.items())[:6])
    return f" ({shown}{', …' if len(values) > 6 else ''})"
