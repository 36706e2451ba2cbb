"""Render every scene of the README's gallery into docs/img/ (PNG) and out/ (EXR).

    .venv/bin/python examples/gallery.py [--quick] [scene ...]

Each scene is rendered at its own defaults unless listed in GALLERY with overrides; the
README shows the pictures with these commands.
"""

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: scene -> extra `mi-hypertex render` arguments for the gallery picture
GALLERY = {
    "fur_ball": ["--spp", "64"],
    "box_discontinuity": ["--spp", "24"],
    "teapot_disintegration": ["--spp", "16"],
    "bumpy_ball": ["--spp", "128"],
    "teapot_holes": ["--spp", "128"],
    "rock": ["--spp", "128"],
    "fireball": ["--res", "128x128", "--spp", "32"],
    "campfire": ["--res", "128x166", "--spp", "24"],

    "cotton_torus": ["--spp", "32"],
    "skin_ground": ["--spp", "24"],
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="*", default=list(GALLERY))
    ap.add_argument("--quick", action="store_true", help="4 spp, for a smoke run")
    args = ap.parse_args(argv)
    exe = str(Path(sys.executable).with_name("mi-hypertex"))
    for name in args.scenes:
        extra = ["--spp", "4"] if args.quick else GALLERY.get(name, [])
        out = ROOT / "out" / f"{name}.exr"
        cmd = [exe, "render", str(ROOT / "scenes" / f"{name}.xml"), "-o", str(out), *extra]
        print(" ".join(cmd[1:]), flush=True)
        subprocess.run(cmd, check=True)
        png = out.with_suffix(".png")
        target = ROOT / "docs" / "img" / png.name
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(png.read_bytes())


if __name__ == "__main__":
    main()
