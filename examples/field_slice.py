"""W on the plane z = 0 of the Fig. 3 box, closest projection beside smooth projection.

    .venv/bin/python examples/field_slice.py [out.png]

Reads the two media of scenes/box_discontinuity.xml, evaluates their fields (the very
code the renders use) on a grid, and writes a false-colour picture: W < 0 grey, W = 0
black contour, W > 0 from blue (boundary) to yellow (skeleton).  The seam of the closest
projection on the plane through the joint is the paper's Fig. 3 (middle); the smoothed
projection removes it (right).
"""

import sys

import drjit as dr
import mitsuba as mi
import numpy as np

import mi_hypertex


def slice_w(medium, lo, hi, n=360):
    x = np.linspace(lo[0], hi[0], n)
    y = np.linspace(hi[1], lo[1], n)
    xx, yy = np.meshgrid(x, y)
    p = mi.Point3f(xx.ravel().astype(np.float32), yy.ravel().astype(np.float32),
                   np.zeros(xx.size, dtype=np.float32))
    return np.array(medium.field.w(p)).reshape(n, n)


def colour(w):
    t = np.clip(w, 0, 1)[..., None]
    rgb = (1 - t) * np.array([0.1, 0.2, 0.7]) + t * np.array([1.0, 0.85, 0.2])
    rgb = np.where(w[..., None] > 0, rgb, 0.55)
    edge = np.abs(w) < 0.01
    rgb[edge] = 0.0
    return (np.clip(rgb, 0, 1) * 255).astype(np.uint8)


def main(out="docs/img/box_discontinuity_slice.png"):
    scene = mi_hypertex.load_file("scenes/box_discontinuity.xml", {"spp": "1"})
    media = [s.interior_medium() for s in scene.shapes() if s.interior_medium() is not None]
    media.sort(key=lambda m: m.bbox_arrays[0][0])   # left to right, as in the scene
    tiles = []
    for m in media:
        lo, hi = m.bbox_arrays
        tiles.append(colour(slice_w(m, lo, hi)))
    gap = np.full((tiles[0].shape[0], 8, 3), 255, np.uint8)
    import imageio.v3 as iio
    iio.imwrite(out, np.concatenate([tiles[0], gap, tiles[1]], axis=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:])
