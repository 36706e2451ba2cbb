"""Texel skins (issue 4 §5): the cost of the skin projection per sample against the
triangle count, and the render time of the cotton torus with the skin against the
skeleton projection on the same torus.

    python benchmarks/bench_skin.py            # full, writes its section of RESULTS.md
    python benchmarks/bench_skin.py --quick    # smoke run, prints only

1. Cost per sample: W (α = 0.5, no perturbation, so only the projection is timed) at
   2²⁰ points drawn uniformly in the skin's bounding box and 2²⁰ in the prisms, on
   icospheres (r = 1,
   span 0.1) and tori (R = 1, r = 0.35, span 0.1) from about 1k to 100k triangles.
   CPU time of the process, median of 3 timed runs after a warm-up (which compiles
   once: the grid's origin, cell
   size and dimensions are opaque, so a new mesh does not recompile).  Also the grid's
   build time, its size and the mean number of candidate prisms in a query point's cell;
   and, for the small meshes only, the same solve over *all* triangles (the grid forced
   to one cell: a linear scan), to show what the grid saves.
2. Where the 100k-triangle torus' extra cost per sample goes: the same W at as many
   points, drawn in the prisms of only the first K faces (the faces are Z-ordered, so
   a compact patch of the surface), K from 1024 to all, in random order and Z-ordered:
   the cost of the grid's and the faces' memory once it no longer fits the caches
   (the grid's entries, slots and face records, in bytes per face).
3. Render time of scenes/cotton_torus.xml (skin, at a small size) against the same
   scene with the foundation's ``closest`` projection: H = the torus thickened by the
   span (tube radius r + span), S = its core circle as 64 segments.  Same camera, lights,
   noise, density, α and container; the two fields are not identical (the skeleton
   version scales the whole radius GR by σ, the skin only the span), so this compares
   the cost of the two projections on the same object, not the pictures.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

import mi_hypertex  # noqa: E402,F401  (variant + plugins)
import mi_hypertex.geometry.skin_grid as skin_grid  # noqa: E402
from mi_hypertex.geometry.skin import morton_order  # noqa: E402
from mi_hypertex.field.pseudo_implicit import Field  # noqa: E402
from mi_hypertex.geometry.boundary import Boundary  # noqa: E402

SECTION = "bench_skin"
SCENE = os.path.join(common.ROOT, "scenes", "cotton_torus.xml")

FULL = dict(points=1 << 20, ico=(3, 4, 5, 6), torus=((32, 16), (64, 32), (128, 64),
            (256, 128), (320, 160)), scan_max=2000, render=(96, 72, 8),
            touched=((320, 160), (1024, 8192, 32768)))
QUICK = dict(points=1 << 16, ico=(2, 3), torus=((32, 16),), scan_max=2000,
             render=(24, 18, 2), touched=((32, 16), (64, 256)))


def make_mesh(v, f):
    v, f = np.asarray(v, np.float32), np.asarray(f, np.uint32)
    mesh = mi.Mesh("h", len(v), len(f))
    params = mi.traverse(mesh)
    params["vertex_positions"] = v.ravel()
    params["faces"] = f.ravel()
    params.update()
    return mesh


def build_field(v, f, span, scan=False):
    """(field, build CPU s) of the skin over mesh (v, f); ``scan``: one cell holding
    every prism."""
    old = skin_grid.CELL_FACTOR
    if scan:  # one cell holding every prism: the same solve over all triangles
        skin_grid.CELL_FACTOR = 1e9
    try:
        t0 = time.process_time()
        field = Field(Boundary(make_mesh(v, f)), None, "skin", alpha=0.5, span=span,
                      perturbation=None)
        common.sync()
        return field, time.process_time() - t0
    finally:
        skin_grid.CELL_FACTOR = old


def as_points(pts):
    pts = pts.astype(np.float32)
    p = mi.Point3f(*(np.ascontiguousarray(pts[:, k]) for k in range(3)))
    dr.eval(p)
    return p


def cost_per_sample(v, f, span, n_points, scan=False):
    """ns per sample at points uniform in the skin's box, uniform in the prisms (random
    order) and the same Z-ordered; build seconds, grid stats and bytes per face, mean
    candidates per point in the prisms."""
    field, build = build_field(v, f, span, scan)
    first = field
    rng = np.random.default_rng(0)
    lo, hi = first.bbox()
    in_box = lo + (hi - lo) * rng.uniform(size=(n_points, 3))
    in_skin = common.prism_points(first.skin, span * first.sigma_max(), n_points, rng)
    sets = [as_points(x) for x in (in_box, in_skin, in_skin[morton_order(in_skin)])]
    times = [[] for _ in sets]
    for k, p in enumerate(sets):
        field.w(p)                     # warm-up (compiles once per process)
        for _ in range(3):
            times[k].append(cpu_seconds(field.w, p))
    grid = field.skin.grid
    start, end = grid.cell_range(sets[1])
    cands = float(np.mean(np.array(end - start)))
    nf = field.skin.face_count
    return ([1e9 * float(np.median(t)) / n_points for t in times], build,
            grid.stats(), cands, index_bytes(grid) / nf)


def index_bytes(index):
    """Bytes of the prism grid's arrays (entries, slots and hints, block table)."""
    return 4 * (dr.width(index.entries) + dr.width(index.bucket_start)
                + dr.width(index.hints) + dr.width(index.blocks))


def cpu_seconds(fn, *args):
    """CPU seconds of the process (all threads) for ``fn(*args)``, outputs evaluated:
    on a shared machine far steadier than wall time."""
    common.sync()
    t0 = time.process_time()
    dr.eval(fn(*args))
    common.sync()
    return time.process_time() - t0


def scaling(cfg):
    import trimesh
    rows = []
    meshes = [("icosphere", trimesh.creation.icosphere(subdivisions=s, radius=1.0))
              for s in cfg["ico"]]
    meshes += [("torus", trimesh.creation.torus(1.0, 0.35, major_sections=a,
                                                minor_sections=b)) for a, b in cfg["torus"]]
    for kind, m in meshes:
        (box, skin, z), build, stats, cands, per_face = cost_per_sample(
            m.vertices, m.faces, 0.1, cfg["points"])
        scan = float("nan")
        if len(m.faces) <= cfg["scan_max"]:
            scan = cost_per_sample(m.vertices, m.faces, 0.1, cfg["points"] // 16,
                                   scan=True)[0][1]
        rows.append([kind, len(m.faces), box, skin, z, scan, build, stats["entries"],
                     per_face, stats["mean_per_nonempty_cell"], cands,
                     stats["max_per_cell"]])
        print(rows[-1], flush=True)
    return rows


def touched(cfg):
    """ns per sample of W at points in the prisms of the first K (Z-ordered) faces of
    the largest torus, random and Z-ordered, and the grid's bytes per face."""
    import trimesh
    from mi_hypertex.geometry.skin import PACKED
    (a, b), ks = cfg["touched"]
    m = trimesh.creation.torus(1.0, 0.35, major_sections=a, minor_sections=b)
    field = build_field(m.vertices, m.faces, 0.1)[0]
    skin, n = field.skin, cfg["points"]
    a0, e1, e2, na, d1, d2 = skin._face_np
    nf = len(a0)
    grid = skin.grid
    per_face = [4 * dr.width(grid.entries) / nf,
                4 * (dr.width(grid.bucket_start) + dr.width(grid.hints)) / nf,
                4 * PACKED]
    rows = []
    rng = np.random.default_rng(0)
    for k in (*ks, nf):
        pts = common.prism_points(skin, 0.1, n, rng, faces=k)
        row = [nf, k]
        for q in (pts, pts[morton_order(pts)]):
            q = q.astype(np.float32)
            p = mi.Point3f(*(np.ascontiguousarray(q[:, j]) for j in range(3)))
            dr.eval(p)
            field.w(p)
            row.append(1e9 * float(np.median([cpu_seconds(field.w, p)
                                              for _ in range(3)])) / n)
        rows.append(row)
        print(rows[-1], flush=True)
    return rows, per_face


def skeleton_variant(tmp):
    """scenes/cotton_torus.xml with the closest projection: H = the torus thickened by
    the span, S = its core circle (64 segments), written into ``tmp``."""
    import trimesh
    text = open(SCENE).read()
    span = float(re.search(r'name="span" value="([0-9.]+)"', text).group(1))
    thick = trimesh.creation.torus(1.0, 0.35 + span, major_sections=96, minor_sections=32)
    thick.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    thick_path = os.path.join(tmp, "thick_torus.ply")
    thick.export(thick_path)
    angles = np.linspace(0, 2 * np.pi, 65)
    ring = np.stack([np.cos(angles), np.zeros_like(angles), np.sin(angles)], 1)
    skel = "; ".join("segment " + " ".join(f"{x:.6f}" for x in (*ring[i], *ring[i + 1]))
                     for i in range(64))
    meshes = os.path.join(common.ROOT, "scenes", "meshes")
    skin_text = text.replace('value="meshes/', f'value="{meshes}/')
    closest = skin_text.replace(f'value="{meshes}/torus.ply"', f'value="{thick_path}"', 1)
    closest = closest.replace('<string name="projection" value="skin"/>',
                              f'<string name="skeleton" value="{skel}"/>')
    closest = re.sub(r'\s*<float name="span" value="\$span"/>', "", closest)
    # its proved bounds (H grown by 1 + α about S) are wider: a container to match
    closest = closest.replace('<scale x="1.9" y="0.95" z="1.9"/>',
                              '<scale x="3.7" y="1.0" z="3.7"/>')
    paths = {}
    for name, body in (("skin", skin_text), ("closest", closest)):
        paths[name] = os.path.join(tmp, f"cotton_{name}.xml")
        with open(paths[name], "w") as f:
            f.write(body)
    return paths


def render_times(cfg):
    w, h, spp = cfg["render"]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, path in skeleton_variant(tmp).items():
            scene = mi_hypertex.load_file(path, {"resx": str(w), "resy": str(h),
                                                 "spp": str(spp)})
            common.render(scene, spp, 10_000)          # warm-up: compiles
            seconds = [cpu_seconds(common.render, scene, spp, s) for s in (1, 2)]
            rows.append([name, f"{w}×{h}", spp, float(np.median(seconds))])
            print(rows[-1], flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    info = common.machine_info()
    scale = scaling(cfg)
    touch, per_face = touched(cfg)
    renders = render_times(cfg)
    body = [
        "## Texel skins: cost per sample against triangle count, skin vs skeleton render",
        "",
        f"`{common.command_line()}`. {common.machine_markdown(info)} The machine was "
        "shared with other jobs: compare ratios within this run.",
        "",
        f"W of projection `skin` (span 0.1, α = 0.5, no perturbation) at {cfg['points']} "
        "points uniform in the skin's box (most in empty cells) and as many uniform in "
        "the prisms (face by area, barycentric, height in [0, 1.5·span]: every query "
        "solves its cell's candidates), in random order and Z-ordered; CPU ns per sample (process time, all threads), median of 3 runs; build: CPU s of the skin's construction (weld, normals, index, fold and overlap checks; the first one compiles). "
        "*scan*: the "
        "same solve over all triangles (the grid forced to one cell), small meshes only, "
        "1/16 of the points.",
        "",
        common.markdown_table(
            ["mesh", "triangles", "ns / sample, box", "ns / sample, in skin",
             "ns / sample, in skin, Z-order", "ns / sample in skin, scan", "build s",
             "entries", "index bytes / face",
             "prisms per non-empty bucket", "candidates per point in skin",
             "max per bucket"], scale),
        "",
        f"Where the largest torus' time goes: W at {cfg['points']} points in the prisms of "
        "only the first K faces (Z-ordered: a compact patch), in random order and "
        "Z-ordered; ns per sample, median of 3. Grid and faces, bytes per face: entries "
        f"{per_face[0]:.0f}, slots (bucket starts and hints) {per_face[1]:.0f}, face "
        f"record {per_face[2]}.",
        "",
        common.markdown_table(["triangles", "faces touched", "ns / sample, random",
                               "ns / sample, Z-ordered"], touch),
        "",
        "Render of scenes/cotton_torus.xml (volpath, its defaults otherwise) with the skin "
        "and with the `closest` projection on the same torus (H thickened by the span, a "
        "64-segment core circle as S); CPU seconds per render, median of 2 after a warm-up.",
        "",
        common.markdown_table(["projection", "image", "spp", "render CPU s"], renders),
    ]
    text = "\n".join(body)
    print(text)
    if not args.quick:
        common.write_section(SECTION, text)


if __name__ == "__main__":
    main()
