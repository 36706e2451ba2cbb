"""``mi-hypertex render``: a scene to EXR and a tonemapped PNG."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from ._args import PROG, CLIError, add_define, positive, resolution


def add_parser(sub, common) -> None:
    p = sub.add_parser("render", parents=[common], help="render a scene to EXR and PNG",
                       description="Render SCENE.xml into OUT.exr and a tonemapped OUT.png.")
    p.add_argument("scene", metavar="SCENE.xml")
    p.add_argument("-o", "--output", metavar="OUT.exr",
                   help="output EXR (default: out/<scene name>.exr)")
    p.add_argument("--spp", type=positive, help="samples per pixel (default: the scene's)")
    p.add_argument("--res", type=resolution, metavar="WxH", help="film size; the scene "
                   "must declare the defaults resx and resy and use them as film size")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    add_define(p)
    p.add_argument("--passes", type=positive, default=None,
                   help="split the samples over K renders (default: passes of at most "
                        "2^20 samples, so Ctrl-C stops the render within one pass)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def render(scene_path, output, spp: int | None = None, res: tuple[int, int] | None = None,
           seed: int = 0, defaults: dict[str, str] | None = None,
           passes: int | None = None, progress: bool = True) -> dict:
    """Render ``scene_path`` into ``output`` (.exr) and a tonemapped .png beside it.

    ``defaults`` fill the scene's ``$name`` defaults; ``res`` = (W, H) sets the
    defaults ``resx``/``resy``, which the scene must declare and use as its film size.
    ``spp`` (default: the scene's sampler) is split over ``passes`` renders (default:
    passes of at most 2^20 samples, :func:`mi_hypertex.guard.render_passes`), each with
    its own seed, averaged with weights proportional to their sample counts.  The
    output paths are checked before the scene loads; an image with a non-finite pixel
    is an error (:class:`~mi_hypertex.guard.NonFinitePixelsError`) and nothing is
    written; EXR and PNG are written atomically, together (the old pair survives a
    failed write).  Returns a summary dict (paths, size, spp, passes, seconds).
    """
    from tqdm import tqdm

    from ..atomic import atomic_outputs, check_output_path
    from ..guard import check_pixels, pass_counts, render_passes
    from ..images import write_exr, write_png
    from ..scene import load_scene

    output = Path(output)
    if output.suffix.lower() != ".exr":
        raise CLIError(f"output '{output}' must end in .exr (a .png is written beside it)")
    png = output.with_suffix(".png")
    for path in (output, png):               # a bad -o fails now, not after the render
        check_output_path(path, make_parents=True)
    t0 = time.perf_counter()
    scene, sensor, size = load_scene(scene_path, defaults, res)
    total = spp if spp is not None else int(sensor.sampler().sample_count())
    if passes is not None and passes > total:
        raise CLIError(f"--passes {passes} exceeds the sample count ({total} spp)")
    counts = pass_counts(total, size[0] * size[1], passes)

    with tqdm(total=total, unit="spp", desc=f"{PROG} render", disable=not progress,
              file=sys.stderr, dynamic_ncols=True) as bar:
        image = render_passes(scene, sensor, total, seed, len(counts), on_pass=bar.update)
    what = ", ".join(f"{k}={v}" for k, v in (defaults or {}).items())
    check_pixels(image, f"of {scene_path}" + (f" with {what}" if what else "") +
                 f" (seed {seed})", PROG + " render")

    with atomic_outputs(png, output) as (tmp_png, tmp_exr):
        write_exr(tmp_exr, image)
        write_png(tmp_png, image)
    seconds = time.perf_counter() - t0
    return {"exr": str(output), "png": str(png), "size": size, "spp": total,
            "passes": len(counts), "seconds": seconds}


def run(args) -> int:
    out = args.output or os.path.join("out", Path(args.scene).stem + ".exr")
    r = render(args.scene, out, spp=args.spp, res=args.res, seed=args.seed,
               defaults=dict(args.define), passes=args.passes, progress=not args.quiet)
    w, h = r["size"]
    print(f"{PROG}: wrote {r['exr']} and {r['png']} ({w}x{h}, {r['spp']} spp, "
          f"{r['passes']} pass{'es' if r['passes'] > 1 else ''}) in {r['seconds']:.2f} s")
    return 0
