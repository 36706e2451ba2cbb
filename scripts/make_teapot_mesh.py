"""A closed, watertight Utah teapot (and a skeleton inside it) from Newell's Bezier patches.

Paper Fig. 1 perturbs a Utah teapot around a skeleton S lying inside it.  Newell's 1975
data set (32 bicubic Bezier patches: rim, body, handle, spout, lid and bottom; public
domain, embedded below) is *not* a solid: the handle and the spout are open tubes that
pierce the body, the spout tip is an open hole, there is a gap between the lid and the rim,
and no two patch groups share vertices.  :func:`build_teapot` turns it into a closed,
manifold, outward-oriented triangle mesh of genus 1:

1. every patch is tessellated (outward normals) and the open ends are capped: a fan over
   each tube end buried in the body (two for the handle, one at the spout base), one over
   the spout's end ring, and an annulus closing the lid/rim gap.  The capped soup still
   self-intersects (tube ends inside the body, body inside the tubes): not a mesh yet;
2. the solid is the union ``{x : w(x) > 1/2}`` of the soup's generalised winding number
   ``w`` (sum of signed solid angles, Van Oosterom & Strackee 1983), evaluated on a coarse
   grid and, exactly, at the fine grid points near the surface (the rest are interpolated;
   far patches enter through coarser tessellations of themselves);
3. the field ``sign(w - 1/2) * min(distance to the surface, ...)`` (a signed distance,
   sub-voxel accurate) is contoured by marching cubes (scikit-image, imported lazily), the
   largest component is kept, the triangles are evened out by tangential relaxation with
   re-projection onto the field's zero set (no shrinking), and the orientation is fixed.

Details finer than the grid would come out as spurious tunnels, so the shape is simplified
there (the extra solids join exactly, as extra winding number): the slot between the lid
and the rim is filled up to 0.04 under the rim's top (a shallow dent of the seam remains),
and the spout tip's thin curled lip (patches 18, 19) is replaced by a low dome on the
spout's end ring.

Coordinates of everything this module returns or writes (``teapot.ply``,
``teapot_skeleton.obj``): Mitsuba's **Y-up** convention, Newell's ``(x, y, z)`` (z up)
maps to ``scale * (x, z, -y)`` with ``scale = 0.5``: the lid points +Y, the spout +X, the
handle -X, the **base lies on y = 0** and the body's axis is the Y axis.  The bounding box
is about ``[-1.5, 1.65] x [0, 1.575] x [-1, 1]`` (height 1.575).

``.venv/bin/python scripts/make_teapot_mesh.py --out scenes/meshes`` rewrites the shipped files
(about 50k faces, under a minute on two cores; scipy, a dependency of scikit-image, gives
the k-d tree).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

import numpy as np
import trimesh

# Newell's teapot, public domain: 290 control points (z up) and 32 patches of 16 indices
# (4 x 4, row-major: row i runs along the patch's u, column j along v).
_NEWELL_VERTICES = (
    (1.4, 0, 2.4), (1.4, -0.784, 2.4), (0.784, -1.4, 2.4), (0, -1.4, 2.4),
    (1.3375, 0, 2.53125), (1.3375, -0.749, 2.53125), (0.749, -1.3375, 2.53125),
    (0, -1.3375, 2.53125), (1.4375, 0, 2.53125), (1.4375, -0.805, 2.53125),
    (0.805, -1.4375, 2.53125), (0, -1.4375, 2.53125), (1.5, 0, 2.4), (1.5, -0.84, 2.4),
    (0.84, -1.5, 2.4), (0, -1.5, 2.4), (-0.784, -1.4, 2.4), (-1.4, -0.784, 2.4),
    (-1.4, 0, 2.4), (-0.749, -1.3375, 2.53125), (-1.3375, -0.749, 2.53125),
    (-1.3375, 0, 2.53125), (-0.805, -1.4375, 2.53125), (-1.4375, -0.805, 2.53125),
    (-1.4375, 0, 2.53125), (-0.84, -1.5, 2.4), (-1.5, -0.84, 2.4), (-1.5, 0, 2.4),
    (-1.4, 0.784, 2.4), (-0.784, 1.4, 2.4), (0, 1.4, 2.4), (-1.3375, 0.749, 2.53125),
    (-0.749, 1.3375, 2.53125), (0, 1.3375, 2.53125), (-1.4375, 0.805, 2.53125),
    (-0.805, 1.4375, 2.53125), (0, 1.4375, 2.53125), (-1.5, 0.84, 2.4), (-0.84, 1.5, 2.4),
    (0, 1.5, 2.4), (0.784, 1.4, 2.4), (1.4, 0.784, 2.4), (0.749, 1.3375, 2.53125),
    (1.3375, 0.749, 2.53125), (0.805, 1.4375, 2.53125), (1.4375, 0.805, 2.53125),
    (0.84, 1.5, 2.4), (1.5, 0.84, 2.4), (1.75, 0, 1.875), (1.75, -0.98, 1.875),
    (0.98, -1.75, 1.875), (0, -1.75, 1.875), (2, 0, 1.35), (2, -1.12, 1.35), (1.12, -2, 1.35),
    (0, -2, 1.35), (2, 0, 0.9), (2, -1.12, 0.9), (1.12, -2, 0.9), (0, -2, 0.9),
    (-0.98, -1.75, 1.875), (-1.75, -0.98, 1.875), (-1.75, 0, 1.875), (-1.12, -2, 1.35),
    (-2, -1.12, 1.35), (-2, 0, 1.35), (-1.12, -2, 0.9), (-2, -1.12, 0.9), (-2, 0, 0.9),
    (-1.75, 0.98, 1.875), (-0.98, 1.75, 1.875), (0, 1.75, 1.875), (-2, 1.12, 1.35),
    (-1.12, 2, 1.35), (0, 2, 1.35), (-2, 1.12, 0.9), (-1.12, 2, 0.9), (0, 2, 0.9),
    (0.98, 1.75, 1.875), (1.75, 0.98, 1.875), (1.12, 2, 1.35), (2, 1.12, 1.35), (1.12, 2, 0.9),
    (2, 1.12, 0.9), (2, 0, 0.45), (2, -1.12, 0.45), (1.12, -2, 0.45), (0, -2, 0.45),
    (1.5, 0, 0.225), (1.5, -0.84, 0.225), (0.84, -1.5, 0.225), (0, -1.5, 0.225),
    (1.5, 0, 0.15), (1.5, -0.84, 0.15), (0.84, -1.5, 0.15), (0, -1.5, 0.15), (-1.12, -2, 0.45),
    (-2, -1.12, 0.45), (-2, 0, 0.45), (-0.84, -1.5, 0.225), (-1.5, -0.84, 0.225),
    (-1.5, 0, 0.225), (-0.84, -1.5, 0.15), (-1.5, -0.84, 0.15), (-1.5, 0, 0.15),
    (-2, 1.12, 0.45), (-1.12, 2, 0.45), (0, 2, 0.45), (-1.5, 0.84, 0.225), (-0.84, 1.5, 0.225),
    (0, 1.5, 0.225), (-1.5, 0.84, 0.15), (-0.84, 1.5, 0.15), (0, 1.5, 0.15), (1.12, 2, 0.45),
    (2, 1.12, 0.45), (0.84, 1.5, 0.225), (1.5, 0.84, 0.225), (0.84, 1.5, 0.15),
    (1.5, 0.84, 0.15), (-1.6, 0, 2.025), (-1.6, -0.3, 2.025), (-1.5, -0.3, 2.25),
    (-1.5, 0, 2.25), (-2.3, 0, 2.025), (-2.3, -0.3, 2.025), (-2.5, -0.3, 2.25),
    (-2.5, 0, 2.25), (-2.7, 0, 2.025), (-2.7, -0.3, 2.025), (-3, -0.3, 2.25), (-3, 0, 2.25),
    (-2.7, 0, 1.8), (-2.7, -0.3, 1.8), (-3, -0.3, 1.8), (-3, 0, 1.8), (-1.5, 0.3, 2.25),
    (-1.6, 0.3, 2.025), (-2.5, 0.3, 2.25), (-2.3, 0.3, 2.025), (-3, 0.3, 2.25),
    (-2.7, 0.3, 2.025), (-3, 0.3, 1.8), (-2.7, 0.3, 1.8), (-2.7, 0, 1.575),
    (-2.7, -0.3, 1.575), (-3, -0.3, 1.35), (-3, 0, 1.35), (-2.5, 0, 1.125),
    (-2.5, -0.3, 1.125), (-2.65, -0.3, 0.9375), (-2.65, 0, 0.9375), (-2, -0.3, 0.9),
    (-1.9, -0.3, 0.6), (-1.9, 0, 0.6), (-3, 0.3, 1.35), (-2.7, 0.3, 1.575),
    (-2.65, 0.3, 0.9375), (-2.5, 0.3, 1.125), (-1.9, 0.3, 0.6), (-2, 0.3, 0.9),
    (1.7, 0, 1.425), (1.7, -0.66, 1.425), (1.7, -0.66, 0.6), (1.7, 0, 0.6), (2.6, 0, 1.425),
    (2.6, -0.66, 1.425), (3.1, -0.66, 0.825), (3.1, 0, 0.825), (2.3, 0, 2.1),
    (2.3, -0.25, 2.1), (2.4, -0.25, 2.025), (2.4, 0, 2.025), (2.7, 0, 2.4), (2.7, -0.25, 2.4),
    (3.3, -0.25, 2.4), (3.3, 0, 2.4), (1.7, 0.66, 0.6), (1.7, 0.66, 1.425), (3.1, 0.66, 0.825),
    (2.6, 0.66, 1.425), (2.4, 0.25, 2.025), (2.3, 0.25, 2.1), (3.3, 0.25, 2.4),
    (2.7, 0.25, 2.4), (2.8, 0, 2.475), (2.8, -0.25, 2.475), (3.525, -0.25, 2.49375),
    (3.525, 0, 2.49375), (2.9, 0, 2.475), (2.9, -0.15, 2.475), (3.45, -0.15, 2.5125),
    (3.45, 0, 2.5125), (2.8, 0, 2.4), (2.8, -0.15, 2.4), (3.2, -0.15, 2.4), (3.2, 0, 2.4),
    (3.525, 0.25, 2.49375), (2.8, 0.25, 2.475), (3.45, 0.15, 2.5125), (2.9, 0.15, 2.475),
    (3.2, 0.15, 2.4), (2.8, 0.15, 2.4), (0, 0, 3.15), (0.8, 0, 3.15), (0.8, -0.45, 3.15),
    (0.45, -0.8, 3.15), (0, -0.8, 3.15), (0, 0, 2.85), (0.2, 0, 2.7), (0.2, -0.112, 2.7),
    (0.112, -0.2, 2.7), (0, -0.2, 2.7), (-0.45, -0.8, 3.15), (-0.8, -0.45, 3.15),
    (-0.8, 0, 3.15), (-0.112, -0.2, 2.7), (-0.2, -0.112, 2.7), (-0.2, 0, 2.7),
    (-0.8, 0.45, 3.15), (-0.45, 0.8, 3.15), (0, 0.8, 3.15), (-0.2, 0.112, 2.7),
    (-0.112, 0.2, 2.7), (0, 0.2, 2.7), (0.45, 0.8, 3.15), (0.8, 0.45, 3.15), (0.112, 0.2, 2.7),
    (0.2, 0.112, 2.7), (0.4, 0, 2.55), (0.4, -0.224, 2.55), (0.224, -0.4, 2.55),
    (0, -0.4, 2.55), (1.3, 0, 2.55), (1.3, -0.728, 2.55), (0.728, -1.3, 2.55), (0, -1.3, 2.55),
    (1.3, 0, 2.4), (1.3, -0.728, 2.4), (0.728, -1.3, 2.4), (0, -1.3, 2.4),
    (-0.224, -0.4, 2.55), (-0.4, -0.224, 2.55), (-0.4, 0, 2.55), (-0.728, -1.3, 2.55),
    (-1.3, -0.728, 2.55), (-1.3, 0, 2.55), (-0.728, -1.3, 2.4), (-1.3, -0.728, 2.4),
    (-1.3, 0, 2.4), (-0.4, 0.224, 2.55), (-0.224, 0.4, 2.55), (0, 0.4, 2.55),
    (-1.3, 0.728, 2.55), (-0.728, 1.3, 2.55), (0, 1.3, 2.55), (-1.3, 0.728, 2.4),
    (-0.728, 1.3, 2.4), (0, 1.3, 2.4), (0.224, 0.4, 2.55), (0.4, 0.224, 2.55),
    (0.728, 1.3, 2.55), (1.3, 0.728, 2.55), (0.728, 1.3, 2.4), (1.3, 0.728, 2.4), (0, 0, 0),
    (1.425, 0, 0), (1.425, 0.798, 0), (0.798, 1.425, 0), (0, 1.425, 0), (1.5, 0, 0.075),
    (1.5, 0.84, 0.075), (0.84, 1.5, 0.075), (0, 1.5, 0.075), (-0.798, 1.425, 0),
    (-1.425, 0.798, 0), (-1.425, 0, 0), (-0.84, 1.5, 0.075), (-1.5, 0.84, 0.075),
    (-1.5, 0, 0.075), (-1.425, -0.798, 0), (-0.798, -1.425, 0), (0, -1.425, 0),
    (-1.5, -0.84, 0.075), (-0.84, -1.5, 0.075), (0, -1.5, 0.075), (0.798, -1.425, 0),
    (1.425, -0.798, 0), (0.84, -1.5, 0.075), (1.5, -0.84, 0.075),
)
_NEWELL_PATCHES = (
    (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
    (3, 16, 17, 18, 7, 19, 20, 21, 11, 22, 23, 24, 15, 25, 26, 27),
    (18, 28, 29, 30, 21, 31, 32, 33, 24, 34, 35, 36, 27, 37, 38, 39),
    (30, 40, 41, 0, 33, 42, 43, 4, 36, 44, 45, 8, 39, 46, 47, 12),
    (12, 13, 14, 15, 48, 49, 50, 51, 52, 53, 54, 55, 56, 57, 58, 59),
    (15, 25, 26, 27, 51, 60, 61, 62, 55, 63, 64, 65, 59, 66, 67, 68),
    (27, 37, 38, 39, 62, 69, 70, 71, 65, 72, 73, 74, 68, 75, 76, 77),
    (39, 46, 47, 12, 71, 78, 79, 48, 74, 80, 81, 52, 77, 82, 83, 56),
    (56, 57, 58, 59, 84, 85, 86, 87, 88, 89, 90, 91, 92, 93, 94, 95),
    (59, 66, 67, 68, 87, 96, 97, 98, 91, 99, 100, 101, 95, 102, 103, 104),
    (68, 75, 76, 77, 98, 105, 106, 107, 101, 108, 109, 110, 104, 111, 112, 113),
    (77, 82, 83, 56, 107, 114, 115, 84, 110, 116, 117, 88, 113, 118, 119, 92),
    (120, 121, 122, 123, 124, 125, 126, 127, 128, 129, 130, 131, 132, 133, 134, 135),
    (123, 136, 137, 120, 127, 138, 139, 124, 131, 140, 141, 128, 135, 142, 143, 132),
    (132, 133, 134, 135, 144, 145, 146, 147, 148, 149, 150, 151, 68, 152, 153, 154),
    (135, 142, 143, 132, 147, 155, 156, 144, 151, 157, 158, 148, 154, 159, 160, 68),
    (161, 162, 163, 164, 165, 166, 167, 168, 169, 170, 171, 172, 173, 174, 175, 176),
    (164, 177, 178, 161, 168, 179, 180, 165, 172, 181, 182, 169, 176, 183, 184, 173),
    (173, 174, 175, 176, 185, 186, 187, 188, 189, 190, 191, 192, 193, 194, 195, 196),
    (176, 183, 184, 173, 188, 197, 198, 185, 192, 199, 200, 189, 196, 201, 202, 193),
    (203, 203, 203, 203, 204, 205, 206, 207, 208, 208, 208, 208, 209, 210, 211, 212),
    (203, 203, 203, 203, 207, 213, 214, 215, 208, 208, 208, 208, 212, 216, 217, 218),
    (203, 203, 203, 203, 215, 219, 220, 221, 208, 208, 208, 208, 218, 222, 223, 224),
    (203, 203, 203, 203, 221, 225, 226, 204, 208, 208, 208, 208, 224, 227, 228, 209),
    (209, 210, 211, 212, 229, 230, 231, 232, 233, 234, 235, 236, 237, 238, 239, 240),
    (212, 216, 217, 218, 232, 241, 242, 243, 236, 244, 245, 246, 240, 247, 248, 249),
    (218, 222, 223, 224, 243, 250, 251, 252, 246, 253, 254, 255, 249, 256, 257, 258),
    (224, 227, 228, 209, 252, 259, 260, 229, 255, 261, 262, 233, 258, 263, 264, 237),
    (265, 265, 265, 265, 266, 267, 268, 269, 270, 271, 272, 273, 92, 119, 118, 113),
    (265, 265, 265, 265, 269, 274, 275, 276, 273, 277, 278, 279, 113, 112, 111, 104),
    (265, 265, 265, 265, 276, 280, 281, 282, 279, 283, 284, 285, 104, 103, 102, 95),
    (265, 265, 265, 265, 282, 286, 287, 266, 285, 288, 289, 270, 95, 94, 93, 92),
)

#: Patch indices of the parts of the teapot, in the embedded data's order.
PATCH_GROUPS = {
    "rim": tuple(range(0, 4)),
    "body": tuple(range(4, 12)),
    "handle": tuple(range(12, 16)),
    "spout": tuple(range(16, 20)),
    "lid": tuple(range(20, 28)),
    "bottom": tuple(range(28, 32)),
}

#: The patches that bound the solid: all but the spout tip's lip (18, 19), a curl about
#: 0.07 thick and high that no affordable grid resolves (it came out as spurious tunnels);
#: the spout's end ring is closed by a low dome instead (:data:`_MOUTH`).
SOLID_PATCHES = tuple(i for i in range(32) if i not in (18, 19))

#: Newell units -> output units.
DEFAULT_SCALE = 0.5

_FINE = 18      # segments per patch side of the finest tessellation (used near a point)
_BLOCKS = 3     # a patch is split into _BLOCKS x _BLOCKS blocks for the level choice
_MID = 2        # segments per block side of the middle level
_FAR = 3        # segments per patch side of the far level


# --------------------------------------------------------------------------- patches

def newell_control_points(path: str | os.PathLike | None = None) -> np.ndarray:
    """The Bezier control points, ``(32, 4, 4, 3)``, Newell's frame (z up).

    ``path`` optionally names a JSON file ``{"vertices": [[x, y, z], ...],
    "patches": [[16 indices], ...]}`` to use instead of the embedded data (with the
    same 32 patches in the same order: :data:`PATCH_GROUPS` and the caps rely on it).
    """
    if path is None:
        verts, patches = _NEWELL_VERTICES, _NEWELL_PATCHES
    else:
        with open(path, "r", encoding="utf-8") as f:
            data = json.load(f)
        verts, patches = data["vertices"], data["patches"]
    v = np.asarray(verts, dtype=np.float64)
    p = np.asarray(patches, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or p.ndim != 2 or p.shape[1] != 16:
        raise ValueError("teapot data: expected (N, 3) vertices and (M, 16) patch indices")
    return v[p].reshape(-1, 4, 4, 3)


def _bernstein(t):
    t = np.asarray(t, dtype=np.float64)
    s = 1.0 - t
    return np.stack([s * s * s, 3.0 * t * s * s, 3.0 * t * t * s, t * t * t], axis=-1)


def _bernstein_d(t):
    t = np.asarray(t, dtype=np.float64)
    s = 1.0 - t
    return np.stack([-3.0 * s * s, 3.0 * s * s - 6.0 * t * s, 6.0 * t * s - 3.0 * t * t,
                     3.0 * t * t], axis=-1)


def eval_patch(ctrl: np.ndarray, u, v, derivatives: bool = False):
    """Points ``(len(u), len(v), 3)`` of one bicubic patch ``ctrl (4, 4, 3)`` on the
    tensor grid ``u x v`` (and the partial derivatives if asked)."""
    bu, bv = _bernstein(u), _bernstein(v)
    x = np.einsum("ai,bj,ijk->abk", bu, bv, ctrl)
    if not derivatives:
        return x
    xu = np.einsum("ai,bj,ijk->abk", _bernstein_d(u), bv, ctrl)
    xv = np.einsum("ai,bj,ijk->abk", bu, _bernstein_d(v), ctrl)
    return x, xu, xv


def _grid_triangles(x: np.ndarray, flip: bool) -> np.ndarray:
    """Two triangles per cell of a point grid ``(nu, nv, 3)`` -> ``(T, 3, 3)``; the
    normal is ``x_u x x_v``, or its opposite when ``flip``."""
    a, b = x[:-1, :-1], x[1:, :-1]
    c, d = x[1:, 1:], x[:-1, 1:]
    if flip:
        t1, t2 = np.stack([a, c, b], -2), np.stack([a, d, c], -2)
    else:
        t1, t2 = np.stack([a, b, c], -2), np.stack([a, c, d], -2)
    return np.concatenate([t1.reshape(-1, 3, 3), t2.reshape(-1, 3, 3)])


def _params(lo: int, hi: int, n: int) -> np.ndarray:
    # exact rationals k / n, so that nested tessellations share their vertices bit for bit
    return np.arange(lo, hi + 1, dtype=np.float64) / n


def _orientation_flip(ctrl: np.ndarray) -> bool:
    """True when ``x_u x x_v`` points *into* the teapot (it does for Newell's data):
    decided by the sign of the volume the patches enclose (as seen from the origin, the
    base's centre; the body dominates)."""
    tris = np.concatenate([_grid_triangles(eval_patch(c, _params(0, 8, 8), _params(0, 8, 8)),
                                           False) for c in ctrl])
    vol = np.einsum("ij,ij->i", tris[:, 0], np.cross(tris[:, 1], tris[:, 2])).sum() / 6.0
    return vol < 0.0


def _caps(ctrl: np.ndarray, n: int) -> np.ndarray:
    """Triangles closing the soup's holes (outward oriented), ``(T, 3, 3)``.

    Fans over the tube ends buried in the body (handle: patches 12/13 at u = 0 and 14/15
    at u = 1; spout base: 16/17 at u = 0) with normals towards the body's axis; a fan over
    the spout's end ring (16/17 at u = 1, under the mouth dome) and the annulus between the
    lid's edge (24-27 at u = 1) and the rim's inner edge (0-3 at u = 0), both facing +z.
    """
    v = _params(0, n, n)
    out = []

    def orient(tris, direction):
        nrm = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
        wrong = np.einsum("ij,ij->i", nrm, direction) < 0.0
        tris[wrong] = tris[wrong][:, [0, 2, 1]]
        return tris

    def fan(rings, inward):
        seg = np.concatenate([np.linalg.norm(np.diff(r, axis=0), axis=1) for r in rings])
        mids = np.concatenate([0.5 * (r[1:] + r[:-1]) for r in rings])
        centre = (mids * seg[:, None]).sum(0) / seg.sum()
        tris = np.concatenate([np.stack([np.broadcast_to(centre, r[:-1].shape), r[:-1], r[1:]],
                                        axis=1) for r in rings])
        if inward:   # towards the body's axis (x = y = 0) at the cap's height
            direction = np.array([-centre[0], -centre[1], 0.0])
        else:
            direction = np.array([0.0, 0.0, 1.0])
        return orient(tris, np.broadcast_to(direction, (len(tris), 3)))

    def ring(p, u):
        return eval_patch(ctrl[p], np.array([u]), v)[0]

    out.append(fan([ring(12, 0.0), ring(13, 0.0)], True))
    out.append(fan([ring(14, 1.0), ring(15, 1.0)], True))
    out.append(fan([ring(16, 0.0), ring(17, 0.0)], True))
    out.append(fan([ring(16, 1.0), ring(17, 1.0)], False))
    for k in range(4):
        inner, outer = ring(24 + k, 1.0), ring(k, 0.0)
        strip = np.stack([inner, outer], axis=0)          # (2, n+1, 3)
        tris = _grid_triangles(strip, False)
        out.append(orient(tris, np.broadcast_to([0.0, 0.0, 1.0], (len(tris), 3))))
    return np.concatenate(out)


#: The ring that fills the lid/rim groove: ``(r0, r1, z0, z1)`` in Newell units.
_GROOVE = (1.2, 1.43, 2.3, 2.46)


def _groove_filler(n: int = 192) -> np.ndarray:
    """The surface of a closed ring (rectangular profile ``[r0, r1] x [z0, z1]`` of
    ``_GROOVE`` revolved about the z axis, outward oriented, ``(T, 3, 3)``).

    Joined to the solid, it fills the narrow groove between the lid and the rim up to
    ``z1`` (the rim's top is at 2.5): a slot one or two grid cells wide cannot be contoured
    without spurious bridges (tunnels), so only a shallow dent of the seam remains."""
    r0, r1, z0, z1 = _GROOVE
    prof = np.array([(r0, z0), (r1, z0), (r1, z1), (r0, z1), (r0, z0)])
    t = 2.0 * np.pi * np.arange(n + 1) / n
    ring = np.stack([prof[:, None, 0] * np.cos(t), prof[:, None, 0] * np.sin(t),
                     np.broadcast_to(prof[:, None, 1], (len(prof), n + 1))], axis=-1)
    tris = _grid_triangles(ring, False)
    vol = np.einsum("ij,ij->i", tris[:, 0], np.cross(tris[:, 1], tris[:, 2])).sum()
    return tris[:, [0, 2, 1]] if vol < 0 else tris


#: The upper half of this ellipsoid (centre, semi-axes; Newell units) closes the spout:
#: a low dome on its end ring (the ring spans x 2.7..3.3, y -0.1875..0.1875 at z = 2.4
#: and lies on or just outside the dome's base).
_MOUTH = ((3.0, 0.0, 2.4), (0.3, 0.1875, 0.1))


def _mouth_samples(spacing: float):
    """Points and outward normals on the mouth ellipsoid's upper half."""
    c, r = (np.asarray(a) for a in _MOUTH)
    n_t = max(8, int(np.ceil(2.0 * np.pi * r.max() / spacing)))
    n_p = max(4, int(np.ceil(0.5 * np.pi * r.max() / spacing)))
    t = 2.0 * np.pi * (np.arange(n_t) + 0.5) / n_t
    ph = 0.5 * np.pi * (np.arange(n_p) + 0.5) / n_p          # polar angle from +z
    t, ph = np.meshgrid(t, ph, indexing="ij")
    u = np.stack([np.sin(ph) * np.cos(t), np.sin(ph) * np.sin(t), np.cos(ph)], -1)
    pts = c + u * r
    nrm = u / r
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    return pts.reshape(-1, 3), nrm.reshape(-1, 3)


def _in_fillers(p: np.ndarray) -> np.ndarray:
    """Winding number of the fillers (groove ring + mouth dome), exactly: each adds 1
    inside itself."""
    r0, r1, z0, z1 = _GROOVE
    r = np.hypot(p[:, 0], p[:, 1])
    ring = (r > r0) & (r < r1) & (p[:, 2] > z0) & (p[:, 2] < z1)
    c, rad = (np.asarray(a) for a in _MOUTH)
    mouth = ((((p - c) / rad) ** 2).sum(axis=1) < 1.0) & (p[:, 2] > c[2])
    return ring.astype(np.float64) + mouth.astype(np.float64)


# --------------------------------------------------------------------------- winding number

def _solid_angles(p: np.ndarray, tri: np.ndarray, out: np.ndarray, chunk: int = 1 << 16):
    """``out += sum_t Omega_t(p) / (4 pi)`` for points ``p (P, 3)`` and triangles
    ``tri (T, 3, 3)`` (float32), Van Oosterom-Strackee: ``tan(Omega / 2) = a.(b x c) /
    (|a||b||c| + (a.b)|c| + (a.c)|b| + (b.c)|a|)`` with ``a, b, c`` relative to ``p``."""
    if len(p) == 0 or len(tri) == 0:
        return
    ta, tb, tc = tri[:, 0], tri[:, 1], tri[:, 2]
    step = max(1, chunk // len(tri))
    for s in range(0, len(p), step):
        q = p[s:s + step]
        qx, qy, qz = q[:, 0:1], q[:, 1:2], q[:, 2:3]
        ax, ay, az = ta[:, 0] - qx, ta[:, 1] - qy, ta[:, 2] - qz
        bx, by, bz = tb[:, 0] - qx, tb[:, 1] - qy, tb[:, 2] - qz
        cx, cy, cz = tc[:, 0] - qx, tc[:, 1] - qy, tc[:, 2] - qz
        la = np.sqrt(ax * ax + ay * ay + az * az)
        lb = np.sqrt(bx * bx + by * by + bz * bz)
        lc = np.sqrt(cx * cx + cy * cy + cz * cz)
        det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
        den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
               + (ax * cx + ay * cy + az * cz) * lb + (bx * cx + by * cy + bz * cz) * la)
        out[s:s + step] += np.arctan2(det, den).sum(axis=1, dtype=np.float64) / (2.0 * np.pi)


class _Soup:
    """The capped, outward-oriented triangle soup at three levels of detail.

    Each patch has a far tessellation (``_FAR`` segments a side) and ``_BLOCKS**2``
    blocks with a middle (``_MID``) and a fine (``_FINE / _BLOCKS``) one, all nested so
    that neighbouring pieces at equal level share their vertices.  A point uses a patch's
    far level when it lies farther than ``far`` patch radii from the patch's centre, else
    per block the fine level within ``near`` block radii and the middle level beyond.
    Caps always enter at the fine level; the fillers (:func:`_in_fillers`) exactly.
    """

    def __init__(self, ctrl: np.ndarray, patches=SOLID_PATCHES, far: float = 2.0,
                 near: float = 2.5):
        all_ctrl, ctrl = ctrl, ctrl[list(patches)]
        self.flip = _orientation_flip(ctrl)
        m = _FINE // _BLOCKS
        self.far_tris, self.pc, self.pr = [], [], []
        self.blocks = []   # per patch: list of (centre, radius, mid_tris, fine_tris)
        for c in ctrl:
            fine = eval_patch(c, _params(0, _FINE, _FINE), _params(0, _FINE, _FINE))
            centre = 0.5 * (fine.reshape(-1, 3).min(0) + fine.reshape(-1, 3).max(0))
            self.pc.append(centre)
            self.pr.append(np.linalg.norm(fine.reshape(-1, 3) - centre, axis=1).max())
            self.far_tris.append(self._f32(_grid_triangles(
                eval_patch(c, _params(0, _FAR, _FAR), _params(0, _FAR, _FAR)), self.flip)))
            blocks = []
            for bi in range(_BLOCKS):
                for bj in range(_BLOCKS):
                    sub = fine[bi * m:(bi + 1) * m + 1, bj * m:(bj + 1) * m + 1]
                    bc = 0.5 * (sub.reshape(-1, 3).min(0) + sub.reshape(-1, 3).max(0))
                    br = np.linalg.norm(sub.reshape(-1, 3) - bc, axis=1).max()
                    k = _BLOCKS * _MID
                    mid = eval_patch(c, _params(bi * _MID, (bi + 1) * _MID, k),
                                     _params(bj * _MID, (bj + 1) * _MID, k))
                    blocks.append((bc, br, self._f32(_grid_triangles(mid, self.flip)),
                                   self._f32(_grid_triangles(sub, self.flip))))
            self.blocks.append(blocks)
        self.pc, self.pr = np.array(self.pc), np.array(self.pr)
        self.caps = _caps(all_ctrl, _FINE)
        self.cap_tris = self._f32(self.caps)
        self.filler = _groove_filler()
        self.far, self.near = far, near

    @staticmethod
    def _f32(t):
        return np.ascontiguousarray(t, dtype=np.float32)

    def fine_triangles(self) -> np.ndarray:
        """The whole soup at the fine level (float32), e.g. for brute-force checks."""
        return np.concatenate([b[3] for bl in self.blocks for b in bl]
                              + [self.cap_tris, self._f32(self.filler)])

    def winding(self, pts: np.ndarray, chunk: int = 8192) -> np.ndarray:
        pts = np.asarray(pts, dtype=np.float64)
        w = np.zeros(len(pts))
        for s in range(0, len(pts), chunk):
            p = pts[s:s + chunk]
            p32 = p.astype(np.float32)
            ws = np.zeros(len(p))
            dp = np.linalg.norm(p[:, None, :] - self.pc[None], axis=2)
            for j, blocks in enumerate(self.blocks):
                isfar = dp[:, j] > self.far * self.pr[j]
                idx = np.nonzero(isfar)[0]
                acc = np.zeros(len(idx))
                _solid_angles(p32[idx], self.far_tris[j], acc)
                ws[idx] += acc
                idx = np.nonzero(~isfar)[0]
                if len(idx) == 0:
                    continue
                q = p[idx]
                for bc, br, mid, fine in blocks:
                    isnear = np.linalg.norm(q - bc, axis=1) < self.near * br
                    for sel, tris in ((isnear, fine), (~isnear, mid)):
                        ii = idx[sel]
                        acc = np.zeros(len(ii))
                        _solid_angles(p32[ii], tris, acc)
                        ws[ii] += acc
            _solid_angles(p32, self.cap_tris, ws)
            w[s:s + chunk] = ws + _in_fillers(p)
        return w


# --------------------------------------------------------------------------- distance

def _surface_samples(ctrl: np.ndarray, caps: np.ndarray, spacing: float):
    """Points and unit normals densely covering the patches and the caps."""
    pts, nrm = [], []
    for c in ctrl:
        x = eval_patch(c, np.linspace(0, 1, 33), np.linspace(0, 1, 33))
        lu = np.linalg.norm(np.diff(x, axis=0), axis=2).sum(0).max()
        lv = np.linalg.norm(np.diff(x, axis=1), axis=2).sum(1).max()
        nu = max(2, int(np.ceil(1.5 * lu / spacing)))
        nv = max(2, int(np.ceil(1.5 * lv / spacing)))
        u, v = (np.arange(nu) + 0.5) / nu, (np.arange(nv) + 0.5) / nv
        x, xu, xv = eval_patch(c, u, v, derivatives=True)
        n = np.cross(xu, xv)
        n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-300)
        pts.append(x.reshape(-1, 3))
        nrm.append(n.reshape(-1, 3))
    for a, b, c in caps:
        k = max(2, int(np.ceil(1.5 * max(np.linalg.norm(b - a), np.linalg.norm(c - a),
                                          np.linalg.norm(c - b)) / spacing)))
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        keep = i + j <= k
        s, t = i[keep][:, None] / k, j[keep][:, None] / k
        pts.append(a + s * (b - a) + t * (c - a))
        n = np.cross(b - a, c - a)
        nrm.append(np.broadcast_to(n / max(np.linalg.norm(n), 1e-300), (len(s), 3)))
    return np.concatenate(pts), np.concatenate(nrm)


# --------------------------------------------------------------------------- the mesh

def teapot_transform(scale: float = DEFAULT_SCALE) -> np.ndarray:
    """4x4 matrix from Newell's frame (z up) to the output frame (Y up, base on y = 0)."""
    m = np.zeros((4, 4))
    m[0, 0] = scale      # x -> x
    m[1, 2] = scale      # z -> y
    m[2, 1] = -scale     # y -> -z
    m[3, 3] = 1.0
    return m


def _apply(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ m[:3, :3].T + m[:3, 3]


def teapot_field(resolution: int = 120, data: str | os.PathLike | None = None, log=None):
    """The sampled solid: ``(field, origin, h)``, ``field[i, j, k]`` at Newell point
    ``origin + h * (i, j, k)``, positive inside (a signed distance near the surface)."""
    from scipy.spatial import cKDTree           # scikit-image depends on scipy
    from scipy.ndimage import map_coordinates

    log = log or (lambda msg: None)
    ctrl = newell_control_points(data)
    soup = _Soup(ctrl)
    fine = soup.fine_triangles().astype(np.float64)
    lo_s, hi_s = fine.reshape(-1, 3).min(0), fine.reshape(-1, 3).max(0)
    h = float((hi_s - lo_s).max()) / int(resolution)   # fine cell
    r = 3                                                 # coarse cell = r fine cells
    big = r * h
    band = 2.0 * big                                      # exact winding within this distance
    lo = lo_s - 2.0 * big
    nc = np.ceil((hi_s + 2.0 * big - lo) / big).astype(int) + 1    # coarse points per axis
    nf = r * (nc - 1) + 1
    log(f"h = {h:.4f}, fine grid {tuple(int(n) for n in nf)}, "
        f"coarse grid {tuple(int(n) for n in nc)}")

    # winding number on the coarse grid
    axes_c = [lo[i] + big * np.arange(nc[i]) for i in range(3)]
    pc = np.stack(np.meshgrid(*axes_c, indexing="ij"), -1).reshape(-1, 3)
    wc = soup.winding(pc).reshape(tuple(nc))
    log(f"coarse winding done ({len(pc)} points)")

    # distance to the surface at the fine grid points (k-d tree over dense samples)
    spacing = 0.25 * h
    sp, sn = _surface_samples(ctrl[list(SOLID_PATCHES)],
                              np.concatenate([soup.caps, soup.filler]), spacing)
    mp, mn = _mouth_samples(spacing)
    sp, sn = np.concatenate([sp, mp]), np.concatenate([sn, mn])
    tree = cKDTree(sp)
    axes_f = [lo[i] + h * np.arange(nf[i]) for i in range(3)]
    pf = np.stack(np.meshgrid(*axes_f, indexing="ij"), -1).reshape(-1, 3)
    dist, near = tree.query(pf, distance_upper_bound=band, workers=-1)
    inband = np.isfinite(dist)
    hit = np.nonzero(inband)[0]
    rel = pf[hit] - sp[near[hit]]
    plane = np.abs(np.einsum("ij,ij->i", rel, sn[near[hit]]))
    dist[hit] = np.maximum(plane, dist[hit] - spacing)
    dist[~inband] = band
    log(f"distances done ({len(sp)} samples, {len(hit)} fine points in the band)")

    # winding number at the fine points: exact in the band, interpolated elsewhere
    w = np.empty(len(pf))
    w[hit] = soup.winding(pf[hit])
    rest = np.nonzero(~inband)[0]
    idx = np.stack(np.unravel_index(rest, tuple(nf))).astype(np.float64) / r
    w[rest] = map_coordinates(wc, idx, order=1)
    log("fine winding done")

    inside = w > 0.5
    field = np.where(inside, 1.0, -1.0) * np.minimum(dist, 2.0 * band * np.abs(w - 0.5))
    return field.reshape(tuple(nf)).astype(np.float32), lo, h


def _relax(verts: np.ndarray, faces: np.ndarray, field: np.ndarray, lo: np.ndarray, h: float,
           iterations: int) -> np.ndarray:
    """Even out the marching-cubes triangles without leaving the surface: each iteration
    moves the vertices half-way towards their neighbours' mean *tangentially* (normal =
    the field's gradient), then projects them back onto ``field = 0`` (trilinear, two
    Newton steps of at most half a cell)."""
    from scipy.ndimage import map_coordinates

    grad = np.gradient(field.astype(np.float64), h)

    def sample(arr, p):
        return map_coordinates(arr, ((p - lo) / h).T, order=1, mode="nearest")

    def gradient(p):
        return np.stack([sample(g, p) for g in grad], axis=1)

    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    deg = np.bincount(edges.ravel(), minlength=len(verts)).astype(np.float64)
    v = verts.astype(np.float64).copy()
    for _ in range(iterations):
        acc = np.zeros_like(v)
        np.add.at(acc, edges[:, 0], v[edges[:, 1]])
        np.add.at(acc, edges[:, 1], v[edges[:, 0]])
        step = acc / deg[:, None] - v
        n = gradient(v)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        step -= np.einsum("ij,ij->i", step, n)[:, None] * n
        v += 0.5 * step
        for _ in range(2):
            f, g = sample(field, v), gradient(v)
            d = f[:, None] * g / np.maximum((g * g).sum(axis=1, keepdims=True), 1e-12)
            length = np.linalg.norm(d, axis=1, keepdims=True)
            v -= d * np.minimum(1.0, 0.5 * h / np.maximum(length, 1e-300))
    return v


def build_teapot(resolution: int = 120, smooth_iterations: int = 6,
                 scale: float = DEFAULT_SCALE, data: str | os.PathLike | None = None,
                 verbose: bool = False) -> trimesh.Trimesh:
    """The closed teapot as a watertight, outward-oriented :class:`trimesh.Trimesh`
    of genus 1 (the handle's loop).

    ``resolution`` is the number of marching-cubes cells across the teapot's length
    (spout tip to handle, 6.3 Newell units): 120 gives about 53k faces (genus 1 checked
    for 96-160; a warning says when the Euler characteristic is not 0).
    ``smooth_iterations`` relaxation steps even out the triangles (0: raw marching
    cubes).  The result is in the output frame of :func:`teapot_transform` (``scale``).
    """
    from skimage.measure import marching_cubes

    t0 = time.perf_counter()

    def log(msg):
        if verbose:
            print(f"[teapot {time.perf_counter() - t0:6.1f}s] {msg}", file=sys.stderr)

    field, lo, h = teapot_field(resolution, data, log)
    verts, faces, _, _ = marching_cubes(field, level=0.0, spacing=(h, h, h),
                                        allow_degenerate=False)
    mesh = trimesh.Trimesh(verts + lo, faces, process=True)
    parts = mesh.split(only_watertight=False)
    if len(parts) > 1:
        mesh = max(parts, key=lambda m: len(m.faces))
    if smooth_iterations:
        mesh = trimesh.Trimesh(_relax(mesh.vertices, mesh.faces, field, lo, h,
                                      smooth_iterations), mesh.faces, process=False)
    trimesh.repair.fix_normals(mesh)
    mesh.apply_transform(teapot_transform(scale))
    trimesh.repair.fix_normals(mesh)
    log(f"mesh: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
        f"watertight={mesh.is_watertight}, volume={mesh.volume:.4f}, "
        f"euler={mesh.euler_number}")
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise RuntimeError("teapot: marching cubes gave no closed, outward mesh")
    if mesh.euler_number != 0:
        warnings.warn(f"teapot: Euler characteristic {mesh.euler_number}, not 0 (genus 1) "
                      f"at resolution {resolution}", RuntimeWarning, stacklevel=2)
    return mesh


# --------------------------------------------------------------------------- skeleton

def _ring_centroid(ctrl: np.ndarray, patches, u: float, n: int = 64) -> np.ndarray:
    """Arc-length centroid of a tube's cross-section at parameter ``u`` (the rings of the
    two mirrored half-tube patches together)."""
    v = np.linspace(0.0, 1.0, n + 1)
    num, den = np.zeros(3), 0.0
    for p in patches:
        x = eval_patch(ctrl[p], np.array([u]), v)[0]
        seg = np.linalg.norm(np.diff(x, axis=0), axis=1)
        num += (0.5 * (x[1:] + x[:-1]) * seg[:, None]).sum(0)
        den += seg.sum()
    return num / den


def teapot_skeleton_polylines(scale: float = DEFAULT_SCALE,
                              data: str | os.PathLike | None = None) -> dict:
    """The skeleton as ``{name: (n, 3) array}`` polylines (one-point entries are points),
    in the output frame:

    * ``axis``: the body's vertical axis, from just above the base to just under the lid;
    * ``spout``: from the axis, to the spout's base, then along the centre line of the
      spout's tube (centroids of its cross-sections) to shortly before the tip;
    * ``handle``: from the axis to the handle's upper end, along its centre line to the
      lower end and back to the axis (a loop, like the handle);
    * ``knob``: a point in the middle of the lid's knob.
    """
    c = newell_control_points(data)
    us = np.linspace(0.0, 1.0, 9)
    spout = np.array([_ring_centroid(c, (16, 17), u) for u in np.linspace(0.0, 0.95, 11)])
    upper = np.array([_ring_centroid(c, (12, 13), u) for u in us])
    lower = np.array([_ring_centroid(c, (14, 15), u) for u in us[1:]])
    handle = np.concatenate([upper, lower])

    def axis_point(z):
        return np.array([0.0, 0.0, z])

    knob_z = 2.95
    polylines = {
        "axis": np.array([axis_point(z) for z in np.linspace(0.3, 2.55, 10)]),
        "spout": np.concatenate([axis_point(spout[0, 2])[None], spout]),
        "handle": np.concatenate([axis_point(handle[0, 2])[None], handle,
                                  axis_point(handle[-1, 2])[None]]),
        "knob": axis_point(knob_z)[None],
    }
    m = teapot_transform(scale)
    return {k: _apply(m, v) for k, v in polylines.items()}


def teapot_skeleton(scale: float = DEFAULT_SCALE, data: str | os.PathLike | None = None) -> str:
    """The skeleton (:func:`teapot_skeleton_polylines`) as OBJ text: ``v`` vertices, one
    ``l`` polyline per part (each consecutive pair a segment) and ``p`` for the knob."""
    lines = ["# Skeleton inside the Utah teapot (scripts/make_teapot_mesh.py), Y up,",
             "# same frame as teapot.ply: base on y = 0, body axis = Y axis, spout +X."]
    count = 0
    for name, pts in teapot_skeleton_polylines(scale, data).items():
        lines.append(f"o {name}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.round(pts, 6) + 0.0]
        ids = " ".join(str(count + i + 1) for i in range(len(pts)))
        lines.append(("l " if len(pts) > 1 else "p ") + ids)
        count += len(pts)
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- CLI

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="scripts/make_teapot_mesh.py",
                                 description="Write the closed Utah teapot (binary PLY) and "
                                             "its skeleton (OBJ).")
    ap.add_argument("--out", default=os.path.join("scenes", "meshes"),
                    help="output folder (default: scenes/meshes)")
    ap.add_argument("--resolution", type=int, default=120,
                    help="marching-cubes cells across the teapot's length (default 120, "
                         "about 53k faces)")
    ap.add_argument("--smooth", type=int, default=6,
                    help="relaxation iterations (default 6, 0: raw marching cubes)")
    ap.add_argument("--scale", type=float, default=DEFAULT_SCALE,
                    help="Newell units -> output units (default 0.5)")
    ap.add_argument("--data", default=None,
                    help="JSON patch file to use instead of the embedded Newell data")
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    mesh = build_teapot(args.resolution, args.smooth, args.scale, args.data,
                        verbose=not args.quiet)
    os.makedirs(args.out, exist_ok=True)
    ply = os.path.join(args.out, "teapot.ply")
    obj = os.path.join(args.out, "teapot_skeleton.obj")
    mesh.export(ply, file_type="ply", encoding="binary")
    with open(obj, "w", encoding="utf-8") as f:
        f.write(teapot_skeleton(args.scale, args.data))
    if not args.quiet:
        lo, hi = mesh.bounds
        print(f"wrote {ply} ({len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
              f"bbox {np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()}) and {obj} "
              f"in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
