"""``mi-hypertex render``: scenes to EXR (every film channel) and a tonemapped PNG, or to
a PNG/JPEG, with Mitsuba's own command-line habits (several scenes, ``-s`` sensor,
``-o`` a file or a folder; ``-m`` and ``-t`` are common to every sub-command)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ._args import PROG, CLIError, add_define, positive, resolution

#: Suffixes -o may end in (anything else names a folder).
IMAGE_SUFFIXES = (".exr", ".png", ".jpg", ".jpeg")


def add_parser(sub, common) -> None:
    p = sub.add_parser(
        "render", parents=[common], help="render scenes to EXR and PNG",
        description="Render each SCENE (a file, or the name of a bundled scene such as "
                    "fur_ball) into OUT.exr — every film channel: RGB, alpha, AOVs — and "
                    "a tonemapped OUT.png beside it, or into OUT.png / OUT.jpg alone.")
    p.add_argument("scene", metavar="SCENE", nargs="+",
                   help="scene file(s); a bundled scene by name when no such file exists")
    p.add_argument("-o", "--output", metavar="OUT",
                   help="output file (.exr, .png, .jpg) or folder (default: out/; with "
                        "several scenes a folder, one <scene name>.exr each)")
    p.add_argument("-s", "--sensor", type=int, default=0, metavar="INDEX",
                   help="render the scene's sensor number INDEX (default 0)")
    p.add_argument("--spp", type=positive, help="samples per pixel (default: the scene's)")
    p.add_argument("--res", type=resolution, metavar="WxH",
                   help="film size (the scene's resx/resy defaults if it declares them, "
                        "else the film's size)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    add_define(p)
    p.add_argument("--passes", type=positive, default=None,
                   help="split the samples over K renders (default: passes of at most "
                        "2^20 samples, so Ctrl-C stops the render within one pass)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def output_paths(scenes, output) -> list[Path]:
    """Where each scene's image goes: ``output`` is a file for one scene (by its image
    suffix), else a folder (created) holding ``<scene stem>.exr``."""
    names = [Path(s).stem for s in scenes]
    if output is not None and Path(output).suffix.lower() in IMAGE_SUFFIXES \
            and not Path(output).is_dir():
        if len(scenes) > 1:
            raise CLIError(f"-o {output}: with {len(scenes)} scenes, -o must be a folder")
        return [Path(output)]
    if output is not None and Path(output).suffix and not Path(output).is_dir():
        raise CLIError(f"output '{output}' must end in .exr, .png or .jpg (a .png is "
                       "written beside an .exr), or name a folder")
    folder = Path(output) if output is not None else Path("out")
    if len(set(names)) != len(names):
        raise CLIError(f"scenes {', '.join(map(str, scenes))} share a name: give each "
                       "its own -o")
    return [folder / f"{n}.exr" for n in names]


def render(scene_path, output, spp: int | None = None, res: tuple[int, int] | None = None,
           seed: int = 0, defaults: dict[str, str] | None = None,
           passes: int | None = None, progress: bool = True, sensor: int = 0) -> dict:
    """Render ``scene_path`` into ``output``: an ``.exr`` with every channel of the film
    (RGB, alpha, the ``aov`` integrator's AOVs) and a tonemapped ``.png`` beside it, or a
    ``.png``/``.jpg`` alone.  Files are written atomically (the EXR and its PNG together).

    ``defaults`` fill the scene's ``$name`` defaults; ``res`` = (W, H) sets the film size
    (:func:`mi_hypertex.scene.load_scene`); ``sensor`` picks the sensor.  ``spp``
    (default: the scene's sampler) is split over ``passes`` renders (default: passes of
    at most 2^20 samples, :func:`mi_hypertex.guard.pass_counts`, so Ctrl-C stops the
    render within one pass), each with its own seed, averaged with weights proportional
    to their sample counts.  The output paths are checked before the scene loads; an
    image with a non-finite pixel is an error
    (:class:`~mi_hypertex.guard.NonFinitePixelsError`: count, place, parameter set) and
    nothing is written.  Returns a summary dict (paths, size, spp, passes, channels,
    seconds).
    """
    import drjit as dr
    import mitsuba as mi
    import numpy as np
    from tqdm import tqdm

    from ..atomic import check_output_path
    from ..guard import check_pixels, pass_counts
    from ..images import Image, film_image, write_image, write_render
    from ..scene import load_scene

    output = Path(output)
    if output.suffix.lower() not in IMAGE_SUFFIXES:
        raise CLIError(f"output '{output}' must end in .exr, .png or .jpg")
    targets = [output] + ([output.with_suffix(".png")] if output.suffix.lower() == ".exr"
                          else [])
    for path in targets:                     # a bad -o fails now, not after the render
        check_output_path(path, make_parents=True)
    t0 = time.perf_counter()
    scene, chosen, size = load_scene(scene_path, defaults, res, sensor)
    total = spp if spp is not None else int(chosen.sampler().sample_count())
    if passes is not None and passes > total:
        raise CLIError(f"--passes {passes} exceeds the sample count ({total} spp)")
    counts = pass_counts(total, size[0] * size[1], passes)

    acc, channels = None, None
    with tqdm(total=total, unit="spp", desc=f"{PROG} render", disable=not progress,
              file=sys.stderr, dynamic_ncols=True) as bar:
        for k, n in enumerate(counts):
            pass_seed = (int(seed) + (k << 16)) & 0xFFFFFFFF
            mi.render(scene, sensor=chosen, spp=n, seed=pass_seed)
            dr.sync_thread()
            img = film_image(chosen.film())
            channels = img.channels
            acc = img.pixels.astype(np.float64) * n if acc is None else acc + img.pixels * n
            bar.update(n)
    image = Image((acc / total).astype(np.float32), channels)
    what = ", ".join(f"{k}={v}" for k, v in (defaults or {}).items())
    check_pixels(image.pixels, f"of {scene_path}" + (f" with {what}" if what else "") +
                 f" (seed {seed})", PROG + " render")

    if output.suffix.lower() == ".exr":
        exr, png = write_render(output, image)
        files = {"exr": str(exr), "png": str(png)}
    else:
        files = {"image": str(write_image(output, image))}
    return {**files, "size": size, "spp": total, "passes": len(counts),
            "channels": channels, "seconds": time.perf_counter() - t0}


def run(args) -> int:
    for scene, out in zip(args.scene, output_paths(args.scene, args.output)):
        r = render(scene, out, spp=args.spp, res=args.res, seed=args.seed,
                   defaults=dict(args.define), passes=args.passes,
                   progress=not args.quiet, sensor=args.sensor)
        w, h = r["size"]
        wrote = f"{r['exr']} and {r['png']}" if "exr" in r else r["image"]
        print(f"{PROG}: wrote {wrote} ({w}x{h}, {r['spp']} spp, {len(r['channels'])} "
              f"channels, {r['passes']} pass{'es' if r['passes'] > 1 else ''}) in "
              f"{r['seconds']:.2f} s")
    return 0
