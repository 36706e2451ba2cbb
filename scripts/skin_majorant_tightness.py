"""Tightness of the majorant grid of a texel skin (scenes/cotton_torus.xml by default):
mean σt / mean μ̄ over the grid's box, for the grid and for the global majorant (density),
from ``verify_majorant``'s dense samples (which also check the grid is a majorant).

    python scripts/skin_majorant_tightness.py [scene.xml] [--res 16 32 64] [--n 16]
"""

import argparse
import time

import mi_hypertex  # noqa: F401  (variant, plugins)
import mitsuba as mi

from mi_hypertex.field.majorant import verify_majorant


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default="scenes/cotton_torus.xml")
    ap.add_argument("--res", type=int, nargs="+", default=[16, 32, 64])
    ap.add_argument("--n", type=int, default=16, help="samples per cell")
    args = ap.parse_args()
    scene = mi.load_file(args.scene, resx=16, resy=12, spp=1)
    medium = next(s.interior_medium() for s in scene.shapes()
                  if s.interior_medium() is not None)
    density = float(medium.density[0])
    for res in args.res:
        medium.majorant_resolution = res
        t = time.time()
        grid = medium.majorant_grid()
        t = time.time() - t
        c = verify_majorant(medium, grid, n=args.n, seed=0)
        glob = c.mean_sigma_t / density
        print(f"res {res:3d}: valid {c.valid}, max σt/μ̄ {c.max_ratio:.4f}, tightness grid "
              f"{c.tightness:.3f} / global {glob:.3f} = {c.tightness / glob:.2f}x, "
              f"build {t:.2f} s (k = {grid.subdivision})")


if __name__ == "__main__":
    main()
