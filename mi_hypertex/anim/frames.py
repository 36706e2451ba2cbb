"""Rendering a frame range: one scene loaded once, a timeline applied per frame, EXR + PNG
per frame, ``stats.json`` and a video.

Per frame ``i`` the timeline's values are written through ``mi.traverse`` (opaque JIT
variables), the scene is rendered with the seed :func:`frame_seed` ``(seed, i)`` and
Dr.Jit's kernel history counts the kernels *compiled* during that frame (history
entries of type JIT whose ``cache_hit`` is false; kernels found in Dr.Jit's in-memory or
on-disk cache are not compilations).  Frames 2…N of a timeline over continuous
parameters compile none.

Output folder::

    DIR/frame_0000.exr, frame_0000.png, …   one pair per frame (written atomically)
    DIR/stats.json                          {"frames": [{"frame", "seconds",
                                             "kernels_compiled", …}, …], …}
    DIR/<scene>.mp4                         (or <scene>.gif without ffmpeg)

A frame whose EXR and PNG both exist is skipped (resumable), its earlier stats entry
kept.
"""

from __future__ import annotations

import json
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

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

        from ..cli import load_scene
        if job.variant:
            mi_hypertex.set_variant(job.variant)
        self.job = job
        self.scene, self.sensor, self.size = load_scene(job.scene, job.defaults, job.res)
        self.params = mi.traverse(self.scene)
        timeline = job.timeline if job.timeline is not None else Timeline()
        self.timeline = timeline.bind(self.params)
        self.spp = job.spp if job.spp is not None else int(self.sensor.sampler().sample_count())

    def render(self, frame: int) -> tuple[np.ndarray, dict]:
        """(H×W×3 float32 image, stats entry) of ``frame``."""
        import drjit as dr
        import mitsuba as mi

        from ..cli import _as_rgb
        from ..scene import ClippedMediumWarning, check_scene
        seed = frame_seed(self.job.seed, frame)
        t0 = time.perf_counter()
        with KernelCounter() as kernels:
            self.timeline.apply(frame)
            with warnings.catch_warnings(record=True) as caught:
                # a growing alpha can push a medium out of its container: say so
                warnings.simplefilter("always", ClippedMediumWarning)
                check_scene(self.scene)
            img = mi.render(self.scene, sensor=self.sensor, spp=self.spp, seed=seed)
            dr.eval(img)
        image = _as_rgb(img)
        seconds = time.perf_counter() - t0
        if not np.all(np.isfinite(image)):
            raise FloatingPointError(f"{PROG}: frame {frame} has non-finite pixels")
        entry = {"frame": int(frame), "seconds": round(seconds, 6),
                 "kernels_compiled": kernels.compiled,
                 "compile_seconds": round(kernels.compile_seconds, 6),
                 "kernels_from_disk_cache": kernels.from_disk,
                 "kernels_launched": kernels.launched, "seed": seed}
        if caught:
            entry["warnings"] = [str(w.message) for w in caught]
        return image, entry


# ----------------------------------------------------------------------- the range
def frame_paths(out_dir, frame: int) -> tuple[Path, Path]:
    base = Path(out_dir) / f"frame_{frame:04d}"
    return base.with_suffix(".exr"), base.with_suffix(".png")


def is_done(out_dir, frame: int) -> bool:
    return all(p.is_file() for p in frame_paths(out_dir, frame))


def render_animation(job: FrameJob, out_dir, frames, *, fps: float = 24.0,
                     video: bool = True, progress: bool = True, ray: str | None = None,
                     workers: int | None = None, retries: int = 2, log=None) -> dict:
    """Render ``frames`` (a range, or (A, B) for A … B−1) of ``job`` into ``out_dir``;
    see the module docstring.

    ``ray``: ``None`` renders here; ``'auto'`` or a cluster address farms the frames out
    as Ray tasks (:mod:`mi_hypertex.anim.farm`; falls back to here, with a message,
    when Ray is not installed).  The scene is loaded and the timeline bound here first
    in either case, so a bad scene or timeline fails before any frame starts.  Returns a summary (paths, rendered/skipped frames,
    stats)."""
    from tqdm import tqdm

    log = log or (lambda msg: print(msg, file=sys.stderr))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    frames = range(*frames) if isinstance(frames, tuple) else frames
    todo = [f for f in frames if not is_done(out_dir, f)]
    skipped = [f for f in frames if f not in set(todo)]
    stats_path = out_dir / "stats.json"
    stats = _read_stats(stats_path)
    stats.update({"scene": str(job.scene), "spp": job.spp, "fps": fps,
                  "seed": job.seed, "frames_range": [frames.start, frames.stop, frames.step]})
    entries = {e["frame"]: e for e in stats.get("frames", []) if "frame" in e}
    if skipped:
        log(f"{PROG}: {len(skipped)} frame(s) already in {out_dir}, skipped "
            f"({_ranges(skipped)})")

    # load the scene and bind the timeline here first, so that a bad scene or timeline
    # is one clear error before any progress bar or Ray worker starts
    renderer = FrameRenderer(job) if todo else None
    source = _local_frames(renderer, todo)
    if ray is not None and todo:
        from . import farm
        if farm.ray_available():
            renderer = None                          # the workers load their own
            source = farm.ray_frames(job, todo, ray, workers=workers, retries=retries,
                                     log=log)
        else:
            log(f"{PROG}: Ray is not installed (pip install 'mi-hypertex[anim]'); "
                "rendering the frames here, one after another")
    t0 = time.perf_counter()
    with tqdm(total=len(todo), unit="frame", desc=PROG, disable=not progress or not todo,
              file=sys.stderr, dynamic_ncols=True) as bar:
        warned = set()
        for frame, image, entry in source:
            for message in entry.get("warnings", []):
                if message.split(" (")[0] not in warned:     # once per shape
                    warned.add(message.split(" (")[0])
                    bar.write(f"{PROG}: frame {frame}: {message}", file=sys.stderr)
            _write_frame(out_dir, frame, image)
            entries[frame] = entry
            stats["frames"] = [entries[f] for f in sorted(entries)]
            _write_json(stats_path, stats)          # after every frame: resumable
            bar.update(1)
    stats["frames"] = [entries[f] for f in sorted(entries)]
    _write_json(stats_path, stats)

    movie = None
    if video and len(frames) > 1:
        movie = write_video(out_dir, Path(job.scene).stem, frames, fps, log)
    return {"dir": str(out_dir), "rendered": todo, "skipped": skipped, "video": movie,
            "stats": str(stats_path), "seconds": time.perf_counter() - t0,
            "frames": stats["frames"]}


def _local_frames(renderer, todo):
    for frame in todo:
        image, entry = renderer.render(frame)
        yield frame, image, entry


# ----------------------------------------------------------------------- files
def _write_frame(out_dir, frame, image):
    """EXR and PNG through temporary names, so a frame interrupted half-way is not
    taken for done on resume (the EXR, renamed last, marks it complete)."""
    from ..cli import write_exr, write_png
    exr, png = frame_paths(out_dir, frame)
    tmp_exr, tmp_png = exr.with_suffix(".tmp.exr"), png.with_suffix(".tmp.png")
    write_png(tmp_png, image)
    write_exr(tmp_exr, image)
    os.replace(tmp_png, png)
    os.replace(tmp_exr, exr)


def write_video(out_dir, name: str, frames, fps: float, log) -> str | None:
    """Assemble the frames' PNGs into ``name.mp4`` (imageio-ffmpeg, H.264) or, without
    ffmpeg, ``name.gif``.  Missing PNGs (a failed frame) leave the video out."""
    import imageio.v3 as iio
    pngs = [frame_paths(out_dir, f)[1] for f in frames]
    missing = [p.name for p in pngs if not p.is_file()]
    if missing:
        log(f"{PROG}: no video: {len(missing)} frame(s) missing ({missing[0]}, …)")
        return None
    images = np.stack([iio.imread(p)[..., :3] for p in pngs])
    try:
        import imageio_ffmpeg  # noqa: F401
        imageio_ffmpeg.get_ffmpeg_exe()
        have_ffmpeg = True
    except Exception:
        have_ffmpeg = False
    if have_ffmpeg:
        path = Path(out_dir) / f"{name}.mp4"
        h, w = images.shape[1:3]
        # H.264 in yuv420p needs even sizes: pad by repeating the last row/column
        images = np.pad(images, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        iio.imwrite(path, images, plugin="FFMPEG", fps=float(fps), codec="libx264",
                    macro_block_size=1, quality=8)
    else:
        path = Path(out_dir) / f"{name}.gif"
        log(f"{PROG}: ffmpeg not found (pip install imageio-ffmpeg): writing a GIF")
        iio.imwrite(path, images, plugin="pillow", duration=1000.0 / float(fps), loop=0)
    return str(path)


def _read_stats(path) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            d = json.load(f)
        return d if isinstance(d, dict) and isinstance(d.get("frames", []), list) else {}
    except (OSError, ValueError):
        return {}


def _write_json(path, d):
    tmp = Path(str(path) + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(d, f, indent=1)
    os.replace(tmp, path)


def _ranges(frames) -> str:
    out, start, prev = [], None, None
    for f in list(frames) + [None]:
        if start is None:
            start = prev = f
        elif f is not None and f == prev + 1:
            prev = f
        else:
            out.append(str(start) if start == prev else f"{start}-{prev}")
            start = prev = f
    return ", ".join(out)
