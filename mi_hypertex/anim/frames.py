"""Rendering a frame range: one scene loaded once, a timeline applied per frame, EXR + PNG
per frame, ``stats.json`` and a video.  Each frame is rendered by
:class:`~mi_hypertex.anim.renderer.FrameRenderer` (here, or on Ray workers through
:mod:`.farm`); see :mod:`.renderer` for the per-frame seed and kernel counts.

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
from pathlib import Path

import numpy as np

from .renderer import PROG, FrameJob, FrameRenderer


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
    in either case, so a bad scene or timeline fails before any frame starts.  Returns a
    summary (paths, rendered/skipped frames, stats)."""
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
    from ..images import write_exr, write_png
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
