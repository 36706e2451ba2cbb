"""Hard hypertextures: the extracted mesh (``hypertexture_surface`` + ``path``) against
the paper's ray-marcher (``hypertexture_raymarch``), error against run time (issue 3 §4).

    python benchmarks/bench_surface_vs_raymarch.py            # full, writes RESULTS.md + PNG
    python benchmarks/bench_surface_vs_raymarch.py --quick    # smoke run into a temp folder

Scenes: the bumpy ball (scenes/bumpy_ball.xml's field: unit sphere H, point skeleton,
Worley Φ at R) and the teapot with holes (scenes/teapot_holes.xml's field).  Same camera,
lights and BSDFs as the XML files, at a small image size.

Reference: the ray-marcher at a very fine step (bbox diagonal / 2048, 24 bisections).
* Exact-surface samples: its ``first_hit`` along random rays from outside the bounds
  towards random points of the central half of the box (points on the exact W = 0 surface
  that are visible from outside; not area-uniform).
* Distances: exact → mesh is the exact point-to-triangle distance (candidate triangles:
  those around the 8 nearest mesh vertices); mesh → exact is the distance from the mesh
  vertices and face centroids (the centroids carry the chordal error) to the nearest
  exact-surface sample (k-d tree).  The latter is an upper bound of the true distance,
  too large by at most about the sampling spacing (printed: median nearest-neighbour
  distance among the exact samples).  (A first-order |W|/|∇W| estimate is not used: W
  jumps on the closest projection's equidistant sets, marching cubes bridges the jumps
  with walls, and |W|/|∇W| on those walls is meaningless.)  Hausdorff = max of both
  directions, Chamfer = mean of the two directions' means.  *Far area*: fraction of the
  mesh area whose face centroids lie more than 5 cells from every exact sample.
* Images: ``max_depth`` 2 (direct lighting, shadow rays through the field) for every
  method, the same spp and seed, so that camera, light and BSDF samples coincide and the
  RMSE measures geometry and shading normals, not Monte Carlo noise.
* Missed features: one camera ray per pixel centre of a 2× finer grid; a ray is *wrong*
  when the reference hits the object (before the ground plane) and the method misses it
  or hits more than ``tol`` (diagonal / 512) away along the ray, or the method hits where
  the reference does not.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

import mi_hypertex  # noqa: E402,F401  (variant + plugins)

SECTION = "bench_surface_vs_raymarch"
MESHES = os.path.join(common.ROOT, "scenes", "meshes")

FULL = dict(width=64, spp=8, resolutions=(64, 128, 256, 512), steps=(64, 128, 256, 512),
            ref_step=2048, n_exact=200000, miss_scale=2)
QUICK = dict(width=32, spp=4, resolutions=(32, 64), steps=(64, 256), ref_step=1024,
             n_exact=2000, miss_scale=1)


# -- scenes ------------------------------------------------------------------------------
def scene_specs():
    bumpy = dict(
        medium={"type": "hypertexture", "boundary": {"type": "sphere"},
                "skeleton": "point 0 0 0",
                "perturbation": {"type": "noise", "basis": "worley", "fractal": "none",
                                 "frequency": 5.0, "amplitude": 1.6, "seed": 7},
                "alpha": 0.5, "phi_at": "boundary"},
        bsdf={"type": "roughplastic", "alpha": 0.12,
              "diffuse_reflectance": {"type": "rgb", "value": [0.62, 0.16, 0.08]}},
        look=([0, 1.6, 6.0], [0, -0.05, 0]), aspect=256 / 320,
        sky=[0.22, 0.24, 0.28], sun=[-0.55, -0.75, -0.4], ground_y=-1.5,
        ground_rgb=[0.45, 0.45, 0.42], safe=True)
    teapot = dict(
        medium={"type": "hypertexture",
                "boundary": {"type": "ply", "filename": os.path.join(MESHES, "teapot.ply")},
                "skeleton": os.path.join(MESHES, "teapot_skeleton.obj"),
                "perturbation": {"type": "noise", "basis": "worley",
                                 "fractal": "squared_turbulence", "octaves": 1,
                                 "frequency": 5.0, "amplitude": 1.5, "seed": 5},
                "alpha": 0.25, "phi_at": "point"},
        bsdf={"type": "roughconductor", "material": "Au", "alpha": 0.12},
        look=([1.2, 3.0, 7.0], [0.1, 0.75, 0]), aspect=256 / 384,
        sky=[0.3, 0.32, 0.36], sun=[-0.5, -0.8, -0.35], ground_y=-0.05,
        ground_rgb=[0.4, 0.42, 0.45], safe=False)
    return {"bumpy_ball": bumpy, "teapot_holes": teapot}


def scene_dict(spec, width, integrator, obj=None):
    d = {"type": "scene", "integrator": integrator,
         "sensor": {"type": "perspective", "fov": 36,
                    "to_world": mi.ScalarTransform4f().look_at(
                        origin=spec["look"][0], target=spec["look"][1], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": width,
                             "height": int(round(width * spec["aspect"])),
                             "rfilter": {"type": "gaussian"}, "pixel_format": "rgb"},
                    "sampler": {"type": "independent"}},
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": spec["sky"]}},
         "sun": {"type": "directional", "direction": spec["sun"],
                 "irradiance": {"type": "rgb", "value": [3.0, 2.85, 2.6]}},
         "ground": {"type": "rectangle",
                    "to_world": mi.ScalarTransform4f().translate([0, spec["ground_y"], 0])
                    @ mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(10),
                    "bsdf": {"type": "diffuse",
                             "reflectance": {"type": "rgb", "value": spec["ground_rgb"]}}}}
    if obj is not None:
        d["obj"] = obj
    return mi.load_dict(d)


def marcher_dict(spec, diag, step=None, safe=False, bisection=12):
    d = {"type": "hypertexture_raymarch", "field": spec["medium"], "bsdf": spec["bsdf"],
         "max_depth": 2, "bisection": bisection}
    if safe:
        d["safe"] = True
    elif step is not None:
        d["step"] = diag / step
    return d


# -- geometry helpers --------------------------------------------------------------------
def p3(a):
    a = np.asarray(a, np.float32)
    return mi.Point3f(*(np.ascontiguousarray(a[:, k]) for k in range(3)))


def v3(a):
    a = np.asarray(a, np.float32)
    return mi.Vector3f(*(np.ascontiguousarray(a[:, k]) for k in range(3)))


def camera_rays(scene, scale):
    """Pixel-centre rays of a ``scale``× finer grid: (o, d) numpy (N, 3)."""
    sensor = scene.sensors()[0]
    w, h = sensor.film().crop_size()
    w, h = int(w) * scale, int(h) * scale
    u, v = np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h)
    uv = mi.Point2f(u.ravel().astype(np.float32), v.ravel().astype(np.float32))
    ray, _ = sensor.sample_ray(0.0, 0.5, uv, mi.Point2f(0.5, 0.5))
    o = np.stack([np.array(ray.o[k]) for k in range(3)], 1)
    d = np.stack([np.array(ray.d[k]) for k in range(3)], 1)
    return np.broadcast_to(o, d.shape).copy(), d


def exact_samples(field, ref, n, rng):
    """Points on the exact surface: reference first hits of random rays from outside."""
    lo, hi = (np.asarray(x, np.float64) for x in field.bbox())
    c, r = (lo + hi) / 2, np.linalg.norm(hi - lo) / 2
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    o = c + 1.05 * r * u
    target = c + (rng.random((n, 3)) - 0.5) * (hi - lo) / 2
    d = target - o
    d /= np.linalg.norm(d, axis=1)[:, None]
    t, hit = ref.first_hit(p3(o), v3(d))
    t, hit = np.array(t, np.float64), np.array(hit, bool)
    return (o + t[:, None] * d)[hit]


def exact_to_mesh(points, v, f):
    """Point-to-triangle distance of ``points`` to the mesh (v, f), candidates the faces
    around the 8 nearest vertices."""
    import trimesh
    from scipy.spatial import cKDTree
    mesh = trimesh.Trimesh(v.astype(np.float64), f, process=False)
    vf = mesh.vertex_faces                                   # (N, deg) padded with -1
    _, near = cKDTree(mesh.vertices).query(points, k=8)
    cand = vf[near].reshape(len(points), -1)
    best = np.full(len(points), np.inf)
    tri = mesh.triangles
    for j in range(cand.shape[1]):
        fj = cand[:, j]
        ok = fj >= 0
        if not ok.any():
            continue
        cp = trimesh.triangles.closest_point(tri[fj[ok]], points[ok])
        best[ok] = np.minimum(best[ok], np.linalg.norm(cp - points[ok], axis=1))
    return best


def mesh_to_exact(tree, pts):
    """Distance from ``pts`` to the nearest exact-surface sample (an upper bound of the
    distance to the exact surface, by at most about the sampling spacing)."""
    return tree.query(pts)[0]


def sample_spacing(tree):
    """Median nearest-neighbour distance among the exact samples."""
    return float(np.median(tree.query(tree.data, k=2)[0][:, 1]))


def ground_t(o, d, y):
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (y - o[:, 1]) / d[:, 1]
    return np.where(t > 0, t, np.inf)


def wrong_fraction(t, hit, t_ref, hit_ref, tol):
    bad = (hit_ref & ~hit) | (~hit_ref & hit) | (hit_ref & hit & (np.abs(t - t_ref) > tol))
    return float(np.mean(bad)), float(np.mean(hit_ref & ~hit))


# -- one scene ---------------------------------------------------------------------------
def run_scene(name, spec, cfg, log):
    rng = np.random.default_rng(1)
    medium = mi.load_dict(spec["medium"])
    field = medium.field
    lo, hi = (np.asarray(x, np.float64) for x in field.bbox())
    diag = float(np.linalg.norm(hi - lo))
    tol = diag / 512
    spp, width = cfg["spp"], cfg["width"]
    res = {"name": name, "diag": diag, "tol": tol, "mesh": [], "march": []}

    # reference
    ref_int = marcher_dict(spec, diag, step=cfg["ref_step"], bisection=24)
    ref_scene = scene_dict(spec, width, ref_int)
    ref = ref_scene.integrator()
    t0 = time.perf_counter()
    ref_img = common.render(ref_scene, spp, seed=0)
    res["ref_s"] = time.perf_counter() - t0
    o, d = camera_rays(ref_scene, cfg["miss_scale"])
    tg = ground_t(o, d, spec["ground_y"])
    t_ref, h_ref = (np.array(x) for x in ref.first_hit(p3(o), v3(d)))
    h_ref = h_ref.astype(bool) & (t_ref < tg)
    samples = exact_samples(field, ref, cfg["n_exact"], rng)
    res["n_exact"] = len(samples)
    from scipy.spatial import cKDTree
    tree = cKDTree(samples)
    res["spacing"] = sample_spacing(tree)
    log(f"  reference: {res['ref_s']:.1f} s, {len(samples)} exact samples "
        f"(median spacing {res['spacing']:.4f}), "
        f"{h_ref.mean():.3f} of camera rays on the object")

    # (a) meshes
    for r in cfg["resolutions"]:
        shape = {"type": "hypertexture_surface", "resolution": r, "field": spec["medium"],
                 "bsdf": spec["bsdf"]}
        scene = scene_dict(spec, width, {"type": "path", "max_depth": 2}, shape)
        mesh = [s for s in scene.shapes() if s.class_name() != "Rectangle"
                and hasattr(s, "extraction")][0]
        info = mesh.extraction
        params = mi.traverse(mesh)
        v = np.array(params["vertex_positions"], np.float64).reshape(-1, 3)
        f = np.array(params["faces"], np.int64).reshape(-1, 3)
        images, secs, winfo = common.warm_and_time(scene, spp, seeds=(0,))
        e2m = exact_to_mesh(samples, v, f)
        cent = v[f].mean(axis=1)
        dc = mesh_to_exact(tree, cent)
        m2e = np.concatenate([mesh_to_exact(tree, v), dc])
        cell = float(np.max(info["cell"]))
        area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]],
                                             v[f[:, 2]] - v[f[:, 0]]), axis=1)
        far = float(area[dc > 5 * cell].sum() / area.sum())
        hd_near = float(max(e2m.max(), m2e[m2e <= 5 * cell].max()))
        si = scene.ray_intersect(mi.Ray3f(p3(o), v3(d)))
        on = np.array(si.is_valid()) & np.array(si.shape == mi.ShapePtr(mesh))
        wrong, missed = wrong_fraction(np.array(si.t), on, t_ref, h_ref, tol)
        row = dict(resolution=r, extract_s=info["seconds"], triangles=len(f),
                   vertices=len(v), bytes=len(v) * 24 + len(f) * 12,
                   dense_bytes=info["dense_equivalent"] * 4,
                   evaluations=info["evaluations"], watertight=info["watertight"],
                   hausdorff=float(max(e2m.max(), m2e.max())),
                   chamfer=float(0.5 * (e2m.mean() + m2e.mean())),
                   far_area=far, hausdorff_near=hd_near, h_e2m=float(e2m.max()),
                   h_m2e=float(m2e.max()),
                   render_s=secs[0], rmse=common.rmse(images[0], ref_img), wrong=wrong,
                   missed=missed, cell=cell)
        res["mesh"].append(row)
        log(f"  mesh {r}: {row}")
        del scene, mesh, params

    # (b) ray-marcher
    configs = [(f"diag/{s}", dict(step=s), s == 256) for s in cfg["steps"]]
    if spec["safe"]:
        configs.append(("safe", dict(safe=True), False))
    for label, kw, default in configs:
        integ = marcher_dict(spec, diag, **kw)
        scene = scene_dict(spec, width, integ)
        images, secs, winfo = common.warm_and_time(scene, spp, seeds=(0,))
        t, h = (np.array(x) for x in scene.integrator().first_hit(p3(o), v3(d)))
        h = h.astype(bool) & (t < tg)
        wrong, missed = wrong_fraction(t, h, t_ref, h_ref, tol)
        row = dict(label=label, step=(diag / kw["step"]) if "step" in kw else float("nan"),
                   render_s=secs[0], rmse=common.rmse(images[0], ref_img), wrong=wrong,
                   missed=missed, default=default)
        res["march"].append(row)
        log(f"  march {label}: {row}")
    return res


# -- report ------------------------------------------------------------------------------
def pareto(points):
    """Indices of the (time, error) points not dominated by another."""
    keep = []
    for i, (t, e) in enumerate(points):
        if not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e)
                   for j, (t2, e2) in enumerate(points) if j != i):
            keep.append(i)
    return set(keep)


def front_points(res):
    pts = [(m["extract_s"] + m["render_s"], m["rmse"]) for m in res["mesh"]]
    pts += [(m["render_s"], m["rmse"]) for m in res["march"]]
    return pts


def plot(results, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(results["scenes"]), figsize=(6 * len(results["scenes"]), 4.5))
    axes = np.atleast_1d(axes)
    for ax, res in zip(axes, results["scenes"]):
        mx = [m["extract_s"] + m["render_s"] for m in res["mesh"]]
        my = [m["rmse"] for m in res["mesh"]]
        ax.plot(mx, my, "o-", label="mesh: extraction + path render")
        for m, x, y in zip(res["mesh"], mx, my):
            ax.annotate(f"{m['resolution']}" + (" (default)" if m["resolution"] == 128 else ""),
                        (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        rx = [m["render_s"] for m in res["march"]]
        ry = [m["rmse"] for m in res["march"]]
        ax.plot(rx, ry, "s--", label="ray-march render")
        for m, x, y in zip(res["march"], rx, ry):
            ax.annotate(m["label"] + (" (default)" if m["default"] else ""), (x, y),
                        textcoords="offset points", xytext=(4, -10), fontsize=8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("seconds")
        ax.set_ylabel("image RMSE vs reference")
        ax.set_title(res["name"])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(results, cfg, info, png, quick):
    L = ["## Hard hypertextures: extracted mesh vs the paper's ray-marcher",
         "", f"Generated by `{common.command_line()}`"
         + (" (QUICK smoke run: numbers not meaningful)" if quick else "") + ".", "",
         common.machine_markdown(info), "",
         f"Image {cfg['width']} px wide, {cfg['spp']} spp, `max_depth` 2 for every method "
         "(direct lighting from the XML's sun and sky, shadow rays through the field), the "
         "same seed everywhere so camera/light/BSDF samples coincide and the RMSE is "
         "geometric, not Monte Carlo noise.  Reference: `hypertexture_raymarch` with step "
         f"= bbox diagonal / {cfg['ref_step']}, 24 bisections.  Mesh seconds = extraction "
         "+ `path` render (the mesh is re-usable across frames; render alone is listed); "
         "ray-march seconds = render (both after a warm-up render that compiles the "
         "kernels).",
         "", "Distances (scene units): exact → mesh = point-to-triangle distance from "
         f"{{n}} points of the exact surface (reference `first_hit` along random rays from "
         "outside); mesh → exact = distance from the mesh vertices and face centroids to "
         "the nearest of those exact samples (k-d tree).  This is an **upper bound** of "
         "the true distance to the exact surface, too large by about the sampling spacing "
         "(median nearest-neighbour distance among the samples, listed per scene) for a "
         "typical point, but by up to the largest gap between samples (a few times that: "
         "crevices seen from few rays) for the max, so at fine resolutions the max "
         "mesh → exact (~0.03–0.04 here) is a sampling floor, not mesh error — read the "
         "max exact → mesh column (exact, falls with resolution) for convergence; it also counts mesh "
         "parts that face no exact sample (surface not visible from outside) as far.  "
         "(The earlier first-order |W|/|∇W| estimate was dropped: W jumps on the closest "
         "projection's equidistant sets, marching cubes bridges the jumps with walls, and "
         "|W|/|∇W| there is meaningless.)  Hausdorff = max, Chamfer = ½(mean exact→mesh + "
         "mean mesh→exact).  *Far area* = fraction of mesh area whose face centroids are "
         "more than 5 cells from every exact sample (walls bridging W's jumps, or hidden "
         "surface); *Hausdorff ≤5 cells* = Hausdorff without those far mesh points.  Memory = vertex positions + normals (24 B/vertex) + faces "
         "(12 B/face); dense = a float32 W grid of the same resolution over the padded "
         "box.  *Wrong rays*: fraction of camera rays (pixel centres, "
         f"{cfg['miss_scale']}× finer grid) whose first hit is missed, spurious, or more "
         "than tol = diagonal/512 from the reference's; *missed* = reference hits, method "
         "does not.", ""]
    for res in results["scenes"]:
        pts = front_points(res)
        front = pareto(pts)
        nm = len(res["mesh"])
        L += [f"### {res['name']}", "",
              f"bbox diagonal {res['diag']:.3f}, tol {res['tol']:.4f}, "
              f"{res['n_exact']} exact samples (median spacing {res['spacing']:.4f}), "
              f"reference render {res['ref_s']:.1f} s.", "",
              "(a) mesh (`hypertexture_surface`, default resolution 128, refine_steps 4):", ""]
        rows = []
        for i, m in enumerate(res["mesh"]):
            rows.append([m["resolution"] if m["resolution"] != 128 else "128 (default)",
                         m["extract_s"], m["triangles"], m["bytes"] / 2 ** 20,
                         m["dense_bytes"] / 2 ** 20, m["cell"], m["hausdorff"], m["h_e2m"],
                         m["h_m2e"], m["chamfer"],
                         m["far_area"], m["hausdorff_near"],
                         m["render_s"], m["rmse"], m["wrong"], m["missed"],
                         "yes" if m["watertight"] else "no", "yes" if i in front else "no"])
        L.append(common.markdown_table(
            ["resolution", "extract s", "triangles", "mesh MiB", "dense grid MiB",
             "cell", "Hausdorff", "max exact→mesh", "max mesh→exact", "Chamfer", "far area", "Hausdorff ≤5 cells", "render s", "image RMSE", "wrong rays", "missed",
             "watertight", "on front"], rows))
        L += ["", "(b) ray-marcher (`hypertexture_raymarch`, default step diagonal/256):", ""]
        rows = []
        for i, m in enumerate(res["march"]):
            rows.append([m["label"] + (" (default)" if m["default"] else ""), m["step"],
                         m["render_s"], m["rmse"], m["wrong"], m["missed"],
                         "yes" if nm + i in front else "no"])
        L.append(common.markdown_table(
            ["step", "step length", "render s", "image RMSE", "wrong rays", "missed",
             "on front"], rows))
        dm = [i for i, m in enumerate(res["mesh"]) if m["resolution"] == 128]
        dr_ = [nm + i for i, m in enumerate(res["march"]) if m["default"]]
        L += ["", "Defaults: mesh resolution 128 is "
              + ("**on**" if dm and dm[0] in front else "**not on**")
              + " the error/time front of this scene; ray-march step diagonal/256 is "
              + ("**on**" if dr_ and dr_[0] in front else "**not on**") + " it.", ""]
    L = [x.replace("{n}", "N") for x in L]
    L += [f"![error vs time]({png})", "",
          f"Total run {results['total_s']:.0f} s, peak RSS {results['peak_rss_mib']:.0f} MiB. "
          "Timings on a shared 2-core machine are noisy; compare within one table."]
    return "\n".join(L)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run")
    ap.add_argument("--out", help="folder for RESULTS.md and the PNG (default: benchmarks/, "
                                  "or a temporary folder with --quick)")
    ap.add_argument("--scenes", default="bumpy_ball,teapot_holes")
    args = ap.parse_args(argv)
    cfg = dict(QUICK if args.quick else FULL)
    out_dir = args.out or (tempfile.mkdtemp(prefix="bench_svr_") if args.quick else common.HERE)
    os.makedirs(out_dir, exist_ok=True)
    info = common.machine_info()
    t0 = time.perf_counter()
    specs = scene_specs()
    results = {"scenes": []}
    for name in args.scenes.split(","):
        print(f"{name}:", flush=True)
        results["scenes"].append(run_scene(name, specs[name], cfg,
                                           lambda s: print(s, flush=True)))
    results["total_s"] = time.perf_counter() - t0
    results["peak_rss_mib"] = common.peak_rss_mib()
    png = "surface_vs_raymarch.png"
    plot(results, os.path.join(out_dir, png))
    text = report(results, cfg, info, png, args.quick)
    common.write_section(SECTION, text, os.path.join(out_dir, "RESULTS.md"))
    print(text)
    print(f"wrote {os.path.join(out_dir, 'RESULTS.md')} and {png} in {results['total_s']:.0f} s")


if __name__ == "__main__":
    main()
