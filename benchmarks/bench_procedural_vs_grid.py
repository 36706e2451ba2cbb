"""Procedural ``hypertexture`` medium vs. the same field baked into Mitsuba's native
``heterogeneous`` medium (gridvolumes of 64³, 128³, 256³).

For an analytic boundary (the fur ball of scenes/fur_ball.xml: unit sphere, point
skeleton, Worley noise at R) and for the closed teapot mesh (its skeleton, fBm Perlin
noise at P), the same scene is rendered by each method at several spp and compared with a
high-spp procedural reference: seconds (after a warm-up render; compile time reported
apart), RMSE, grid memory.  Also measured: the bare field's throughput in a standalone
Dr.Jit kernel, per component, against the cost per medium sample inside a render (counted
exactly by a wrapper medium that atomically counts the lanes of every
``get_scattering_coefficients`` call).

Both variants of a scene come from one XML file: the baked one is the same file with only
the ``hypertexture`` medium element replaced by a ``heterogeneous`` one on the grids
(written as .vol files to a temporary folder); the teapot's XML is written by this script.

    python benchmarks/bench_procedural_vs_grid.py            # full, writes RESULTS.md + PNG
    python benchmarks/bench_procedural_vs_grid.py --quick    # smoke run (< 1 min), to a temp dir

See the generated section of benchmarks/RESULTS.md for the method and the caveats.
"""

from __future__ import annotations

import argparse
import copy
import gc
import os
import shutil
import sys
import tempfile
import time
import xml.etree.ElementTree as ET

import numpy as np

if "--warm-cache" not in sys.argv:
    # A cold, private kernel cache, so that the compile column is a real compile (set
    # before Dr.Jit initialises).
    os.environ["DRJIT_CACHE_DIR"] = tempfile.mkdtemp(prefix="bench_pvg_kernels_")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

import mi_hypertex  # noqa: E402,F401  (variant + plugins)
from mi_hypertex.bake import bake_medium  # noqa: E402
from mi_hypertex.field.projection import project_closest  # noqa: E402

SECTION = "bench_procedural_vs_grid"
MESHES = os.path.join(common.ROOT, "scenes", "meshes")

FULL = dict(res=64, ladder=(4, 16, 64), ref_spp=192, ref_pass=64, grids=(64, 128, 256),
            count_spp=2, throughput_n=1 << 20, reps={4: 2, 16: 2, 64: 2})
QUICK = dict(res=24, ladder=(4, 8), ref_spp=32, ref_pass=16, grids=(16, 32),
             count_spp=1, throughput_n=1 << 16, reps={4: 2})


# -- scenes ------------------------------------------------------------------------------
# The teapot scene (unless the repository ships one): the closed teapot mesh as H, its
# skeleton, fBm Perlin noise at P; a null-BSDF cube container sized to the medium's bbox.
TEAPOT_XML = """<scene version="3.0.0">
    <default name="spp" value="16"/>
    <default name="resx" value="128"/>
    <default name="resy" value="128"/>
    <integrator type="volpath"><integer name="max_depth" value="8"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="1.2, 3.0, 6.6" target="0.15, 0.75, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$resx"/><integer name="height" value="$resy"/>
            <rfilter type="gaussian"/></film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="0.25, 0.28, 0.32"/></emitter>
    <emitter type="directional">
        <vector name="direction" value="-0.5, -0.8, -0.4"/><rgb name="irradiance" value="3.2, 3.0, 2.7"/>
    </emitter>
    <shape type="cube">
        <transform name="to_world"><scale value="{half}"/><translate value="{centre}"/></transform>
        <bsdf type="null"/>
        <medium type="hypertexture" name="interior">
            <shape type="ply" name="boundary"><string name="filename" value="{meshes}/teapot.ply"/></shape>
            <string name="skeleton" value="{meshes}/teapot_skeleton.obj"/>
            <texture type="noise" name="perturbation">
                <string name="basis" value="perlin"/>
                <string name="fractal" value="fbm"/>
                <integer name="octaves" value="4"/>
                <float name="frequency" value="5"/>
                <integer name="seed" value="7"/>
            </texture>
            <float name="alpha" value="0.5"/>
            <string name="phi_at" value="point"/>
            <string name="profile" value="linear"/>
            <float name="density" value="25"/>
            <rgb name="albedo" value="0.85, 0.6, 0.35"/>
            <phase type="hg"><float name="g" value="0.2"/></phase>
        </medium>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="8"/><rotate x="1" angle="-90"/><translate y="{floor}"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.45, 0.45, 0.42"/></bsdf>
    </shape>
</scene>
"""


def teapot_xml(folder):
    """Write TEAPOT_XML with its container fitted to the medium's bounds; its path."""
    probe = mi.load_dict({"type": "hypertexture", "alpha": 0.5,
                          "boundary": {"type": "ply", "filename": os.path.join(MESHES, "teapot.ply")},
                          "skeleton": os.path.join(MESHES, "teapot_skeleton.obj"),
                          "perturbation": {"type": "uniform", "value": 0.0}})
    lo, hi = np.array(probe.bbox().min), np.array(probe.bbox().max)
    fmt = lambda v: ", ".join(f"{x:.5f}" for x in v)  # noqa: E731
    text = TEAPOT_XML.format(half=fmt((hi - lo) / 2 * 1.01 + 0.02), centre=fmt((lo + hi) / 2),
                             meshes=MESHES, floor=f"{lo[1] - 0.05:.5f}")
    path = os.path.join(folder, "teapot.xml")
    with open(path, "w") as f:
        f.write(text)
    return path


def scene_specs(folder):
    """name -> (XML path, description).  Scenes are loaded at their own defaults except
    resx, resy and spp."""
    specs = {"fur_ball": (os.path.join(common.ROOT, "scenes", "fur_ball.xml"),
                          "the fur ball of `scenes/fur_ball.xml` at its defaults (unit sphere H, "
                          "point skeleton, Worley Φ(R))")}
    if all(os.path.exists(os.path.join(MESHES, f)) for f in ("teapot.ply", "teapot_skeleton.obj")):
        specs["teapot"] = (teapot_xml(folder),
                           "the closed teapot mesh `scenes/meshes/teapot.ply` as H with "
                           "`teapot_skeleton.obj`, fBm Perlin Φ(P) (4 octaves, 5 cells/unit), "
                           "α = 0.5, linear profile, density 25, volpath max_depth 8 (scene "
                           "written by the benchmark, `TEAPOT_XML`)")
    return specs


def _medium_element(tree, medium_type):
    for parent in tree.getroot().iter():
        for child in parent:
            if child.tag == "medium" and child.get("type") == medium_type:
                return parent, child
    raise ValueError(f"no '{medium_type}' medium in the scene")


def variant_xml(xml_path, folder, tag, replace, medium_type="hypertexture"):
    """A copy of the scene in ``folder`` whose (first) ``medium_type`` medium element is
    replaced by ``replace(element)``."""
    tree = ET.parse(xml_path)
    parent, med = _medium_element(tree, medium_type)
    new = replace(med)
    index = list(parent).index(med)
    parent.remove(med)
    parent.insert(index, new)
    path = os.path.join(folder, f"{tag}.xml")
    tree.write(path)
    return path


def heterogeneous_element(baked, original, folder, tag):
    """<medium type="heterogeneous"> on the grids of ``bake_medium`` (written as .vol
    files), with the original medium's phase element."""
    el = ET.Element("medium", type="heterogeneous", name=original.get("name", "interior"))
    for key in ("sigma_t", "albedo"):
        vol = ET.SubElement(el, "volume", type="gridvolume", name=key)
        filename = os.path.join(folder, f"{tag}_{key}.vol")
        baked[key]["grid"].write(filename)
        ET.SubElement(vol, "string", name="filename", value=filename)
        ET.SubElement(vol, "string", name="filter_type", value=baked[key]["filter_type"])
        t = ET.SubElement(vol, "transform", name="to_world")
        m = np.array(baked[key]["to_world"].matrix, dtype=np.float64)
        ET.SubElement(t, "matrix", value=" ".join(repr(float(x)) for x in m.ravel()))
    ET.SubElement(el, "float", name="scale", value=repr(baked["scale"]))
    for phase in original.findall("phase"):
        el.append(copy.deepcopy(phase))
    return el


def counting_element(inner):
    """<medium type=common.counting_medium()> around a copy of ``inner`` (same phase)."""
    el = ET.Element("medium", type=common.counting_medium(),
                    name=inner.get("name", "interior"))
    nested = copy.deepcopy(inner)
    nested.set("name", "inner")
    el.append(nested)
    for phase in inner.findall("phase"):
        el.append(copy.deepcopy(phase))
    return el


def load(path, res, spp=4):
    """The scene at ``res``² and ``spp``, rendered by Mitsuba's ``volpath`` (the method):
    a scene that declares an ``integrator`` default (``scenes/fur_ball.xml`` defaults to
    ``hypertexture_volpath``) gets ``volpath`` through it."""
    with open(path) as f:
        declares = '<default name="integrator"' in f.read()
    extra = {"integrator": "volpath"} if declares else {}
    return mi_hypertex.load_file(path, resx=res, resy=res, spp=spp, **extra)


def interior_of(scene):
    return next(s.interior_medium() for s in scene.shapes() if s.interior_medium() is not None)


# -- standalone throughput ----------------------------------------------------------------
def throughput(fn, n, reps=3):
    """Evaluations per second of ``fn()`` (n lanes, outputs evaluated), compile excluded."""
    common.timed(fn)                                   # compile (or disk-cache hit)
    best = min(common.timed(fn)[1] for _ in range(reps))
    return n / best


def field_throughput(medium, baked_media, n, seed=5):
    lo, hi = np.array(medium.bbox().min), np.array(medium.bbox().max)
    pts = np.random.default_rng(seed).uniform(lo, hi, size=(n, 3)).astype(np.float32)
    p = mi.Point3f(*(mi.Float(np.ascontiguousarray(pts[:, k])) for k in range(3)))
    mei = dr.zeros(mi.MediumInteraction3f, n)
    mei.p = p
    dr.eval(p, mei)
    f = medium.field
    n_prims = sum(f.primitives.counts.values())
    rows = {f"closest point G on S ({n_prims} primitives)": lambda: f.primitives.closest(p)[1],
            "projection G, R (the above + ray cast of H)":
            lambda: project_closest(f.primitives, f.boundary, p).gr}
    if f.perturbation is not None:
        q = f.eval(p).r if f.phi_at == "boundary" else p
        dr.eval(q)
        rows["noise Φ alone"] = lambda: f.perturbation(q)
    rows["W = field.eval(p).w (all of the above)"] = lambda: f.eval(p).w
    rows["procedural get_scattering_coefficients"] = \
        lambda: medium.get_scattering_coefficients(mei)[2]
    for name, m in baked_media.items():
        rows[f"{name} get_scattering_coefficients"] = \
            lambda m=m: m.get_scattering_coefficients(mei)[2]
    return {k: throughput(fn, n) for k, fn in rows.items()}


# -- one scene ---------------------------------------------------------------------------------
def block_means(img, block):
    """nan-mean over block×block tiles and the channels → (H/block, W/block)."""
    h, w = img.shape[0] // block, img.shape[1] // block
    t = img[:h * block, :w * block].reshape(h, block, w, block, -1)
    return np.nanmean(t, axis=(1, 3, 4))


def floor_text(b2, se):
    """The bias floor, or an upper bound where bias² is within 2 standard errors of 0."""
    if b2 < 2 * se:
        return f"< {np.sqrt(max(b2, 0) + 2 * se):.2g}"
    return f"{np.sqrt(b2):.3g} ± {se / (2 * np.sqrt(b2)):.1g}"


def finite_pixels(img):
    """img with non-finite pixels (any channel) set to NaN, and their count."""
    bad = ~np.isfinite(img).all(axis=-1)
    out = img.copy()
    out[bad] = np.nan
    return out, int(bad.sum())


def rss():
    """Resident memory after returning Dr.Jit's cached allocations to the system."""
    gc.collect()
    dr.sync_thread()
    dr.flush_malloc_cache()
    return common.rss_mib()


def run_scene(name, spec, cfg, folder, log):
    xml_path, what = spec
    res, out = cfg["res"], {"name": name, "what": what, "methods": {}}
    mi.file_resolver().prepend(os.path.dirname(xml_path))
    rss0 = rss()
    t0 = time.perf_counter()
    proc = load(xml_path, res)
    medium = interior_of(proc)           # the medium object that the bakes sample
    scenes = {"procedural": proc}
    paths = {"procedural": xml_path}
    meta = {"procedural": dict(grid_bytes=0, load_s=time.perf_counter() - t0, bake_s=0.0,
                               rss_load_mib=rss() - rss0,
                               majorant=float(medium.density[0]))}
    baked_media = {}
    bake_medium(medium, 2)                     # compile the bake kernel (shared by all sizes)
    for r in cfg["grids"]:
        key = f"baked-{r}"
        rss1 = rss()
        (d, bake_s) = common.timed(bake_medium, medium, r)
        grid_bytes = sum(np.array(d[k]["grid"]).nbytes for k in ("sigma_t", "albedo"))
        if r == max(cfg["grids"]):
            out["occupancy"] = float(np.mean(np.array(d["sigma_t"]["grid"])))
        paths[key] = variant_xml(xml_path, folder, f"{name}_{key}",
                                 lambda el: heterogeneous_element(d, el, folder, f"{name}_{key}"))
        del d
        gc.collect()
        t1 = time.perf_counter()
        scenes[key] = load(paths[key], res)
        load_s = time.perf_counter() - t1
        baked_media[key] = interior_of(scenes[key])
        meta[key] = dict(grid_bytes=grid_bytes, bake_s=bake_s, load_s=load_s,
                         rss_load_mib=rss() - rss1,
                         majorant=float(baked_media[key].get_majorant(
                             dr.zeros(mi.MediumInteraction3f))[0][0]))
        log(f"  {key}: baked in {bake_s:.2f} s, {grid_bytes / 2**20:.0f} MiB of grids")

    # Warm-up (compile) renders first: the kernel of every scene at the ladder's spp.
    rows = {m: {"meta": meta[m], "rungs": {}} for m in scenes}
    for m, sc in scenes.items():
        info = {}
        with common.KernelLog() as kl, common.stopwatch(info, "warm_s"):
            common.render(sc, cfg["ladder"][0], seed=9999)
        rows[m]["meta"].update(warm_s=info["warm_s"], codegen_s=kl.codegen_s,
                               compiled=kl.compiled, nonfinite=0, recompiles=0,
                               kernel_ops=kl.largest().get("operation_count", 0))

    # Reference: procedural, ref_spp in passes (own seeds); per-pixel variance of its mean.
    passes = cfg["ref_spp"] // cfg["ref_pass"]
    t1 = time.perf_counter()
    ref_imgs, ref_bad = [], 0
    for i in range(passes):
        img, bad = finite_pixels(common.render(proc, cfg["ref_pass"], seed=1000 + i))
        ref_imgs.append(img)
        ref_bad += bad
    ref = np.nanmean(ref_imgs, axis=0)
    var_ref = float(np.nanmean(np.nanvar(ref_imgs, axis=0, ddof=1))) / passes
    out["ref"] = dict(spp=cfg["ref_spp"], passes=passes, seconds=time.perf_counter() - t1,
                      image=ref, var=var_ref, nonfinite=ref_bad)
    log(f"  reference: {cfg['ref_spp']} spp in {out['ref']['seconds']:.1f} s")

    # The ladder, interleaving the methods at every rung.  A render that compiled a
    # kernel (Mitsuba traces some spp values differently) is not timed: render again.
    for spp in cfg["ladder"]:
        for m, sc in scenes.items():
            imgs, secs = [], []
            reps = cfg["reps"].get(spp, 1)
            if spp == cfg["ladder"][-1] and m not in ("procedural", f"baked-{max(cfg['grids'])}"):
                reps = 1                         # repeats at the top rung: the target pair only
            for rep in range(reps):
                while True:
                    d = {}
                    with common.KernelLog() as kl, common.stopwatch(d):
                        img = common.render(sc, spp, seed=10 * spp + rep)
                    if not kl.compiled:
                        break
                    rows[m]["meta"]["recompiles"] += 1
                secs.append(d["seconds"])
                img, bad = finite_pixels(img)
                rows[m]["meta"]["nonfinite"] += bad
                imgs.append(img)
            mse = float(np.mean([np.nanmean((i - ref) ** 2) for i in imgs]))
            var = float(np.nanmean((imgs[0] - imgs[1]) ** 2) / 2) if len(imgs) > 1 else None
            blocks = np.mean([block_means((i - ref) ** 2, 8) for i in imgs], axis=0)
            rows[m]["rungs"][spp] = dict(seconds=min(secs), all_seconds=secs, mse=mse, var=var,
                                         rmse=np.sqrt(mse), image=imgs[0], blocks=blocks)
            log(f"  {m:>12} {spp:4d} spp: {min(secs):7.2f} s  RMSE {np.sqrt(mse):.4f}")
    for m in scenes:
        meta_m, rungs = rows[m]["meta"], rows[m]["rungs"]
        meta_m["compile_s"] = max(meta_m["warm_s"] - rungs[cfg["ladder"][0]]["seconds"], 0.0)
        meta_m["all_seconds"] = {s: r["all_seconds"] for s, r in rungs.items()}
        # noise constant c (pixel variance = c / spp) from the rungs rendered twice
        cs = [r["var"] * s for s, r in rungs.items() if r["var"] is not None]
        c = float(np.mean(cs)) if cs else float("nan")
        meta_m["noise_c"] = c
        for s, r in rungs.items():
            r["rmse_truth"] = float(np.sqrt(max(r["mse"] - var_ref, 0.0)))
            r["bias2"] = r["mse"] - var_ref - c / s
        top = rungs[max(rungs)]
        meta_m["floor2"] = top["bias2"]
        meta_m["floor"] = float(np.sqrt(max(meta_m["floor2"], 0.0)))
        # standard error of bias² from the spread over 8×8-pixel blocks
        b = top["blocks"][np.isfinite(top["blocks"])]
        meta_m["floor2_se"] = float(np.std(b, ddof=1) / np.sqrt(len(b)))

    # Medium samples per render, counted (cheap spp, own seed), through the same XML.
    for m in scenes:
        cpath = variant_xml(paths[m], folder, f"{name}_{m}_counted", counting_element,
                            "hypertexture" if m == "procedural" else "heterogeneous")
        counted = load(cpath, res)
        common.render(counted, cfg["count_spp"], seed=77)
        rows[m]["meta"]["samples_per_spp"] = int(interior_of(counted).counter[0]) / cfg["count_spp"]
        del counted
        gc.collect()
    out["methods"] = rows

    # Standalone kernels.
    out["throughput"] = field_throughput(medium, baked_media, cfg["throughput_n"])
    del scenes, proc, medium, baked_media
    gc.collect()
    for f in os.listdir(folder):                 # the grids' .vol files
        if f.startswith(name + "_") and f.endswith(".vol"):
            os.remove(os.path.join(folder, f))
    return out


# -- report -------------------------------------------------------------------------------------
def report(results, cfg, info, png_name, quick):
    top = f"baked-{max(cfg['grids'])}"
    L = ["## Procedural medium vs. baked grids (`bench_procedural_vs_grid.py`)\n",
         common.machine_markdown(info) + "\n",
         f"Command: `{common.command_line()}` (total {results['total_s']:.0f} s, process "
         f"peak RSS {results['peak_rss_mib']:.0f} MiB).\n"]
    if quick:
        L.append("**Quick smoke run: tiny sizes, the numbers mean nothing.**\n")
    L.append(
        "Method. Each scene is rendered by `volpath` at "
        f"{cfg['res']}×{cfg['res']} pixels (a) with the procedural `hypertexture` medium and (b) "
        "with Mitsuba's `heterogeneous` medium on the same field baked by "
        "`mi_hypertex.bake.bake_medium` (σt/density and albedo sampled at the voxel centres "
        "of `medium.bbox()`, trilinear, `scale` = density, same phase): the scene's XML with "
        "only the medium element replaced. *seconds*: wall time of one `mi.render` after a "
        "warm-up render of the same scene, ended by `dr.sync_thread()`; the fastest of two "
        f"renders at {', '.join(map(str, cfg['reps']))} spp (at the top rung only for "
        f"procedural and {top}, one render for the others); the methods are "
        "interleaved at every rung. The warm-up's extra time is the *compile* column "
        "(tracing + LLVM, or a kernel-cache hit). *RMSE*: over all pixels and RGB channels "
        f"against a procedural reference of {cfg['ref_spp']} spp ({cfg['ref_spp'] // cfg['ref_pass']} "
        f"passes of {cfg['ref_pass']} spp, seeds distinct from the ladder's). *RMSE vs truth* "
        "removes the reference's own noise, √(MSE − v_ref), v_ref being the per-pixel "
        "variance of the reference's mean estimated from its passes. *floor*: the method's "
        "bias, √(MSE − v_ref − c/spp) at its highest spp, with c/spp its own noise variance "
        "(c from the pairs of renders); ± is the standard error from the spread over 8×8-pixel "
        "blocks, and where the bias² is within two standard errors of 0 an upper bound "
        "is given. The procedural medium is the reference's own estimator: its floor is 0. Non-finite pixels (a NaN/Inf sample spreads over the "
        "Gaussian filter's footprint) are counted and left out of the means. Timings on this "
        "shared 2-core machine are noisy (other jobs may run): compare ratios in one table.\n")
    for res in results["scenes"]:
        rows, ladder = res["methods"], cfg["ladder"]
        L.append(f"### {res['name']}\n\n{res['what'][0].upper() + res['what'][1:]}.\n")
        occ = res.get("occupancy", float("nan"))
        L.append(f"Reference: {res['ref']['spp']} spp in {res['ref']['seconds']:.0f} s, "
                 f"√v_ref = {np.sqrt(res['ref']['var']):.3g}, "
                 f"{res['ref']['nonfinite']} non-finite pixels. Mean σt over the bbox = "
                 f"{100 * occ:.1f} % of the procedural majorant (from the {top} grid): with a "
                 f"global majorant, roughly {100 * (1 - occ):.0f} % of the tracking steps "
                 "through the bbox are null collisions.\n")
        hdr = ["method", "spp", "seconds", "(each render)", f"÷ {top} seconds", "RMSE",
               "RMSE vs truth"]
        table = []
        for m, r in rows.items():
            for s, g in sorted(r["rungs"].items()):
                ref_s = rows[top]["rungs"][s]["seconds"]
                each = " / ".join(f"{x:.3g}" for x in g["all_seconds"])
                table.append([m, s, g["seconds"], each, g["seconds"] / ref_s, g["rmse"],
                              g["rmse_truth"]])
        L.append(common.markdown_table(hdr, table) + "\n")
        hdr = ["method", "grid MiB", "bake s", "compile s", "RSS growth at load MiB",
               "majorant", "medium samples / spp", "floor (bias)", "non-finite px",
               "untimed recompiles"]
        table = [[m, r["meta"]["grid_bytes"] / 2 ** 20, r["meta"]["bake_s"], r["meta"]["compile_s"],
                  r["meta"]["rss_load_mib"], r["meta"]["majorant"], r["meta"]["samples_per_spp"],
                  floor_text(r["meta"]["floor2"], r["meta"]["floor2_se"]), r["meta"]["nonfinite"],
                  r["meta"]["recompiles"]]
                 for m, r in rows.items()]
        L.append(common.markdown_table(hdr, table) + "\n")
        tp = res["throughput"]
        L.append(f"Standalone Dr.Jit kernels on {cfg['throughput_n']} random points in the "
                 "medium's bbox (outputs evaluated with `dr.eval` + `dr.sync_thread()`, best "
                 "of 3 after a compile run):\n")
        L.append(common.markdown_table(["kernel", "M evals/s", "ns / eval"],
                                       [[k, v / 1e6, 1e9 / v] for k, v in tp.items()]) + "\n")
        s_top = ladder[-1]
        hdr = ["method", f"render s at {s_top} spp", "medium samples", "ns / sample in render",
               "standalone ns / sample", "share of render in medium evals"]
        table = []
        for m, r in rows.items():
            n = r["meta"]["samples_per_spp"] * s_top
            t = r["rungs"][s_top]["seconds"]
            key = f"{m} get_scattering_coefficients"
            alone = 1e9 / tp[key] if key in tp else float("nan")
            table.append([m, t, float(n), 1e9 * t / n, alone, n * alone * 1e-9 / t])
        L.append("Cost per medium sample inside a render: render time divided by the number "
                 "of points at which the medium was evaluated (`get_scattering_coefficients` "
                 "lanes: the free-flight and the shadow-ray tracking steps), counted exactly in "
                 f"a separate {cfg['count_spp']}-spp render by a forwarding medium that adds every "
                 "active lane to an atomic counter, scaled to the rung's spp. The last column, "
                 "samples × standalone cost ÷ render time, is the part of the render that the "
                 "medium evaluations themselves explain; the rest is the integrator's work per "
                 "tracking step (one iteration of volpath's loop each).\n")
        L.append(common.markdown_table(hdr, table) + "\n")
        ratios = [rows["procedural"]["rungs"][s]["seconds"] / rows[top]["rungs"][s]["seconds"]
                  for s in ladder]
        floors = {m: floor_text(r["meta"]["floor2"], r["meta"]["floor2_se"])
                  for m, r in rows.items()}
        L.append(f"Target (procedural within 1.5× of {top} at equal spp): ratios "
                 + ", ".join(f"{x:.2f}× at {s} spp" for x, s in zip(ratios, ladder))
                 + (" — **met**." if max(ratios) <= 1.5 else " — **not met**.")
                 + " Error floors: " + ", ".join(f"{m} {f}" for m, f in floors.items())
                 + f"; grid memory of {top}: {rows[top]['meta']['grid_bytes'] / 2**20:.0f} MiB, "
                 "procedural: none. Per medium sample inside the render: procedural "
                 f"{table[0][3]:.0f} ns, {top} {table[-1][3]:.0f} ns; standalone "
                 f"{table[0][4]:.0f} ns and {table[-1][4]:.0f} ns.\n")
    L.append(f"![RMSE against seconds]({png_name})\n")
    L.append("Kernels were compiled into a cold private cache (`DRJIT_CACHE_DIR`), so "
             "*compile* is a real compile; renders that compiled a kernel during the "
             "ladder (none expected: 4, 16, 64 spp share one kernel) were repeated, untimed.\n")
    return "\n".join(L)


def plot(results, cfg, path):
    import matplotlib
    import matplotlib.ticker
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = len(results["scenes"])
    fig, axes = plt.subplots(1, n, figsize=(6 * n, 4.6), squeeze=False)
    for ax, res in zip(axes[0], results["scenes"]):
        for m, r in res["methods"].items():
            spp = sorted(r["rungs"])
            t = [r["rungs"][s]["seconds"] for s in spp]
            e = [r["rungs"][s]["rmse_truth"] for s in spp]
            line, = ax.loglog(t, e, "o-", label=m)
            for s, x, y in zip(spp, t, e):
                ax.annotate(str(s), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
            if m != "procedural" and r["meta"]["floor2"] > 2 * r["meta"]["floor2_se"]:
                ax.axhline(r["meta"]["floor"], color=line.get_color(), ls=":", lw=1)
        ax.set_xlabel("render seconds (compile excluded)")
        ax.set_ylabel(f"RMSE vs {res['ref']['spp']}-spp procedural reference (ref. noise removed)")
        ax.set_title(f"{res['name']} ({cfg['res']}², labels: spp; dotted: resolved bias floors)",
                     fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        for axis in (ax.xaxis, ax.yaxis):       # labels at 1, 2, 3, 5 × 10^k
            axis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 3.0, 5.0)))
            axis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%.3g"))
            axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run")
    ap.add_argument("--out", help="folder for RESULTS.md and the PNG (default: benchmarks/, "
                                  "or a temporary folder with --quick)")
    ap.add_argument("--scenes", default="fur_ball,teapot", help="comma-separated subset")
    ap.add_argument("--warm-cache", action="store_true", help="use Dr.Jit's usual on-disk "
                    "kernel cache (default: a cold private one, so compile times are real)")
    ap.add_argument("--ref-spp", type=int, help="reference spp (default: 192, quick: 32)")
    ap.add_argument("--save-images", action="store_true", help="also write EXRs of the "
                    "reference and the top-spp images to --out")
    args = ap.parse_args(argv)
    cfg = dict(QUICK if args.quick else FULL)
    if args.ref_spp:
        cfg["ref_spp"] = max(args.ref_spp // cfg["ref_pass"], 2) * cfg["ref_pass"]
    out_dir = args.out or (tempfile.mkdtemp(prefix="bench_pvg_") if args.quick else common.HERE)
    os.makedirs(out_dir, exist_ok=True)
    info = common.machine_info()
    print(common.machine_markdown(info))
    t0 = time.perf_counter()
    work = tempfile.mkdtemp(prefix="bench_pvg_work_")    # variant XMLs and .vol grids
    specs = scene_specs(work)
    results = {"scenes": []}
    for name in args.scenes.split(","):
        if name not in specs:
            print(f"skipping scene '{name}' (missing files)")
            continue
        print(f"{name}:")
        res = run_scene(name, specs[name], cfg, work, lambda s: print(s, flush=True))
        results["scenes"].append(res)
        if args.save_images:
            mi.Bitmap(res["ref"]["image"].astype(np.float32)).write(
                os.path.join(out_dir, f"pvg_{name}_ref.exr"))
            for m, r in res["methods"].items():
                top = max(r["rungs"])
                mi.Bitmap(r["rungs"][top]["image"].astype(np.float32)).write(
                    os.path.join(out_dir, f"pvg_{name}_{m}_{top}spp.exr"))
    shutil.rmtree(work, ignore_errors=True)
    if "DRJIT_CACHE_DIR" in os.environ and "bench_pvg_kernels_" in os.environ["DRJIT_CACHE_DIR"]:
        shutil.rmtree(os.environ["DRJIT_CACHE_DIR"], ignore_errors=True)
    results["total_s"] = time.perf_counter() - t0
    results["peak_rss_mib"] = common.peak_rss_mib()
    png = "procedural_vs_grid.png"
    plot(results, cfg, os.path.join(out_dir, png))
    text = report(results, cfg, info, png, args.quick)
    common.write_section(SECTION, text, os.path.join(out_dir, "RESULTS.md"))
    print(text)
    print(f"wrote {os.path.join(out_dir, 'RESULTS.md')} and {png} in {results['total_s']:.0f} s")


if __name__ == "__main__":
    main()
