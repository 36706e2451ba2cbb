"""The paper's own figure as a yardstick (issue 17 §4): ``scenes/teapot_disintegration.xml``
at the paper's 400×300 and 9 spp in ``hypertexture_volpath``, before and after, and a
block z-test showing that the image's expectation did not change.

    python benchmarks/bench_teapot.py                  # before = c1a34da, writes RESULTS.md
    python benchmarks/bench_teapot.py --before REV     # another baseline
    python benchmarks/bench_teapot.py --quick          # smoke run, prints only
    python benchmarks/bench_teapot.py --surface        # part 3 only (own section)
    python benchmarks/bench_teapot.py --end-to-end --before 512b396   # part 4 (own section)

*Before* is the tree of git revision REV (``git archive`` into a temporary folder), run by
this same script in a subprocess; *after* is this checkout; the parts alternate between
the two in one run.  Timings are CPU seconds of the rendering process (all its threads,
``time.process_time``) and wall seconds; on a machine shared with other jobs compare the
ratio of one run, not seconds across runs.

1. Speed: the scene as shipped (its majorant grid at 64³), ``-D resx=400 resy=300
   spp=9``.  *First* = the first ``mi.render`` after loading (majorant grid build and
   kernel compilation included), *warm* = a second render (what every further frame of
   an animation costs).  ``--rounds`` processes per tree (default 2), alternating
   before, after, before, after; the table gives each tree's smallest figures (the
   others' load only adds) and every round's warm CPU time.
2. Expectation: K independent renders (distinct seeds) per tree at a small size; per
   block of B×B pixels the mean over the K renders and its standard error;
   z = (after − before)/√(se²_after + se²_before) per block and channel.  Under an
   unchanged expectation the z are about N(0, 1) (Student-t with 2K − 2 degrees of
   freedom): mean ≈ 0, RMS ≈ 1, few beyond 3.
3. ``--surface``: why the teapot's ``hypertexture_surface`` mesh stays above the
   ray-marcher's RMSE in ``bench_surface_vs_raymarch.py`` (its teapot_holes scene, 64 px,
   8 spp, mesh resolution 256, reference ray-march at diagonal/1024): the same-seed RMSE
   against the noise of either method (seed 0 against seed 1), the RMSE at high spp with
   independent seeds against its noise-only floor, and the share of the same-seed
   squared error in pixels near a jump of the closest projection (G moves by more than 3×
   the offset within 2 cells) and in pixels whose interpolated shading normal is more than
   2°/5° from −∇W at the reference's hit.
4. ``--end-to-end``: what a user runs, ``mi-hypertex render
   scenes/teapot_disintegration.xml --res 400x300 --spp 9 -o OUT.exr -q`` in a fresh
   process (``python -m mi_hypertex.cli``): its wall seconds and CPU seconds (user + sys
   of the child, ``resource.getrusage``), and in another fresh process the same steps
   timed one by one (CPU / wall): Python imports, scene load, the majorant grid build
   (called before the render, as the integrator's first pass would), each render pass as
   the command splits them (:func:`mi_hypertex.guard.pass_counts`), writing EXR + PNG; and
   the JIT kernels launched (count, cache hits, codegen and backend seconds: a miss
   compiles).  ``--rounds`` rounds per tree, alternating; the table gives each tree's
   smallest figures.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SECTION = "bench_teapot"
SURFACE_SECTION = "bench_teapot_surface"
E2E_SECTION = "bench_teapot_end_to_end"
BEFORE = "c1a34da"
SCENE = os.path.join("scenes", "teapot_disintegration.xml")
FULL = dict(speed=(400, 300, 9), images=(100, 75, 16, 8), block=5, surface=(64, 8, 64, 256))
QUICK = dict(speed=(64, 48, 2), images=(32, 24, 2, 3), block=4, surface=(32, 2, 4, 64))


# -- measurements (run in the tree on PYTHONPATH) ---------------------------------------
def _setup():
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_hypertex  # noqa: F401  (registers the plugins)
    return mi


def _render(mi, scene, spp, seed):
    import drjit as dr
    c, w = time.process_time(), time.perf_counter()
    img = mi.render(scene, spp=spp, seed=seed)
    dr.eval(img)
    dr.sync_thread()
    return np.array(img), time.process_time() - c, time.perf_counter() - w


def part_speed(cfg, out):
    mi = _setup()
    w, h, spp = cfg["speed"]
    c, wall = time.process_time(), time.perf_counter()
    scene = mi.load_file(SCENE, resx=w, resy=h, spp=spp)
    load = (time.process_time() - c, time.perf_counter() - wall)
    _, c1, w1 = _render(mi, scene, spp, 0)
    _, c2, w2 = _render(mi, scene, spp, 1)
    json.dump(dict(load_cpu=load[0], load_wall=load[1], first_cpu=c1, first_wall=w1,
                   warm_cpu=c2, warm_wall=w2), open(out, "w"))


def part_images(cfg, out, seed0):
    mi = _setup()
    w, h, spp, k = cfg["images"]
    scene = mi.load_file(SCENE, resx=w, resy=h, spp=spp)
    imgs = [_render(mi, scene, spp, seed0 + 7919 * i)[0][..., :3] for i in range(k)]
    np.save(out, np.stack(imgs))


def part_cli(cfg, out):
    """Part 4a: the command in a fresh child process, its wall and CPU seconds."""
    import resource
    w, h, spp = cfg["speed"]
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "mi_hypertex.cli", "render", SCENE, "--res",
               f"{w}x{h}", "--spp", str(spp), "-o", os.path.join(tmp, "tp.exr"), "-q"]
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise RuntimeError(done.stderr[-2000:])
    json.dump(dict(wall=wall, user=r1.ru_utime - r0.ru_utime, sys=r1.ru_stime - r0.ru_stime,
                   said=done.stdout.strip().splitlines()[-1]), open(out, "w"))


def part_split(cfg, out):
    """Part 4b: the command's steps one by one in a fresh process (CPU / wall s)."""
    c0, w0 = time.process_time(), time.perf_counter()
    steps = {}

    def stamp(name, _at=[c0, w0]):
        c, w = time.process_time(), time.perf_counter()
        steps[name] = (c - _at[0], w - _at[1])
        _at[0], _at[1] = c, w
    import drjit as dr
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    from mi_hypertex.guard import pass_counts     # (importing the package registers it)
    from mi_hypertex.images import Image, film_image, write_render
    from mi_hypertex.scene import load_scene
    stamp("import")
    sys.path.insert(0, HERE)
    import common
    with common.KernelLog() as log:
        w, h, spp = cfg["speed"]
        scene, sensor, size = load_scene(SCENE, {}, (w, h), 0)
        dr.sync_thread()
        stamp("load")
        for shape in scene.shapes():
            medium = shape.interior_medium()
            if medium is not None and hasattr(medium, "majorant_grid"):
                medium.majorant_grid()
        dr.sync_thread()
        stamp("majorant grid")
        counts = pass_counts(spp, size[0] * size[1])
        acc = None
        for k, n in enumerate(counts):
            mi.render(scene, sensor=sensor, spp=n, seed=k << 16)
            dr.sync_thread()
            img = film_image(sensor.film())
            acc = img.pixels.astype(np.float64) * n if acc is None else acc + img.pixels * n
            stamp(f"render pass {k + 1} ({n} spp)")
        with tempfile.TemporaryDirectory() as tmp:
            write_render(os.path.join(tmp, "tp.exr"),
                         Image((acc / spp).astype(np.float32), img.channels))
        stamp("write EXR + PNG")
    kernels = dict(count=len(log.kernels), hits=log.hits, codegen=log.frontend_s,
                   backend=log.backend_s, execution=log.execution_s)
    json.dump(dict(steps=steps, kernels=kernels, passes=len(counts)), open(out, "w"))


def part_surface(cfg, out):
    """Part 3 (module docstring); runs in this checkout only."""
    mi = _setup()
    sys.path.insert(0, HERE)
    import common
    import bench_surface_vs_raymarch as S
    spec = S.scene_specs()["teapot_holes"]
    field = mi.load_dict(spec["medium"]).field
    lo, hi = (np.asarray(x, np.float64) for x in field.bbox())
    diag = float(np.linalg.norm(hi - lo))
    width, spp, high, res = cfg["surface"]
    ref = S.scene_dict(spec, width, S.marcher_dict(spec, diag, step=1024, bisection=24))
    mesh = S.scene_dict(spec, width, {"type": "path", "max_depth": 2},
                        {"type": "hypertexture_surface", "resolution": res,
                         "field": spec["medium"], "bsdf": spec["bsdf"]})
    r0, r1 = common.render(ref, spp, 0), common.render(ref, spp, 1)
    m0, m1 = common.render(mesh, spp, 0), common.render(mesh, spp, 1)
    rh, mh = common.render(ref, high, 7), common.render(mesh, high, 8)
    rmse = common.rmse
    floor = np.sqrt(0.5 * (rmse(r0, r1) ** 2 + rmse(m0, m1) ** 2) / (high / spp))
    # per pixel: the reference's first hit, jumps of G near it, normals there
    o, d = S.camera_rays(ref, 1)
    t, h = (np.array(x) for x in ref.integrator().first_hit(S.p3(o), S.v3(d)))
    h = h.astype(bool) & (t < S.ground_t(o, d, spec["ground_y"]))
    p = o + t[:, None] * d

    def closest(q):
        g, _ = field.primitives.closest(S.p3(q))
        return np.stack([np.array(g[k]) for k in range(3)], 1)
    g0, delta, moved = closest(p), 2 * diag / res, np.zeros(len(p))
    for k in range(3):
        for sign in (-1, 1):
            q = p.copy()
            q[:, k] += sign * delta
            moved = np.maximum(moved, np.linalg.norm(closest(q) - g0, axis=1))
    jump = h & (moved > 3 * delta)
    si = mesh.ray_intersect(mi.Ray3f(S.p3(o), S.v3(d)))
    n_sh = np.stack([np.array(si.sh_frame.n[k]) for k in range(3)], 1)
    _, grad = field.grad(S.p3(p))
    n_ex = -np.stack([np.array(grad[k]) for k in range(3)], 1)
    n_ex /= np.maximum(np.linalg.norm(n_ex, axis=1, keepdims=True), 1e-12)
    on = h & np.array(si.is_valid())
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n_sh, n_ex), -1, 1)))
    err2 = ((m0 - r0) ** 2).mean(axis=2).reshape(-1)
    share = lambda m: float(err2[m].sum() / err2.sum())
    json.dump(dict(width=width, spp=spp, high=high, res=res, same_seed=rmse(m0, r0),
                   noise_ref=rmse(r0, r1), noise_mesh=rmse(m0, m1), high_rmse=rmse(mh, rh),
                   floor=float(floor), on_object=float(h.mean()),
                   share_object=share(h), jump_pixels=float(jump.mean()),
                   share_jump=share(jump),
                   angle_median=float(np.median(angle[on])),
                   angle_90=float(np.percentile(angle[on], 90)),
                   **{f"pixels_{a}": float(np.mean(on & (angle > a))) for a in (2, 5)},
                   **{f"share_{a}": share(on & (angle > a)) for a in (2, 5)}),
              open(out, "w"))


def report_surface(r, total):
    sys.path.insert(0, HERE)
    _setup()
    from common import machine_info, machine_markdown
    bias = np.sqrt(max(r["high_rmse"] ** 2 - r["floor"] ** 2, 0.0))
    return "\n".join([
        "## Why the teapot mesh stays above the ray-marcher's RMSE (`bench_teapot.py --surface`)",
        "",
        f"Generated by `python benchmarks/bench_teapot.py --surface` (total {total:.0f} s).",
        "",
        machine_markdown(machine_info()),
        "",
        f"`bench_surface_vs_raymarch.py`'s teapot_holes (gold `roughconductor`, α 0.12), "
        f"{r['width']} px, mesh resolution {r['res']} rendered by `path`, reference "
        "`hypertexture_raymarch` at diagonal/1024.",
        "",
        "| measure | value |",
        "|---|---|",
        f"| same-seed RMSE mesh vs reference, {r['spp']} spp (what that benchmark reports) "
        f"| {r['same_seed']:.4f} |",
        f"| Monte Carlo noise: reference seed 0 vs 1 / mesh seed 0 vs 1 | "
        f"{r['noise_ref']:.4f} / {r['noise_mesh']:.4f} |",
        f"| RMSE at {r['high']} spp, independent seeds / its noise-only floor | "
        f"{r['high_rmse']:.4f} / {r['floor']:.4f} (bias ≈ {bias:.4f}) |",
        f"| share of the same-seed squared error on object pixels ({r['on_object']:.3f} of "
        f"the pixels) | {r['share_object']:.3f} |",
        f"| pixels near a jump of the closest projection (walls) / their share | "
        f"{r['jump_pixels']:.3f} / {r['share_jump']:.3f} |",
        f"| mesh shading normal vs −∇W at the reference hit: median / 90th percentile | "
        f"{r['angle_median']:.2f}° / {r['angle_90']:.1f}° |",
        f"| pixels with a normal error > 2° / their share | {r['pixels_2']:.3f} / "
        f"{r['share_2']:.3f} |",
        f"| pixels with a normal error > 5° / their share | {r['pixels_5']:.3f} / "
        f"{r['share_5']:.3f} |",
    ])


# -- driver ------------------------------------------------------------------------------
def run_in(tree, part, quick, out, seed0=0):
    env = dict(os.environ, PYTHONPATH=tree)
    cmd = [sys.executable, os.path.abspath(__file__), "--part", part, "--out", out,
           "--seed", str(seed0)] + (["--quick"] if quick else [])
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tree)
    if done.returncode != 0:
        raise RuntimeError(f"{part} in {tree} failed:\n{done.stderr[-3000:]}")


def block_z(before, after, b):
    """z per block and channel of the K-render means (module docstring, part 2)."""
    def blocks(x):
        k, h, w, c = x.shape
        x = x[:, :h // b * b, :w // b * b]
        return x.reshape(k, h // b, b, w // b, b, c).mean(axis=(2, 4))
    A, B = blocks(after), blocks(before)
    se2 = A.var(axis=0, ddof=1) / len(A) + B.var(axis=0, ddof=1) / len(B)
    varying = se2 > 1e-12                      # blocks of constant sky have no noise
    z = (A.mean(axis=0) - B.mean(axis=0))[varying] / np.sqrt(se2[varying])
    diff = after.mean(axis=0) - before.mean(axis=0)
    se_mean = np.sqrt(after.mean(axis=(1, 2, 3)).var(ddof=1) / len(after)
                      + before.mean(axis=(1, 2, 3)).var(ddof=1) / len(before))
    return dict(blocks=int(z.size), mean_z=float(z.mean()), rms_z=float(np.sqrt(np.mean(z ** 2))),
                max_abs_z=float(np.abs(z).max()), beyond3=int(np.sum(np.abs(z) > 3)),
                mean_before=float(before.mean()), mean_after=float(after.mean()),
                mean_diff=float(diff.mean()), mean_diff_se=float(se_mean), dof=2 * len(A) - 2)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--before", default=BEFORE, help="git revision of the baseline")
    ap.add_argument("--quick", action="store_true", help="smoke run, prints only")
    ap.add_argument("--rounds", type=int, default=2,
                    help="speed processes per tree, alternating (default 2)")
    ap.add_argument("--surface", action="store_true", help="part 3 only (own section)")
    ap.add_argument("--end-to-end", action="store_true",
                    help="part 4 only, the render command (own section)")
    ap.add_argument("--part", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    if args.part == "speed":
        return part_speed(cfg, args.out)
    if args.part == "images":
        return part_images(cfg, args.out, args.seed)
    if args.part == "surface":
        return part_surface(cfg, args.out)
    if args.part in ("cli", "split"):
        return (part_cli if args.part == "cli" else part_split)(cfg, args.out)
    if args.surface:
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            out = os.path.join(tmp, "surface.json")
            run_in(ROOT, "surface", args.quick, out)
            r = json.load(open(out))
        body = report_surface(r, time.perf_counter() - t0)
        print(body)
        if not args.quick:
            sys.path.insert(0, HERE)
            from common import write_section
            write_section(SURFACE_SECTION, body)
        return None

    sys.path.insert(0, HERE)
    import common
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        before = common.extract_tree(args.before, os.path.join(tmp, "before"))
        trees = {"before": before, "after": ROOT}
        if args.end_to_end:
            return end_to_end(trees, args, cfg, tmp, t0)
        speed, images = {}, {}
        for r in range(max(1, args.rounds)):
            for name, tree in trees.items():
                out = os.path.join(tmp, f"speed_{name}_{r}.json")
                run_in(tree, "speed", args.quick, out)
                got = json.load(open(out))
                print(name, got, flush=True)
                if name not in speed:
                    speed[name] = dict(got, runs=[])
                speed[name] = {k: min(v, got[k]) if k != "runs" else v
                               for k, v in speed[name].items()}
                speed[name]["runs"].append(got["warm_cpu"])
        for i, (name, tree) in enumerate(trees.items()):
            out = os.path.join(tmp, f"images_{name}.npy")
            run_in(tree, "images", args.quick, out, seed0=1 + 100_000 * i)
            images[name] = np.load(out)
        z = block_z(images["before"], images["after"], cfg["block"])
        print("z-test", z, flush=True)
    total = time.perf_counter() - t0
    body = report(speed, z, cfg, args.before, total)
    print(body)
    if not args.quick:
        sys.path.insert(0, HERE)
        from common import write_section
        write_section(SECTION, body)


def end_to_end(trees, args, cfg, tmp, t0):
    """Part 4 (module docstring): rounds of (before, after) × (command, split)."""
    cli, split = {}, {}
    for r in range(max(1, args.rounds)):
        for name, tree in trees.items():
            for part, into in (("cli", cli), ("split", split)):
                out = os.path.join(tmp, f"{part}_{name}_{r}.json")
                run_in(tree, part, args.quick, out)
                got = json.load(open(out))
                print(name, part, got, flush=True)
                into.setdefault(name, []).append(got)
    body = report_end_to_end(cli, split, cfg, args.before, time.perf_counter() - t0)
    print(body)
    if not args.quick:
        sys.path.insert(0, HERE)
        from common import write_section
        write_section(E2E_SECTION, body)


def report_end_to_end(cli, split, cfg, before, total):
    sys.path.insert(0, HERE)
    _setup()
    from common import machine_info, machine_markdown
    w, h, spp = cfg["speed"]
    names = (("before", f"before ({before})"), ("after", "after"))
    best = {n: min(cli[n], key=lambda g: g["wall"]) for n, _ in names}
    rows = [f"| {label} | {best[n]['wall']:.1f} | {best[n]['user'] + best[n]['sys']:.1f} | "
            + ", ".join(f"{g['wall']:.1f} / {g['user'] + g['sys']:.1f}" for g in cli[n]) + " |"
            for n, label in names]
    steps = list(split["after"][0]["steps"])
    for n, _ in names:
        steps += [s for s in split[n][0]["steps"] if s not in steps]

    def step(n, s):
        vals = [g["steps"][s] for g in split[n] if s in g["steps"]]
        if not vals:
            return "–"
        return f"{min(v[0] for v in vals):.2f} / {min(v[1] for v in vals):.2f}"
    srows = [f"| {s} | {step('before', s)} | {step('after', s)} |" for s in steps]
    total_row = "| sum of the steps | " + " | ".join(
        f"{min(sum(v[0] for v in g['steps'].values()) for g in split[n]):.2f} / "
        f"{min(sum(v[1] for v in g['steps'].values()) for g in split[n]):.2f}"
        for n, _ in names) + " |"
    krows = [f"| {label} | {split[n][0]['passes']} | {split[n][0]['kernels']['count']} | "
             f"{split[n][0]['kernels']['hits']} | {split[n][0]['kernels']['codegen']:.2f} | "
             f"{split[n][0]['kernels']['backend']:.2f} | "
             f"{split[n][0]['kernels']['execution']:.2f} |" for n, label in names]
    return "\n".join([
        "## The teapot end to end: the render command (`bench_teapot.py --end-to-end`)",
        "",
        f"Generated by `python benchmarks/bench_teapot.py --end-to-end --before {before}` "
        f"(before = `git archive {before}`, after = this checkout, alternating; total "
        f"{total:.0f} s).",
        "",
        machine_markdown(machine_info()),
        "The machine may have been shared with other jobs: compare ratios within one table.",
        "",
        f"`mi-hypertex render scenes/teapot_disintegration.xml --res {w}x{h} --spp {spp} "
        "-o OUT.exr -q` in a fresh process: wall seconds and CPU seconds (user + sys); the "
        f"fastest of {len(cli['after'])} runs per tree, then every run (wall / CPU).",
        "",
        "| tree | wall s | CPU s | each run (wall / CPU s) |",
        "|---|---|---|---|",
        *rows,
        "",
        f"**{best['before']['wall'] / best['after']['wall']:.2f}×** less wall time, "
        f"{(best['before']['user'] + best['before']['sys']) / (best['after']['user'] + best['after']['sys']):.2f}× "
        "less CPU time.",
        "",
        "The same steps timed one by one in another fresh process (CPU / wall s, the "
        "smallest over the runs; the majorant grid is built before the first pass here, "
        "inside it in the command):",
        "",
        "| step | before | after |",
        "|---|---|---|",
        *srows,
        total_row,
        "",
        "JIT kernels launched in that process (a cache hit, in memory or on disk, does "
        "not compile):",
        "",
        "| tree | passes | kernels | cache hits | codegen s | backend s | execution s |",
        "|---|---|---|---|---|---|---|",
        *krows,
    ])


def report(speed, z, cfg, before, total):
    sys.path.insert(0, HERE)
    _setup()                                 # the variant the trees rendered with
    from common import machine_info, machine_markdown
    b, a = speed["before"], speed["after"]
    w, h, spp = cfg["speed"]
    iw, ih, ispp, k = cfg["images"]
    rows = [f"| {name} | {s['first_cpu']:.1f} / {s['first_wall']:.1f} | "
            f"{s['warm_cpu']:.1f} / {s['warm_wall']:.1f} | "
            f"{', '.join(f'{x:.1f}' for x in s['runs'])} |" for name, s in
            ((f"before ({before})", b), ("after", a))]
    return "\n".join([
        "## The paper's teapot as a yardstick (`bench_teapot.py`)",
        "",
        "Generated by `python benchmarks/bench_teapot.py` (before = `git archive "
        f"{before}`, after = this checkout, alternating in one run; total {total:.0f} s).",
        "",
        machine_markdown(machine_info()),
        "The machine was shared with other jobs: compare ratios within one table.",
        "",
        f"`scenes/teapot_disintegration.xml` as shipped at {w}×{h}, {spp} spp, "
        "`hypertexture_volpath` (majorant grid 64³). CPU seconds of the process / wall "
        "seconds; *first* render includes the majorant grid build and kernel compilation, "
        f"*warm* is the next frame; the smallest of {len(b['runs'])} processes per tree "
        "(alternating), and each process's warm CPU seconds.",
        "",
        "| tree | first render (CPU / wall s) | warm render (CPU / wall s) | warm CPU s, "
        "each run |",
        "|---|---|---|---|",
        *rows,
        "",
        f"Warm render **{b['warm_cpu'] / a['warm_cpu']:.2f}×** less CPU time "
        f"({b['warm_wall'] / a['warm_wall']:.2f}× wall), first render "
        f"{b['first_cpu'] / a['first_cpu']:.2f}× (CPU).",
        "",
        f"Expectation: {k} independent renders per tree at {iw}×{ih}, {ispp} spp; block z-test "
        f"on {cfg['block']}×{cfg['block']}-pixel blocks (channels separately, constant-sky "
        f"blocks left out), Student-t with {z['dof']} degrees of freedom under the null.",
        "",
        "| blocks | mean z | RMS z | max abs z | abs z > 3 | image mean before / after | "
        "difference ± s.e. |",
        "|---|---|---|---|---|---|---|",
        f"| {z['blocks']} | {z['mean_z']:+.3f} | {z['rms_z']:.3f} | {z['max_abs_z']:.2f} | "
        f"{z['beyond3']} | {z['mean_before']:.5f} / {z['mean_after']:.5f} | "
        f"{z['mean_diff']:+.5f} ± {z['mean_diff_se']:.5f} |",
    ])


if __name__ == "__main__":
    main()
