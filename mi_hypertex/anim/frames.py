"""Rendering a frame range: one scene loaded once, a timeline applied per frame, EXR + PNG
per frame, ``stats.json`` and a video.  Each frame is rendered by
:class:`~mi_hypertex.anim.renderer.FrameRenderer` (here, or on Ray workers through
:mod:`.farm`); see :mod:`.renderer` for the per-frame seed and kernel counts.

Output folder::

    DIR/frame_0000.exr, frame_0000.png, …   one pair per frame
    DIR/frame_0000.json, …                  its settings and stats entry (the marker)
    DIR/stats.json                          {"frames": [{"frame", "seconds",
                                             "kernels_compiled", …}, …], …}
    DIR/<scene>.mp4                         (or <scene>.gif without ffmpeg)

Resume trusts only what it checks: a frame is skipped when its JSON records the same
settings (:func:`frame_settings`: the scene file's hash, the ``-D`` defaults, the
requested resolution and spp, the timeline's hash, the seed, the variant) and its EXR
and PNG read back at the recorded size; any other frame (other settings, a missing,
empty or unreadable file) is rendered again.  The three files of a frame are written
under temporary names and renamed together, the JSON last; ``stats.json`` is rebuilt
from the frames' JSON files on every run, so an entry lost in a crash comes back.
Before the first frame renders, every value the timeline sets at every frame to
render is checked by :mod:`mi_hypertex.validation` (an error names the track and the
frame); a frame with a non-finite pixel stops the run (nothing written for it).
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from .renderer import PROG, FrameJob, FrameRenderer, frame_seed


# ----------------------------------------------------------------------- the range
def frame_paths(out_dir, frame: int) -> tuple[Path, Path]:
    base = Path(out_dir) / f"frame_{frame:04d}"
    return base.with_suffix(".exr"), base.with_suffix(".png")


def settings_path(out_dir, frame: int) -> Path:
    return Path(out_dir) / f"frame_{frame:04d}.json"


def frame_settings(job: FrameJob, frame: int) -> dict:
    """What makes frame ``frame`` of ``job`` the image it is (recorded beside it)."""
    import mitsuba as mi
    try:
        scene_hash = hashlib.sha256(Path(job.scene).read_bytes()).hexdigest()
    except OSError:
        scene_hash = None
    timeline = repr(job.timeline) if job.timeline is not None else ""
    return {"scene_sha256": scene_hash,
            "defaults": sorted([str(k), str(v)] for k, v in job.defaults.items()),
            "res": list(job.res) if job.res else None, "spp": job.spp,
            "timeline_sha256": hashlib.sha256(timeline.encode()).hexdigest(),
            "seed": int(job.seed), "frame_seed": frame_seed(job.seed, frame),
            "variant": job.variant or str(mi.variant())}


def trusted_entry(out_dir, frame: int, settings: dict | None) -> dict | None:
    """The recorded stats entry of a finished frame whose settings equal ``settings``
    and whose EXR and PNG read back at the recorded size; None otherwise."""
    try:
        with open(settings_path(out_dir, frame), encoding="utf-8") as f:
            record = json.load(f)
        if settings is not None and record.get("settings") != settings:
            return None
        entry = record["entry"]
        w, h = entry["size"]
        exr, png = frame_paths(out_dir, frame)
        return entry if _image_size(exr) == (w, h) and _image_size(png) == (w, h) else None
    except (OSError, ValueError, KeyError, TypeError, RuntimeError):
        return None


def is_done(out_dir, frame: int, settings: dict | None = None) -> bool:
    return trusted_entry(out_dir, frame, settings) is not None


def _image_size(path) -> tuple[int, int] | None:
    """(width, height) of a readable image file, else None (empty, truncated, absent)."""
    path = Path(path)
    if not path.is_file() or path.stat().st_size == 0:
        return None
    try:
        if path.suffix.lower() == ".exr":
            from ..images import read_image
            h, w = read_image(path).pixels.shape[:2]
            return int(w), int(h)
        import imageio.v3 as iio
        shape = iio.imread(path, plugin="pillow").shape
        return int(shape[1]), int(shape[0])
    except Exception:       # noqa: BLE001 - any reader failure means "not done"
        return None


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
    settings = {f: frame_settings(job, f) for f in frames}
    entries = {}                     # stats.json is rebuilt from the frames on disk
    for f in frames:
        entry = trusted_entry(out_dir, f, settings[f])
        if entry is not None:
            entries[f] = entry
    todo = [f for f in frames if f not in entries]
    skipped = [f for f in frames if f in entries]
    stats_path = out_dir / "stats.json"
    stats = {"scene": str(job.scene), "spp": job.spp, "fps": fps,
             "seed": job.seed, "frames_range": [frames.start, frames.stop, frames.step]}
    if skipped:
        log(f"{PROG}: {len(skipped)} frame(s) already in {out_dir} with the same "
            f"settings, skipped ({_ranges(skipped)})")
    stale = [f for f in todo if settings_path(out_dir, f).exists()
             or any(p.exists() for p in frame_paths(out_dir, f))]
    if stale:
        log(f"{PROG}: {len(stale)} frame(s) in {out_dir} with other settings or "
            f"unreadable files, rendered again ({_ranges(stale)})")

    # load the scene and bind the timeline here first, so that a bad scene or timeline
    # is one clear error before any progress bar or Ray worker starts; every value the
    # timeline sets is validated before frame 1 renders
    renderer = FrameRenderer(job) if todo else None
    if renderer is not None:
        renderer.check_timeline(todo)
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
            _write_frame(out_dir, frame, image, settings[frame], entry)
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
def _write_frame(out_dir, frame, image, settings, entry):
    """EXR, PNG and the settings JSON through temporary names, renamed together (the
    JSON, renamed last, marks the frame complete: see the module docstring)."""
    from ..atomic import atomic_outputs
    from ..images import Image, write_exr, write_image, write_png
    exr, png = frame_paths(out_dir, frame)
    entry = dict(entry)
    entry.setdefault("size", [int(image.shape[1]), int(image.shape[0])])
    with atomic_outputs(png, exr, settings_path(out_dir, frame)) as (t_png, t_exr, t_json):
        write_png(t_png, image)
        channels = entry.get("channels")
        if channels and len(channels) == image.shape[-1]:     # alpha, AOVs: all kept
            write_image(t_exr, Image(image, channels))
        else:
            write_exr(t_exr, image)
        t_json.write_text(json.dumps({"settings": settings, "entry": entry}, indent=1),
                          encoding="utf-8")


def write_video(out_dir, name: str, frames, fps: float, log) -> str | None:
    """Assemble the frames' PNGs into ``name.mp4`` (imageio-ffmpeg, H.264) or, without
    ffmpeg, ``name.gif``.  Missing PNGs (a failed frame) leave the video out."""
    import imageio.v3 as iio

    from ..atomic import atomic_output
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
        with atomic_output(path) as tmp:
            iio.imwrite(tmp, images, plugin="FFMPEG", fps=float(fps), codec="libx264",
                        macro_block_size=1, quality=8)
    else:
        path = Path(out_dir) / f"{name}.gif"
        log(f"{PROG}: ffmpeg not found (pip install imageio-ffmpeg): writing a GIF")
        with atomic_output(path) as tmp:
            iio.imwrite(tmp, images, plugin="pillow", duration=1000.0 / float(fps), loop=0)
    return str(path)


def _write_json(path, d):
    from ..atomic import write_text
    write_text(path, json.dumps(d, indent=1))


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
