"""The cost of a field sample inside renders, before and after (issue 17 §0–§1): the
procedural medium against the same field baked into a 256³ grid for Mitsuba's native
``heterogeneous`` medium, and the texel skin's cost per sample against the triangle count.

    python benchmarks/bench_field_cost.py                  # before = f3d0018, writes RESULTS.md
    python benchmarks/bench_field_cost.py --before REV     # another baseline
    python benchmarks/bench_field_cost.py --quick          # smoke run, prints only
    python benchmarks/bench_field_cost.py --parts scenes   # some parts, prints only

*Before* is the tree of git revision REV (``git archive`` into a temporary folder), run by
this same script in a subprocess; *after* is this checkout.  Both in the same run,
interleaved part by part.  Timings are **CPU seconds of the process** (all its threads,
``time.process_time``) rather than wall time: on a machine shared with other jobs the work
a render does is far steadier than the time it waits.

1. Noisy hard ball (sphere H, point skeleton, Perlin fBm Φ at frequency 3, α 0.5, hard
   profile, density 20, albedo 0.8; 128², 16 spp, max_depth 8, an environment and a sun)
   in Mitsuba's ``volpath`` and ``prbvolpath``: procedural against baked-256.  Samples:
   the lanes of every ``get_scattering_coefficients`` call (a counting wrapper medium),
   so ns per sample = CPU time / samples.
2. scenes/cotton_torus.xml and scenes/skin_ground.xml (texel skins) at 96×72, 8 spp, and
   at the issue's own 96×96, 16 spp:
   procedural in ``hypertexture_volpath`` (majorant grid) against baked-256 in ``volpath``
   (the native medium's own integrator), the scene otherwise as shipped.  The majorant
   grid and the bake are built before the timed renders.
3. W of a skin (span 0.1, α 0.5, no perturbation) at 2¹⁹ points uniform in its prisms, in
   random order and the same points in Z-order (a coherent stream, as a render's
   neighbouring lanes are), on icospheres and tori from about 1k to 100k triangles.
4. The cotton torus of 2. with its torus remeshed from about 1k to 100k triangles: the
   procedural render's own growth with the triangle count.

Equal error (part 2): the two integrators do not have the same Monte Carlo noise at equal
spp (an earlier text here assumed they had).  The part also reports the pixel variance
between the timed renders of different seeds, procedural / baked, and the ratio at equal
error, time × variance (the spp, hence the time, needed for a given variance is ∝ the
variance at one spp).  The bake's bias is left out (in the baked render's favour).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SECTION = "bench_field_cost"
BEFORE = "f3d0018"
FULL = dict(ball=(128, 16, 3), scene=(96, 72, 8, 5), grid=256, points=1 << 19,
            ico=(3, 6), torus=((32, 16), (320, 160)))
# the issue's own setting (issue 17: 96×96, 16 spp), where the per-render overhead
# (Python tracing of the field, ~12 % of a 96×72×8 render) weighs less
FULL["scene_issue"] = (96, 96, 16, 3)
FULL["remesh"] = ((32, 16), (96, 48), (320, 160))
QUICK = dict(ball=(32, 4, 1), scene=(24, 18, 2, 1), grid=32, points=1 << 14,
             ico=(2,), torus=((32, 16),))
QUICK["remesh"] = ((32, 16),)
QUICK["scene_issue"] = (24, 24, 4, 1)


# -- measurements (run in the tree on PYTHONPATH) ---------------------------------------
def _cpu(fn):
    import drjit as dr
    t = time.process_time()
    out = fn()
    dr.eval(out)
    dr.sync_thread()
    return time.process_time() - t, out


def _render(scene, seed):
    import mitsuba as mi
    return _cpu(lambda: mi.render(scene, seed=seed))


def _counting(inner_dict, scene_fn):
    """Samples (lanes of get_scattering_coefficients) of one render of the scene."""
    import common                  # (this script's folder: sys.path[0] of the child)

    scene = scene_fn({"type": common.counting_medium(), "inner": inner_dict})
    medium = [s.interior_medium() for s in scene.shapes()
              if s.interior_medium() is not None][0]
    _render(scene, 7)
    return int(medium.counter[0])


def part_ball(cfg):
    import mitsuba as mi
    import mi_hypertex  # noqa: F401
    from mi_hypertex.bake import bake_medium
    res, spp, reps = cfg["ball"]
    rows = []
    for integrator in ("volpath", "prbvolpath"):
        def scene(medium):
            return mi.load_dict({
                "type": "scene", "integrator": {"type": integrator, "max_depth": 8},
                "sensor": {"type": "perspective", "fov": 34,
                           "to_world": mi.ScalarTransform4f().look_at(
                               origin=[0, 1.2, 6.2], target=[0, 0, 0], up=[0, 1, 0]),
                           "sampler": {"type": "independent", "sample_count": spp},
                           "film": {"type": "hdrfilm", "width": res, "height": res,
                                    "rfilter": {"type": "gaussian"}}},
                "env": {"type": "constant",
                        "radiance": {"type": "rgb", "value": [0.25, 0.28, 0.32]}},
                "sun": {"type": "directional", "direction": [-0.6, -0.7, -0.5],
                        "irradiance": {"type": "rgb", "value": [3.2, 3.0, 2.7]}},
                "box": {"type": "sphere", "radius": 2.0, "bsdf": {"type": "null"},
                        "interior": medium}})
        proc = {"type": "hypertexture", "boundary": {"type": "sphere"},
                "skeleton": "point 0 0 0",
                "perturbation": {"type": "noise", "frequency": 3.0}, "alpha": 0.5,
                "profile": "hard", "density": 20.0, "albedo": 0.8}
        s_proc = scene(proc)
        medium = [s.interior_medium() for s in s_proc.shapes()
                  if s.interior_medium() is not None][0]
        baked = bake_medium(medium, cfg["grid"])
        s_bake = scene(baked)
        for s in (s_proc, s_bake):
            _render(s, 0)
        tp, tb = [], []
        for r in range(reps):
            tp.append(_render(s_proc, 1 + r)[0])
            tb.append(_render(s_bake, 1 + r)[0])
        n_proc, n_bake = _counting(proc, scene), _counting(baked, scene)
        rows.append(dict(integrator=integrator, proc=min(tp), baked=min(tb),
                         ratio=min(tp) / min(tb), n_proc=n_proc, n_bake=n_bake))
        print(rows[-1], flush=True)
    return rows


def _baked_xml(path, baked, folder, scenes):
    """The scene's XML with its hypertexture medium replaced by a heterogeneous one on
    the baked grids (written as .vol files), mesh paths made absolute."""
    tree = ET.parse(path)
    for parent in tree.getroot().iter():
        for child in list(parent):
            if child.tag == "medium" and child.get("type") == "hypertexture":
                el = ET.Element("medium", type="heterogeneous")
                for k in ("id", "name"):
                    if child.get(k):
                        el.set(k, child.get(k))
                for key in ("sigma_t", "albedo"):
                    vol = ET.SubElement(el, "volume", type="gridvolume", name=key)
                    fn = os.path.join(folder, f"{key}.vol")
                    baked[key]["grid"].write(fn)
                    ET.SubElement(vol, "string", name="filename", value=fn)
                    ET.SubElement(vol, "string", name="filter_type",
                                  value=baked[key]["filter_type"])
                    t = ET.SubElement(vol, "transform", name="to_world")
                    m = np.array(baked[key]["to_world"].matrix, dtype=np.float64)
                    ET.SubElement(t, "matrix",
                                  value=" ".join(repr(float(x)) for x in m.ravel()))
                ET.SubElement(el, "float", name="scale", value=repr(baked["scale"]))
                for ph in child.findall("phase"):
                    el.append(copy.deepcopy(ph))
                i = list(parent).index(child)
                parent.remove(child)
                parent.insert(i, el)
    return _absolute(tree, folder, "baked.xml", scenes)


def _absolute(tree, folder, name, scenes, integrator=None):
    for el in tree.getroot().iter("string"):
        if el.get("name") == "filename" and el.get("value", "").startswith("meshes/"):
            el.set("value", os.path.join(scenes, el.get("value")))
    if integrator:
        for el in tree.getroot().iter("integrator"):
            el.set("type", integrator)
    out = os.path.join(folder, name)
    tree.write(out)
    return out


def part_scenes(cfg):
    import mitsuba as mi  # noqa: F401
    import mi_hypertex
    from mi_hypertex.bake import bake_medium
    scenes = os.path.join(ROOT, "scenes")       # the same scene files for both trees
    rows = []
    for (w, h, spp, reps), name in [(c, n) for c in (cfg["scene"], cfg["scene_issue"])
                                    for n in ("cotton_torus", "skin_ground")]:
        kw = {"resx": str(w), "resy": str(h), "spp": str(spp)}
        path = os.path.join(scenes, name + ".xml")
        with tempfile.TemporaryDirectory() as tmp:
            proc_path = _absolute(ET.parse(path), tmp, "proc.xml", scenes,
                                  "hypertexture_volpath")
            s_proc = mi_hypertex.load_file(proc_path, kw)
            medium = [s.interior_medium() for s in s_proc.shapes()
                      if s.interior_medium() is not None][0]
            medium.majorant_grid()
            s_bake = mi_hypertex.load_file(
                _baked_xml(path, bake_medium(medium, cfg["grid"]), tmp, scenes), kw)
            for s in (s_proc, s_bake):
                _render(s, 0)
            tp, tb, ip, ib = [], [], [], []
            for r in range(reps):
                for s, t, i in ((s_proc, tp, ip), (s_bake, tb, ib)):
                    dt, img = _render(s, 1 + r)
                    t.append(dt)
                    i.append(np.array(img)[..., :3])
        var_p, var_b = _pixel_variance(ip), _pixel_variance(ib)
        rows.append(dict(scene=name, setting=f"{w}×{h}, {spp} spp, fastest of {reps}",
                         proc=min(tp), baked=min(tb), ratio=min(tp) / min(tb),
                         variance=var_p / var_b,
                         equal_error=min(tp) * var_p / (min(tb) * var_b)))
        print(rows[-1], flush=True)
    return rows


def _pixel_variance(images):
    """Mean over the pixels of the variance between renders of different seeds: the
    Monte Carlo error of one render (the time to a given error ∝ time × variance)."""
    if len(images) < 2:
        return float("nan")
    return float(np.mean(np.var(np.stack(images), axis=0, ddof=1)))


def part_scaling(cfg):
    import drjit as dr
    import mitsuba as mi
    import mi_hypertex  # noqa: F401
    import trimesh
    from mi_hypertex.field.pseudo_implicit import Field
    from mi_hypertex.geometry.boundary import Boundary
    from mi_hypertex.geometry.skin import morton_order

    import common
    meshes = [("icosphere", trimesh.creation.icosphere(subdivisions=s)) for s in cfg["ico"]]
    meshes += [("torus", trimesh.creation.torus(1.0, 0.35, major_sections=a,
                                                minor_sections=b)) for a, b in cfg["torus"]]
    rows = []
    for kind, m in meshes:
        v, f = np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)
        mesh = mi.Mesh("h", len(v), len(f))
        params = mi.traverse(mesh)
        params["vertex_positions"] = v.ravel()
        params["faces"] = f.ravel()
        params.update()
        field = Field(Boundary(mesh), None, "skin", alpha=0.5, span=0.1, perturbation=None)
        n = cfg["points"]
        pts = common.prism_points(field.skin, 0.1, n, np.random.default_rng(0))
        pts = pts.astype(np.float32)
        row = dict(mesh=kind, triangles=len(f))
        for key, q in (("ns", pts), ("ns_coherent", pts[morton_order(pts)])):
            p = mi.Point3f(*(np.ascontiguousarray(q[:, j]) for j in range(3)))
            dr.eval(p)
            field.w(p)
            row[key] = 1e9 * min(_cpu(lambda: field.w(p))[0] for _ in range(3)) / n
        rows.append(row)
        print(rows[-1], flush=True)
    return rows


def part_remesh(cfg):
    """scenes/cotton_torus.xml with its torus (the skin's H and the opaque core) remeshed
    as trimesh tori of the same radii, about 1k to 100k triangles: the render's own
    growth with the triangle count (CPU s, fastest of the reps, interleaved)."""
    import mitsuba as mi  # noqa: F401
    import mi_hypertex
    import trimesh
    w, h, spp, reps = cfg["scene"]
    kw = {"resx": str(w), "resy": str(h), "spp": str(spp)}
    scenes = os.path.join(ROOT, "scenes")
    rows, loaded = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for a, b in cfg["remesh"]:
            m = trimesh.creation.torus(1.0, 0.35, major_sections=a, minor_sections=b)
            # the shipped torus lies in the xz plane: turn trimesh's (in xy) about x
            m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
            fn = os.path.join(tmp, f"torus_{len(m.faces)}.ply")
            m.export(fn)
            tree = ET.parse(os.path.join(scenes, "cotton_torus.xml"))
            for el in tree.getroot().iter("string"):
                if el.get("name") == "filename" and el.get("value") == "meshes/torus.ply":
                    el.set("value", fn)
            s = mi_hypertex.load_file(_absolute(tree, tmp, f"remesh_{a}.xml", scenes,
                                                "hypertexture_volpath"), kw)
            medium = [x.interior_medium() for x in s.shapes()
                      if x.interior_medium() is not None][0]
            medium.majorant_grid()
            _render(s, 0)
            loaded.append((len(m.faces), s))
        times = [[] for _ in loaded]
        for r in range(reps):
            for i, (_, s) in enumerate(loaded):
                times[i].append(_render(s, 1 + r)[0])
    for (n, _), t in zip(loaded, times):
        rows.append(dict(triangles=n, seconds=min(t)))
        print(rows[-1], flush=True)
    return rows


PARTS = {"ball": part_ball, "scenes": part_scenes, "scaling": part_scaling,
         "remesh": part_remesh}


# -- driver -----------------------------------------------------------------------------
def run_in(tree, part, quick):
    """Run one part in ``tree`` (a source folder) in a fresh process; its rows."""
    env = dict(os.environ, PYTHONPATH=tree)
    cmd = [sys.executable, os.path.abspath(__file__), "--part", part]
    if quick:
        cmd.append("--quick")
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tree)
    if out.returncode:
        raise RuntimeError(f"{part} in {tree} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--before", default=BEFORE, help="git revision of the baseline")
    ap.add_argument("--part", choices=sorted(PARTS), help=argparse.SUPPRESS)
    ap.add_argument("--parts", help="comma-separated parts to run (before and after), "
                    "printed only, RESULTS.md untouched; default: all")
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    if args.part:                       # child process: measure in the current tree
        import mitsuba as mi
        mi.set_variant("llvm_ad_rgb")
        rows = PARTS[args.part](cfg)
        print(json.dumps(rows))
        return
    sys.path.insert(0, HERE)
    import common
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    info = common.machine_info()
    results = {}
    with tempfile.TemporaryDirectory() as before:
        common.extract_tree(args.before, before)
        for part in (args.parts.split(",") if args.parts else PARTS):
            results[part] = {"before": run_in(before, part, args.quick),
                             "after": run_in(ROOT, part, args.quick)}
    if args.parts:
        print(json.dumps(results, indent=1))
        return
    body = report(results, cfg, info, args.before, common)
    print(body)
    if not args.quick:
        common.write_section(SECTION, body)


def report(results, cfg, info, before, common):
    res, spp, reps = cfg["ball"]
    w, h, sspp, sreps = cfg["scene"]
    ball = []
    for b, a in zip(results["ball"]["before"], results["ball"]["after"]):
        ball.append([a["integrator"], b["ratio"], a["ratio"],
                     1e9 * b["proc"] / b["n_proc"], 1e9 * a["proc"] / a["n_proc"],
                     1e9 * a["baked"] / a["n_bake"], a["n_proc"], a["n_bake"]])
    scenes = [[a["scene"], a["setting"], b["ratio"], a["ratio"], b["variance"], a["variance"],
               b["equal_error"], a["equal_error"], b["proc"], a["proc"], a["baked"]]
              for b, a in zip(results["scenes"]["before"], results["scenes"]["after"])]
    scale = [[a["mesh"], a["triangles"], b["ns"], a["ns"], b["ns_coherent"],
              a["ns_coherent"]]
             for b, a in zip(results["scaling"]["before"], results["scaling"]["after"])]
    rb, ra = results["remesh"]["before"], results["remesh"]["after"]
    remesh = [[a["triangles"], b["seconds"], a["seconds"], b["seconds"] / rb[0]["seconds"],
               a["seconds"] / ra[0]["seconds"]] for b, a in zip(rb, ra)]
    lines = [
        "## Field cost inside renders: procedural vs baked-256 native, skins per sample "
        "(`bench_field_cost.py`)",
        "",
        f"`{common.command_line()}`. {common.machine_markdown(info)} *Before*: the tree of "
        f"`{before}`, *after*: this commit, measured in the same run (CPU seconds of the "
        "process, which a shared machine disturbs far less than wall time).",
        "",
        f"Noisy hard ball (sphere H, point skeleton, Perlin fBm Φ at frequency 3, α 0.5, "
        f"hard profile, density 20), {res}², {spp} spp, fastest of {reps}: time of the "
        f"procedural medium / time of the same field baked to {cfg['grid']}³ for the native "
        "`heterogeneous` medium, in Mitsuba's own integrators; ns per medium sample "
        "(CPU time / lanes of `get_scattering_coefficients`).",
        "",
        common.markdown_table(["integrator", "ratio before", "ratio after",
                               "ns/sample before", "ns/sample after",
                               "ns/sample baked", "samples", "samples baked"], ball),
        "",
        f"Texel-skin scenes at {w}×{h}, {sspp} spp, fastest of {sreps}, and at the issue's "
        "own setting (96×96, 16 spp, where the fixed per-render overhead weighs less): "
        "procedural in "
        f"`hypertexture_volpath` (majorant grid, built before timing) / baked-{cfg['grid']} "
        "in `volpath`: the time ratio at equal spp; the variance ratio (pixel variance "
        "between the timed seeds' renders, procedural / baked); and the ratio at equal "
        "error, time × variance (the time to a given Monte Carlo error is ∝ time × "
        "variance; the bake's own bias is not counted, in its favour).",
        "",
        common.markdown_table(["scene", "setting", "ratio before", "ratio after",
                               "variance before",
                               "variance after", "equal error before", "equal error after",
                               "procedural s before", "procedural s after", "baked s"],
                              scenes),
        "",
        f"W of a skin (span 0.1, α 0.5, no perturbation) at {cfg['points']} points uniform "
        "in its prisms, in random order and the same points in Z-order (coherent, as a "
        "render's neighbouring lanes); CPU ns per sample, fastest of 3.",
        "",
        common.markdown_table(["mesh", "triangles", "ns/sample before", "ns/sample after",
                               "coherent before", "coherent after"], scale),
        "",
        f"scenes/cotton_torus.xml at {w}×{h}, {sspp} spp with its torus (H and the opaque "
        "core) remeshed as trimesh tori of the same radii: CPU s of the procedural render, "
        f"fastest of {sreps}; growth: over the smallest mesh's time.",
        "",
        common.markdown_table(["triangles", "render s before", "render s after",
                               "growth before", "growth after"], remesh),
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
