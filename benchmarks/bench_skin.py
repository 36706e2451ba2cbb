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
            touched=((320, 160), (1024, 8192, 32768)),
            visits=((32, 16), (96, 48), (320, 160)), remesh=((32, 16), (96, 48), (320, 160)),
            remesh_render=(96, 72, 8, 5))
QUICK = dict(points=1 << 16, ico=(2, 3), torus=((32, 16),), scan_max=2000,
             render=(24, 18, 2), touched=((32, 16), (64, 256)), visits=((32, 16),),
             remesh=((32, 16), (40, 20)), remesh_render=(24, 18, 2, 1))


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
    """Bytes of the prism grid's arrays (entries, slots and hints or the slot records,
    block table)."""
    return 4 * (dr.width(index.entries) + slot_words(index) + dr.width(index.blocks))


def slot_words(index):
    """4-byte words of the slots: the slot records, or bucket starts and hints."""
    if getattr(index, "slots", None) is not None:
        return dr.width(index.slots)
    return dr.width(index.bucket_start) + dr.width(index.hints)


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
                4 * slot_words(grid) / nf,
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


class _KnownPrism:
    """An index that hands each query the prism that holds it (one visit): the cost of
    the face record and the solve alone."""

    inline = 0

    def __init__(self, nf):
        self.entries = dr.arange(mi.UInt32, nf)
        self.face = None

    def cell_query(self, p, active=True):
        return self.face, self.face + 1, mi.UInt32(0)


class _FirstOnly:
    """The real index with each bucket cut to its hinted candidate (one visit): the
    index's chain of reads and one face record."""

    def __init__(self, grid):
        self.grid, self.entries, self.inline = grid, grid.entries, grid.inline

    def cell_query(self, p, active=True):
        start, end, first, *rest = self.grid.cell_query(p, active)
        return (start, dr.select(end > start, start + 1, start), first, *rest)


def visits(cfg):
    """Where a sample goes, torus by torus: at points uniform in the prisms (random order
    and Z-ordered) the prisms each query visits (mean, and the mean over 16-lane
    packets of their slowest lane: a packet runs as long as that), the share found at
    the first visit and at the walk's, and ns per sample of W with the index as it is,
    with the bucket cut to the hinted candidate, and with the right prism given (an
    oracle), alternating, median of 5."""
    import trimesh
    import mi_hypertex.geometry.skin as skin_mod
    rows = []
    for a, b in cfg["visits"]:
        m = trimesh.creation.torus(1.0, 0.35, major_sections=a, minor_sections=b)
        field = build_field(m.vertices, m.faces, 0.1)[0]
        skin, n = field.skin, cfg["points"]
        grid = skin.grid
        pts = common.prism_points(skin, 0.1 * field.sigma_max(), n, np.random.default_rng(0))
        for order, q in (("random", pts), ("Z-order", pts[morton_order(pts)])):
            p = as_points(q)
            skin_mod.STATS = {}
            try:
                loc = skin.locate(p)
                dr.eval(loc.face)
                seen = np.array(skin_mod.STATS["visits"])
            finally:
                skin_mod.STATS = None
            packets = seen[: n // 16 * 16].reshape(-1, 16).max(axis=1)
            known = _KnownPrism(skin.face_count)
            known.face = mi.UInt32(np.array(loc.face))
            first = _FirstOnly(grid)
            walk, ns = skin_mod.WALK, {"index": [], "first": [], "known": []}
            try:
                for r in range(5):
                    for key in (ns if r % 2 == 0 else list(ns)[::-1]):
                        skin.grid = {"index": grid, "first": first, "known": known}[key]
                        skin_mod.WALK = 0 if key == "first" else walk
                        field.w(p)
                        ns[key].append(1e9 * cpu_seconds(field.w, p) / n)
            finally:
                skin.grid, skin_mod.WALK = grid, walk
            rows.append([len(m.faces), order, float(np.mean(seen)), float(np.mean(packets)),
                         float(np.mean(seen == 1)), float(np.mean(seen <= 1 + walk)),
                         *(float(np.median(ns[k])) for k in ("index", "first", "known"))])
            print(rows[-1], flush=True)
    return rows


def remesh_renders(cfg):
    """scenes/cotton_torus.xml (its own integrator, hypertexture_volpath) with its torus
    (the skin's H and the opaque core) remeshed as trimesh tori of the same radii: the
    same surface, so the same picture up to the tessellation; render CPU s (fastest of
    the reps, interleaved, after a warm-up), the field evaluations (skin queries) of
    one render, counted in a separate render, and CPU ns of the render per evaluation."""
    import trimesh
    import xml.etree.ElementTree as ET
    import mi_hypertex.geometry.skin as skin_mod
    w, h, spp, reps = cfg["remesh_render"]
    kw = {"resx": str(w), "resy": str(h), "spp": str(spp)}
    meshes = os.path.join(common.ROOT, "scenes", "meshes")
    loaded, rows = [], []
    sizes = list(cfg["remesh"])
    # every mesh for both the skin and the core, then the largest skin on the smallest
    # core: the skin's own share of the growth
    pairs = [(x, x) for x in sizes] + ([(sizes[-1], sizes[0])] if len(sizes) > 1 else [])
    with tempfile.TemporaryDirectory() as tmp:
        files = {}
        for a, b in sizes:
            m = trimesh.creation.torus(1.0, 0.35, major_sections=a, minor_sections=b)
            # the shipped torus lies in the xz plane: turn trimesh's (in xy) about x
            m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
            files[(a, b)] = (os.path.join(tmp, f"torus_{len(m.faces)}.ply"), len(m.faces))
            m.export(files[(a, b)][0])
        for skin_mesh, core_mesh in pairs:
            tree = ET.parse(SCENE)
            for parent in tree.getroot().iter():
                for el in parent:
                    value = el.get("value", "")
                    if el.tag != "string" or el.get("name") != "filename" \
                            or not value.startswith("meshes/"):
                        continue
                    if value == "meshes/torus.ply":   # H (the boundary) or the core
                        mesh = skin_mesh if parent.get("name") == "boundary" else core_mesh
                        el.set("value", files[mesh][0])
                    else:
                        el.set("value", os.path.join(meshes, value[len("meshes/"):]))
            nf, core = files[skin_mesh][1], files[core_mesh][1]
            label = nf if core == nf else f"{nf} (core {core})"
            path = os.path.join(tmp, f"remesh_{nf}_{core}.xml")
            tree.write(path)
            t0 = time.process_time()
            scene = mi_hypertex.load_file(path, kw)
            medium = [x.interior_medium() for x in scene.shapes()
                      if x.interior_medium() is not None][0]
            medium.majorant_grid()
            load = time.process_time() - t0
            skin_mod.STATS = {"count": dr.zeros(mi.UInt32, 1)}
            try:
                common.render(scene, spp, 10_000)
                count = int(skin_mod.STATS["count"][0])
            finally:
                skin_mod.STATS = None
            common.render(scene, spp, 10_001)              # warm-up: compiles
            loaded.append((label, scene, count, load))
        # once more each after all are loaded (the first render after the loads
        # recompiles: 1.3 s instead of 0.08 at 24×18, 2 spp)
        for _, scene, _, _ in loaded:
            common.render(scene, spp, 10_002)
        times = [[] for _ in loaded]
        for r in range(reps):
            for i, (_, scene, _, _) in enumerate(loaded):
                times[i].append(cpu_seconds(common.render, scene, spp, 1 + r))
    for (nf, _, count, load), t in zip(loaded, times):
        rows.append([nf, f"{w}×{h}", spp, min(t), float(np.median(t)), count,
                     1e9 * min(t) / count, load])
        print(rows[-1], flush=True)
    base = rows[0][3]
    for row in rows:
        row.insert(5, row[3] / base)
    return rows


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
    where = visits(cfg)
    remesh = remesh_renders(cfg)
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
        f"{per_face[0]:.0f}, slots (records of bucket start, octant hints and the bucket's "
        f"first faces: skin_grid.INLINE) {per_face[1]:.0f}, face "
        f"record {per_face[2]}.",
        "",
        common.markdown_table(["triangles", "faces touched", "ns / sample, random",
                               "ns / sample, Z-ordered"], touch),
        "",
        "Where a sample goes (tori; the walk on): at as many points uniform in the "
        "prisms, the prisms a query visits (mean; mean over 16-lane packets of the "
        "packet's slowest lane), the share found at the first visit and by the walk's "
        "visit, and CPU ns per sample of W with the index, with each bucket cut to its "
        "hinted candidate (the index's reads and one face record), and with the right "
        "prism given outright (the face record and the solve only), alternating, "
        "median of 5.",
        "",
        common.markdown_table(["triangles", "order", "visits / point",
                               "16-lane packet max", "found at 1st visit",
                               "found by the walk's", "ns, index", "ns, hinted only",
                               "ns, right prism given"], where),
        "",
        "What a user sees: scenes/cotton_torus.xml (hypertexture_volpath, its own "
        "settings otherwise) with its torus (the skin's H and the opaque core) remeshed "
        "as trimesh tori of the same radii, at a fixed image size and spp: the same "
        "surface, so the same expected picture. Render CPU s (fastest and median of "
        f"{cfg['remesh_render'][3]}, the meshes interleaved, after a warm-up), growth "
        "over the smallest mesh (fastest; the last row: the largest skin on the "
        "smallest core mesh, the skin's own share), the skin queries (field evaluations) of one "
        "render (counted in a separate render) and render CPU ns per evaluation "
        "(fastest / count); load: CPU s of loading the scene and building the majorant "
        "grid.",
        "",
        common.markdown_table(["triangles", "image", "spp", "render CPU s, fastest",
                               "median", "growth", "field evaluations",
                               "ns / evaluation", "load s"], remesh),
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
