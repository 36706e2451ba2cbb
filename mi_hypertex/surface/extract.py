"""Narrow-band, coarse-to-fine extraction of the W = 0 surface of a field.

Grid: isotropic spacing ``h = max extent / resolution`` over ``field.bbox()`` padded by
two cells (the box is a proved bound of W > 0, but the surface may touch it: at α = 0 a
unit sphere H *is* its box's inscribed sphere), split into blocks of ``B = 8`` cells.

1. Coarse pass: W and ∇W at the block corners.  A block is *active* when its corners
   change sign or it touches such a block (default), or, with ``band`` given, when
   min |W| over its corners is below ``band · L · (√3/2)·B·h``,
   L the largest |∇W| sampled at the corners of the block and of its 26 neighbours (a
   local estimate of W's Lipschitz constant).
   A zero inside a block needs min |W_corner| ≤ L_true · √3/2 · B·h, so with band ≥ 1
   and L ≥ L_true no block holding the surface is skipped.
2. Fine pass: W at the 9³ nodes of every active block only.  Closure: an inactive
   block whose shared face holds a node of the other sign is activated, until none is
   left, so the band always contains whole sheets (no holes where L was
   underestimated next to an extracted sheet).  A closed component that lies entirely
   in skipped blocks (a feature thinner than ``L·B·h`` away from every sampled corner)
   can still be missed; raise ``band`` or ``resolution`` for those.
3. Marching cubes (scikit-image, Lewiner) per slab of one block row; inactive blocks are
   filled with their (uniform) corner sign, so the slabs agree on shared nodes.
   Vertices are merged exactly in grid-index space.
4. Vertices moved onto W = 0 by
   ``refine_steps`` Newton steps x ← x − W ∇W / |∇W|² (each clamped to one cell, the
   total too; no step where |∇W| is tiny), normals −∇W/|∇W| (W > 0 inside) with the
   marching-cubes normal where ∇W vanishes.
5. Cleaned (trimesh: merged, degenerate faces dropped) and oriented by those normals.

What resolution guarantees: features thicker than about 2h are captured topologically;
after refinement vertices sit on W = 0 to float precision wherever Newton converges
(smooth W), i.e. the geometric error is the chordal error of the triangles, O(h²·κ).
"""

from __future__ import annotations

import math
import time

import drjit as dr
import mitsuba as mi
import numpy as np

OWNER = "hypertexture_surface"
B = 8                      # cells per block edge
CHUNK = 1 << 20            # points per Dr.Jit launch


def _eval_w(field, pts: np.ndarray) -> np.ndarray:
    out = np.empty(len(pts), np.float32)
    for s in range(0, len(pts), CHUNK):
        q = pts[s:s + CHUNK].astype(np.float32)
        w = field.w(mi.Point3f(q[:, 0], q[:, 1], q[:, 2]))
        dr.eval(w)
        out[s:s + len(q)] = np.broadcast_to(np.asarray(w.numpy(), np.float32).reshape(-1),
                                            len(q))
    return out


def _eval_grad(field, pts: np.ndarray):
    w_out = np.empty(len(pts), np.float64)
    g_out = np.zeros((len(pts), 3), np.float64)
    if not hasattr(field, "grad"):
        w_out[:] = _eval_w(field, pts)
        return w_out, g_out
    for s in range(0, len(pts), CHUNK):
        q = pts[s:s + CHUNK].astype(np.float32)
        w, g = field.grad(mi.Point3f(q[:, 0], q[:, 1], q[:, 2]))
        w_out[s:s + len(q)] = np.broadcast_to(np.asarray(w.numpy()).reshape(-1), len(q))
        for c in range(3):
            g_out[s:s + len(q), c] = np.broadcast_to(np.asarray(g[c].numpy()).reshape(-1),
                                                     len(q))
    g_out[~np.isfinite(g_out)] = 0.0
    return w_out, g_out


def extract_surface(field, resolution: int = 128, refine_steps: int = 4, band: float | None = None,
                    info: dict | None = None):
    """The W = 0 surface of ``field`` as (vertices (N,3) float32, faces (M,3) int32,
    normals (N,3) float32), outward-oriented, cleaned with trimesh.

    Args:
        field: an object with ``w(p)`` (mi.Float), ``bbox()`` -> (lo, hi) and, for the
            band estimate, refinement and normals, ``grad(p)`` -> (W, ∇W).
        resolution: fine cells along the longest axis of ``field.bbox()``.
        refine_steps: Newton steps onto W = 0 (0: raw marching-cubes vertices).
        band: None (default): the band is the coarse blocks whose corners change sign,
            dilated by one block, then closed (see the module notes); a number ≥ 1: also
            every block within ``band`` × the local Lipschitz estimate of a zero (safer
            for thin features, but near-dense for fields with steep ∇W).
        info: if a dict, filled with statistics (blocks, evaluations, watertight, times).

    Raises ValueError when W does not change sign on the grid (no surface in bounds).
    The five stages of the module notes are the functions ``_coarse_pass``,
    ``_fine_pass``, ``_march``, ``_refine`` and ``_clean``.
    """
    from ..extras import require
    # the `surface` extra: fail before evaluating W, naming the extra
    require("skimage.measure", "surface", "hypertexture_surface (marching cubes)")
    import trimesh  # noqa: F401

    t0 = time.perf_counter()
    resolution = int(resolution)
    if resolution < 8:
        raise ValueError(f"{OWNER}: 'resolution' must be >= 8, got {resolution}")
    lo, hi = (np.asarray(v, np.float64) for v in field.bbox())
    h = float(np.max(hi - lo)) / resolution
    if not (h > 0 and np.isfinite(h)):
        raise ValueError(f"{OWNER}: the field's bounds {lo}..{hi} are empty or not finite")
    nb = np.maximum(1, np.ceil(((hi - lo) / h + 4) / B).astype(int))      # blocks per axis
    origin = (lo + hi) / 2 - nb * B * h / 2                              # centred grid

    active, sign, lip, n_coarse = _coarse_pass(field, origin, h, nb, band)
    values, n_fine = _fine_pass(field, origin, h, nb, active, sign, lip)
    if not values:
        raise _no_surface(lo, hi, resolution)
    t_eval = time.perf_counter() - t0
    marched = _march(values, sign, nb)
    if marched is None:
        raise _no_surface(lo, hi, resolution)
    v_idx, f_all, n_mc = marched
    x, normals = _refine(field, origin + v_idx * h, h, refine_steps, n_mc)
    v_out, f_out, n_out = _clean(x, f_all, normals)
    if info is not None:
        check = trimesh.Trimesh(vertices=v_out, faces=f_out, process=False)
        info.update(blocks_active=len(values), blocks_total=int(np.prod(nb)),
                    evaluations=n_coarse + n_fine, dense_equivalent=int(np.prod(nb * B + 1)),
                    lipschitz_estimate=lip, cell=h, watertight=bool(check.is_watertight),
                    winding_consistent=bool(check.is_winding_consistent),
                    seconds_eval=t_eval, seconds=time.perf_counter() - t0)
    return v_out.astype(np.float32), f_out.astype(np.int32), n_out.astype(np.float32)


def _no_surface(lo, hi, resolution) -> ValueError:
    return ValueError(f"{OWNER}: the field has no surface W = 0 inside its bounds "
                      f"{lo.tolist()}..{hi.tolist()} (W does not change sign on a "
                      f"{resolution}-cell grid): check 'alpha', the boundary and the "
                      "skeleton")


def _coarse_pass(field, origin, h, nb, band):
    """Stage 1: W and ∇W at the block corners → (active blocks, uniform sign of each
    block, the largest sampled |∇W|, evaluations)."""
    from scipy.ndimage import maximum_filter
    ci = np.stack(np.meshgrid(*[np.arange(n + 1) for n in nb], indexing="ij"), -1)
    cpts = origin + ci.reshape(-1, 3) * (B * h)
    cw, cg = _eval_grad(field, cpts)
    cw = cw.reshape(*(nb + 1))
    gn = np.linalg.norm(cg, axis=1).reshape(*(nb + 1))
    lip = float(np.max(gn)) if gn.size else 0.0
    corners = [cw[i:i + nb[0], j:j + nb[1], k:k + nb[2]]
               for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    cmin, cmax = np.minimum.reduce(corners), np.maximum.reduce(corners)
    # local Lipschitz estimate: largest |∇W| at the corners of the block and its neighbours
    lip_block = maximum_filter(np.maximum.reduce(
        [gn[i:i + nb[0], j:j + nb[1], k:k + nb[2]] for i in (0, 1) for j in (0, 1)
         for k in (0, 1)]), size=3, mode="nearest")
    margin = (band or 0.0) * lip_block * math.sqrt(3) / 2 * B * h
    sign = np.where(cmin > 0, 1.0, -1.0)                 # uniform sign of inactive blocks
    active = (cmin <= 0) & (cmax > 0)
    if band is None:                       # sign changes, dilated by one block
        active = maximum_filter(active, size=3, mode="constant")
    else:
        active |= np.minimum(np.abs(cmin), np.abs(cmax)) < margin
    active &= np.isfinite(cmin)
    return active, sign, lip, len(cpts)


def _fine_pass(field, origin, h, nb, active, sign, lip):
    """Stage 2: W at the (B+1)³ nodes of every active block, with closure (``active``
    is updated in place) → ({block index: node values}, evaluations)."""
    loc = np.stack(np.meshgrid(*[np.arange(B + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    values: dict[tuple, np.ndarray] = {}
    todo = [tuple(b) for b in np.argwhere(active)]
    n_eval = 0
    while todo:
        blocks = np.array(todo)
        pts = (origin + ((blocks[:, None, :] * B + loc[None]) * h)).reshape(-1, 3)
        w = _eval_w(field, pts).reshape(len(blocks), B + 1, B + 1, B + 1)
        w[~np.isfinite(w)] = -1.0
        # values at (or within float noise of) 0 on a node pinch two sheets into a
        # non-manifold edge: push them off the level set (well below the cell size)
        tiny = 1e-4 * max(lip, 1.0) * h
        w[np.abs(w) < tiny] = tiny
        n_eval += len(pts)
        new = set()
        for b, wb in zip(todo, w):
            values[b] = wb
            for axis in range(3):
                for side, face in ((-1, 0), (1, B)):
                    nbk = list(b)
                    nbk[axis] += side
                    nbk = tuple(nbk)
                    if not all(0 <= nbk[a] < nb[a] for a in range(3)) or active[nbk]:
                        continue
                    f = np.take(wb, face, axis=axis)
                    if np.any((f > 0) != (sign[nbk] > 0)):
                        new.add(nbk)
                        active[nbk] = True
        todo = sorted(new)
    return values, n_eval


def _march(values, sign, nb):
    """Stage 3: marching cubes per slab of one block row, merged exactly in grid-index
    space → (vertices in grid units, faces, marching-cubes normals), or None."""
    from skimage.measure import marching_cubes   # the `surface` extra
    verts, faces, mcn = [], [], []
    n_verts = 0
    fill = np.float32(1.0)
    for bk in range(nb[2]):
        slab_blocks = [b for b in values if b[2] == bk]
        if not slab_blocks:
            continue
        slab = np.repeat(np.repeat(sign[:, :, bk] * fill, B, 0), B, 1)
        slab = np.pad(slab, ((0, 1), (0, 1)), mode="edge")
        slab = np.repeat(slab[:, :, None], B + 1, 2).astype(np.float32)
        for b in slab_blocks:
            i, j = b[0] * B, b[1] * B
            slab[i:i + B + 1, j:j + B + 1, :] = values[b]
        if not (slab.min() <= 0 < slab.max()):
            continue
        v, f, n, _ = marching_cubes(slab, level=0.0, gradient_direction="descent",
                                    method="lewiner")
        v = v.astype(np.float64)
        v[:, 2] += bk * B
        verts.append(v)
        faces.append(f + n_verts)
        mcn.append(n)
        n_verts += len(v)
    if not verts:
        return None
    v_idx = np.concatenate(verts)
    f_all = np.concatenate(faces).astype(np.int64)
    n_mc = np.concatenate(mcn).astype(np.float64)
    # exact merge of the vertices that slabs share (same values -> same positions)
    key = np.round(v_idx * 4096).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    v_idx, n_mc = v_idx[first], n_mc[first]
    f_all = inverse[f_all]
    f_all = f_all[(f_all[:, 0] != f_all[:, 1]) & (f_all[:, 1] != f_all[:, 2])
                  & (f_all[:, 0] != f_all[:, 2])]
    return v_idx, f_all, n_mc


def _refine(field, x, h, refine_steps, n_mc):
    """Stage 4: Newton steps onto W = 0 (each, and the total, at most one cell) and the
    normals −∇W/|∇W| (the marching-cubes normal where ∇W vanishes) → (x, normals)."""
    x0 = x.copy()
    for _ in range(int(refine_steps)):
        w, g = _eval_grad(field, x)
        g2 = np.sum(g * g, axis=1)
        ok = (g2 > 1e-12) & np.isfinite(w)
        step = np.zeros_like(x)
        step[ok] = (w[ok] / g2[ok])[:, None] * g[ok]
        ln = np.linalg.norm(step, axis=1)
        big = ln > h
        step[big] *= (h / ln[big])[:, None]
        x = x - step
        d = x - x0                                        # total move <= one cell
        ld = np.linalg.norm(d, axis=1)
        far = ld > h
        x[far] = x0[far] + d[far] * (h / ld[far])[:, None]
    _, g = _eval_grad(field, x)
    gl = np.linalg.norm(g, axis=1)
    normals = np.zeros_like(x)
    ok = gl > 1e-8
    normals[ok] = -g[ok] / gl[ok, None]
    nl = np.linalg.norm(n_mc, axis=1)
    fb = ~ok & (nl > 0)
    normals[fb] = n_mc[fb] / nl[fb, None]
    normals[~ok & ~fb] = (0.0, 0.0, 1.0)
    return x, normals


def _clean(x, f_all, normals):
    """Stage 5: merge, drop degenerate faces and unreferenced vertices (trimesh), carry
    the normals over and orient the faces with them → (vertices, faces, normals)."""
    import trimesh
    mesh = trimesh.Trimesh(vertices=x, faces=f_all, vertex_normals=normals, process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    v_out = np.asarray(mesh.vertices, np.float64)
    f_out = np.asarray(mesh.faces, np.int64)
    # carry the exact normals through the merge: nearest original vertex
    idx = _match(v_out, x)
    n_out = normals[idx]
    fn = np.cross(v_out[f_out[:, 1]] - v_out[f_out[:, 0]], v_out[f_out[:, 2]] - v_out[f_out[:, 0]])
    agree = np.sum(fn * n_out[f_out].mean(axis=1), axis=1)
    if np.sum(agree < 0) > np.sum(agree > 0):
        f_out = f_out[:, ::-1].copy()
    return v_out, f_out, n_out


def _match(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Index into ``b`` of a point equal (or nearest) to each row of ``a``."""
    from scipy.spatial import cKDTree                      # a scikit-image dependency
    return cKDTree(b).query(a)[1]
