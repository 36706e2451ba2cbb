"""The ``mi-hypertex`` command line: ``render`` and ``info`` here, the other sub-commands
in :mod:`mi_hypertex.commands`.

Every user error (missing file, bad ``-D``, a scene Mitsuba or one of our plugins
rejects) prints ``mi-hypertex: error: <message>`` on stderr and exits with status 2;
``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
from pathlib import Path

import numpy as np

from ._env import VARIANT_ENV
from .scene import SceneError, clean_message

PROG = "mi-hypertex"


class CLIError(Exception):
    """A user error found by the CLI itself."""


# ----------------------------------------------------------------- argument types
def _define(text: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise argparse.ArgumentTypeError(
            f"bad -D '{text}': expected name=value, e.g. -D alpha=0.5")
    return name, value


def _resolution(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m[1]) < 1 or int(m[2]) < 1:
        raise argparse.ArgumentTypeError(f"bad resolution '{text}': expected WxH, e.g. 64x48")
    return int(m[1]), int(m[2])


def add_define(parser) -> None:
    """The ``-D name=value`` option every sub-command that loads a scene takes."""
    parser.add_argument("-D", dest="define", action="append", default=[], type=_define,
                        metavar="name=value", help="set the scene's <default name=...> value")


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got '{text}'")
    return value


# ------------------------------------------------------------------ image output
def write_exr(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write an H×W×3 image as a float32 OpenEXR file with channels R, G, B."""
    import OpenEXR
    rgb = np.ascontiguousarray(rgb[..., :3], dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"RGB": rgb}).write(str(path))


def to_srgb8(rgb: np.ndarray) -> np.ndarray:
    """Clamp linear RGB to [0, 1] (NaN → 0) and encode with the sRGB transfer curve."""
    x = np.clip(np.nan_to_num(np.asarray(rgb, dtype=np.float64)[..., :3],
                              nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(x * 255.0).astype(np.uint8)


def write_png(path: str | os.PathLike, rgb: np.ndarray) -> None:
    import imageio.v3 as iio
    iio.imwrite(str(path), to_srgb8(rgb))


def _as_rgb(img) -> np.ndarray:
    a = np.asarray(img, dtype=np.float32)
    if a.ndim == 2:
        a = a[..., None]
    if a.shape[-1] == 1:
        a = np.repeat(a, 3, axis=-1)
    return a[..., :3]


# ------------------------------------------------------------------------ render
def load_scene(scene_path, defaults: dict[str, str] | None = None,
               res: tuple[int, int] | None = None):
    """Load ``scene_path`` with its ``$name`` defaults filled, ``res`` = (W, H) setting
    ``resx``/``resy``; returns (scene, first sensor, film size (W, H))."""
    from .scene import load_file

    defaults = dict(defaults or {})
    if res is not None:
        for name in ("resx", "resy"):
            if name in defaults:
                raise CLIError(f"give either --res or -D {name}=..., not both")
        defaults["resx"], defaults["resy"] = str(res[0]), str(res[1])
    try:
        scene = load_file(scene_path, defaults)
    except SceneError as e:
        if res is not None and "unused parameters" in str(e) and \
                re.search(r"\$res[xy]=", str(e)):
            raise CLIError(
                f"--res needs the scene to declare <default name=\"resx\" value=\"...\"/> "
                f"and <default name=\"resy\" value=\"...\"/> and to use $resx/$resy as its "
                f"film's width/height; '{scene_path}' does not") from e
        raise
    if not scene.sensors():
        raise CLIError(f"scene '{scene_path}' has no sensor")
    sensor = scene.sensors()[0]
    size = tuple(int(v) for v in sensor.film().size())
    if res is not None and size != tuple(res):
        raise CLIError(f"--res {res[0]}x{res[1]}: the scene declares resx/resy but its film "
                       f"is {size[0]}x{size[1]}; use $resx/$resy as the film's width/height")
    return scene, sensor, size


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
    from tqdm import tqdm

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
            img = _as_rgb(mi.render(scene, sensor=sensor, spp=n, seed=pass_seed))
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


def _cmd_render(args) -> int:
    out = args.output or os.path.join("out", Path(args.scene).stem + ".exr")
    r = render(args.scene, out, spp=args.spp, res=args.res, seed=args.seed,
               defaults=dict(args.define), passes=args.passes, progress=not args.quiet)
    w, h = r["size"]
    print(f"{PROG}: wrote {r['exr']} and {r['png']} ({w}x{h}, {r['spp']} spp, "
          f"{r['passes']} pass{'es' if r['passes'] > 1 else ''}) in {r['seconds']:.2f} s")
    return 0


# -------------------------------------------------------------------------- info
def registered_plugins() -> list[tuple[str, str, str]]:
    """(module, kind, name) of the plugins our modules register, found by replaying each
    module's ``register()`` with recording stand-ins for ``mi.register_*``."""
    import importlib

    import mitsuba as mi

    from . import plugins

    kinds = [n for n in dir(mi) if n.startswith("register_")]
    found = []
    for module_name in plugins.PLUGIN_MODULES:
        module = importlib.import_module(f"{plugins.__name__}.{module_name}")
        saved = {k: getattr(mi, k) for k in kinds}
        seen = []
        try:
            for k in kinds:
                setattr(mi, k, lambda name, *a, _k=k, **kw: seen.append((_k[9:], name)))
            module.register()
        finally:
            for k, f in saved.items():
                setattr(mi, k, f)
        found += [(module_name, kind, name) for kind, name in seen] or \
            [(module_name, "?", "?")]
    return found


def _cmd_info(args) -> int:
    import drjit as dr
    import mitsuba as mi

    from . import __version__
    from ._env import cuda_usable, llvm_version
    llvm = llvm_version()
    print(f"mi-hypertex {__version__}")
    print(f"python      {sys.version.split()[0]}")
    print(f"mitsuba     {mi.__version__}")
    print(f"drjit       {dr.__version__}")
    print(f"LLVM        {'.'.join(map(str, llvm)) if llvm[0] >= 0 else 'not found'}")
    print(f"CUDA        {'usable' if cuda_usable() else 'not usable'}")
    print(f"variant     {mi.variant()}")
    print("plugins:")
    for module, kind, name in registered_plugins():
        print(f"  {name:24s} {kind:12s} (mi_hypertex.plugins.{module})")
    return 0


# -------------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--variant", help=f"Mitsuba variant (default: ${VARIANT_ENV}, "
                        "else cuda_ad_rgb with a GPU, else llvm_ad_rgb)")
    common.add_argument("--debug", action="store_true", help="show tracebacks on errors")

    parser = argparse.ArgumentParser(prog=PROG, description="Hypertextures for Mitsuba 3.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("render", parents=[common], help="render a scene to EXR and PNG",
                       description="Render SCENE.xml into OUT.exr and a tonemapped OUT.png.")
    p.add_argument("scene", metavar="SCENE.xml")
    p.add_argument("-o", "--output", metavar="OUT.exr",
                   help="output EXR (default: out/<scene name>.exr)")
    p.add_argument("--spp", type=_positive, help="samples per pixel (default: the scene's)")
    p.add_argument("--res", type=_resolution, metavar="WxH", help="film size; the scene "
                   "must declare the defaults resx and resy and use them as film size")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    add_define(p)
    p.add_argument("--passes", type=_positive, default=1,
                   help="split the samples over K renders (less memory, progress bar)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_render)

    p = sub.add_parser("info", parents=[common], help="versions, LLVM, variant, plugins")
    p.set_defaults(func=_cmd_info)

    import importlib

    from . import commands
    for name in commands.COMMANDS:
        importlib.import_module(f"{commands.__name__}.{name}").add_parser(sub, common)
    return parser


def _error(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse has printed its message (exit 2) or help (0)
        return int(e.code or 0)
    try:
        if args.variant:
            os.environ[VARIANT_ENV] = args.variant
        from . import ensure_started
        ensure_started(args.variant)
        return args.func(args)
    except (SceneError, CLIError, ImportError, ValueError, TypeError, OSError,
            RuntimeError) as e:
        if args.debug:
            raise
        message = clean_message(e)
        ours = isinstance(e, (SceneError, CLIError)) or "mi_hypertex" in message
        return _error(message + ("" if ours else " (--debug shows where)"))
    except KeyboardInterrupt:
        return _error("interrupted")


if __name__ == "__main__":
    # `python -m mi_hypertex.cli`: run the package's module, not this __main__ copy, so
    # that CLIError raised by mi_hypertex.commands is the class main() catches.
    from mi_hypertex.cli import main as _main
    sys.exit(_main())
