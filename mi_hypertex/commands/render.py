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
    p.add_argument("--passes", type=positive, default=1,
                   help="split the samples over K renders (less memory, progress bar)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def render(scene_path, output, spp: int | None = None, res: tuple[int, int] | None = None,
           seed: int = 0, defaults: dict[str, str] | None = None, passes: int = 1,
           progress: bool = True) -> dict:
    """Render ``scene_path`` into ``output`` (.exr) and a tonemapped .png beside it.

    ``defaults`` fill the scene's ``$name`` defaults; ``res`` = (W, H) sets the
    defaults ``resx``/``resy``, which the scene must declare and use as its film size.
    ``spp`` (default: the scene's sampler) is split over ``passes`` renders, each with
    its own seed, averaged with weights proportional to their sample counts.
    Returns a summary dict (paths, size, spp, passes, seconds).
    """
    import drjit as dr
    import mitsuba as mi
    import numpy as np
    from tqdm import tqdm

    from ..images import as_rgb, write_exr, write_png
    from ..scene import load_scene

    output = Path(output)
    if output.suffix.lower() != ".exr":
        raise CLIError(f"output '{output}' must end in .exr (a .png is written beside it)")
    t0 = time.perf_counter()
    scene, sensor, size = load_scene(scene_path, defaults, res)
    total = spp if spp is not None else int(sensor.sampler().sample_count())
    if passes > total:
        raise CLIError(f"--passes {passes} exceeds the sample count ({total} spp)")
    counts = [total // passes + (k < total % passes) for k in range(passes)]

    acc = None
    with tqdm(total=total, unit="spp", desc=f"{PROG} render", disable=not progress,
              file=sys.stderr, dynamic_ncols=True) as bar:
        for k, n in enumerate(counts):
            pass_seed = (int(seed) + (k << 16)) & 0xFFFFFFFF
            img = as_rgb(mi.render(scene, sensor=sensor, spp=n, seed=pass_seed))
            dr.sync_thread()
            acc = img.astype(np.float64) * n if acc is None else acc + img * n
            bar.update(n)
    image = (acc / total).astype(np.float32)

    output.parent.mkdir(parents=True, exist_ok=True)
    png = output.with_suffix(".png")
    write_exr(output, image)
    write_png(png, image)
    seconds = time.perf_counter() - t0
    return {"exr": str(output), "png": str(png), "size": size, "spp": total,
            "passes": passes, "seconds": seconds}


def run(args) -> int:
    out = args.output or os.path.join("out", Path(args.scene).stem + ".exr")
    r = render(args.scene, out, spp=args.spp, res=args.res, seed=args.seed,
               defaults=dict(args.define), passes=args.passes, progress=not args.quiet)
    w, h = r["size"]
    print(f"{PROG}: wrote {r['exr']} and {r['png']} ({w}x{h}, {r['spp']} spp, "
          f"{r['passes']} pass{'es' if r['passes'] > 1 else ''}) in {r['seconds']:.2f} s")
    return 0
