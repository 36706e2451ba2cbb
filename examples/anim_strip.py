"""A film strip of an animated scene: a few frames of its timeline side by side.

    .venv/bin/python examples/anim_strip.py teapot_disintegration 2:34:8
    .venv/bin/python examples/anim_strip.py teapot_morph 4:32:7 --out docs/img/anim_teapot_morph.png

Renders the frames with `mi-hypertex animate` (into out/<scene>_strip/, resumable) at a
small size, then joins their PNGs into one image (default docs/img/anim_<scene>.png).
"""

import argparse
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", help="a scene of scenes/ with a timeline beside it")
    ap.add_argument("frames", help="A:B:STEP, e.g. 2:34:8")
    ap.add_argument("--res", default="144x96")
    ap.add_argument("--spp", default="12")
    ap.add_argument("--out", help="strip PNG (default docs/img/anim_<scene>.png)")
    args = ap.parse_args(argv)
    folder = ROOT / "out" / f"{args.scene}_strip"
    subprocess.run([sys.executable, "-m", "mi_hypertex.cli", "animate",
                    str(ROOT / "scenes" / f"{args.scene}.xml"), "--frames", args.frames,
                    "--res", args.res, "--spp", args.spp, "--no-video", "-o", str(folder)],
                   check=True)
    a, b, step = (int(x) for x in args.frames.split(":"))
    frames = [iio.imread(folder / f"frame_{f:04d}.png")[..., :3] for f in range(a, b, step)]
    gap = np.full((frames[0].shape[0], 2, 3), 255, np.uint8)
    strip = np.concatenate([x for f in frames for x in (f, gap)][:-1], axis=1)
    out = Path(args.out) if args.out else ROOT / "docs" / "img" / f"anim_{args.scene}.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(out, strip)
    print(f"wrote {out} ({len(frames)} frames)")


if __name__ == "__main__":
    main()
