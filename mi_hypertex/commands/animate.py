"""``mi-hypertex animate``: render a frame range of a scene driven by a timeline."""

from __future__ import annotations

import argparse


def _frames(text):
    from ..anim.timeline import TimelineError, parse_frames
    try:
        return parse_frames(text)
    except TimelineError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _fps(text):
    try:
        value = float(text)
    except ValueError:
        value = 0.0
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive frame rate, got '{text}'")
    return value


def add_parser(sub, common) -> None:
    from ._args import add_define, positive, resolution
    p = sub.add_parser(
        "animate", parents=[common], help="render frames of an animated scene",
        description="Render frames A..B-1 of SCENE.xml, its parameters driven by a "
        "timeline (default: SCENE.anim.json or SCENE.anim.toml next to the scene), into "
        "DIR/frame_NNNN.exr + .png, DIR/stats.json and a video DIR/SCENE.mp4 (GIF "
        "without ffmpeg). Frames already in DIR are skipped.")
    p.add_argument("scene", metavar="SCENE.xml")
    p.add_argument("--frames", type=_frames, metavar="A:B",
                   help="frames A to B-1, or A:B:STEP (default: the timeline's 'frames')")
    p.add_argument("--fps", type=_fps, help="frames per second of the video and of "
                   "automatic 'time' parameters (default: the timeline's, else 24)")
    p.add_argument("--res", type=resolution, metavar="WxH", help="film size; the scene "
                   "must declare the defaults resx and resy and use them as film size")
    p.add_argument("--spp", type=positive, help="samples per pixel (default: the scene's)")
    add_define(p)
    p.add_argument("--timeline", metavar="FILE", help="timeline (.json or .toml); "
                   "'none' renders without one")
    p.add_argument("--seed", type=int, default=0, help="base seed; frame i renders with "
                   "a seed hashed from it and i (default 0)")
    p.add_argument("--ray", metavar="auto|ADDRESS", help="render frames as Ray tasks: "
                   "'auto' (a running cluster, else a local one) or a cluster address")
    p.add_argument("--workers", type=positive, help="Ray: frames in flight at once "
                   "(default: one per CPU)")
    p.add_argument("--retries", type=int, default=2, help="Ray: new attempts of a "
                   "failed frame (default 2)")
    p.add_argument("--no-video", action="store_true", help="do not assemble a video")
    p.add_argument("--list-params", action="store_true",
                   help="print the scene's parameter names and exit")
    p.add_argument("-o", "--output", metavar="DIR", help="output folder "
                   "(default: out/<scene name>/)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    import os
    from pathlib import Path

    from ..anim import FrameJob, Timeline, TimelineError, render_animation, side_file
    from ..anim.farm import FarmError
    from ._args import PROG, CLIError

    if args.list_params:
        return _list_params(args)
    path = args.timeline
    if path is None:
        path = side_file(args.scene)
    elif path.lower() == "none":
        path = None
    elif not os.path.isfile(path):
        raise CLIError(f"timeline '{path}' not found")
    try:
        timeline = Timeline.from_file(path) if path else Timeline()
        fps = args.fps or timeline.fps
        timeline.fps = fps
        frames = args.frames or timeline.frames
        if frames is None:
            raise CLIError("give --frames A:B (or 'frames' in the timeline"
                           + (f" {path}" if path else "") + ")")
        if args.retries < 0:
            raise CLIError(f"--retries must be >= 0, got {args.retries}")
        out = args.output or os.path.join("out", Path(args.scene).stem)
        job = FrameJob(scene=args.scene, timeline=timeline, spp=args.spp, res=args.res,
                       defaults=dict(args.define), seed=args.seed)
        r = render_animation(job, out, frames, fps=fps, video=not args.no_video,
                             progress=not args.quiet, ray=args.ray, workers=args.workers,
                             retries=args.retries)
    except (TimelineError, FarmError) as e:
        raise CLIError(str(e).removeprefix(f"{PROG} animate: ")) from e
    compiled = [e["kernels_compiled"] for e in r["frames"] if e["frame"] in set(r["rendered"])]
    later = sum(compiled[1:]) if args.ray is None else None
    print(f"{PROG}: {len(r['rendered'])} frame(s) rendered, {len(r['skipped'])} skipped, "
          f"into {r['dir']} in {r['seconds']:.2f} s"
          + (f"; kernels compiled: {compiled[0]} in the first frame, {later} after"
             if compiled and later is not None else "")
          + (f"; video {r['video']}" if r["video"] else ""))
    return 0


def _list_params(args) -> int:
    import mitsuba as mi

    from ..scene import load_scene
    scene, _, _ = load_scene(args.scene, dict(args.define), args.res)
    params = mi.traverse(scene)
    for key in params.keys():
        print(f"{key:64s} {type(params[key]).__name__}")
    return 0
