"""Deformation (issue 5 §7): the particle step, the Ω⁻¹ grid and its queries against the
particle count, and the render time of the waving pawn with and without deformation.

* Scaling: particles fill the unit sphere at spacing s = (4.19/N)^(1/3) for N ≈ 1e3 … 1e6,
  cutoff R = 2s (so each query meets about the same number of particles).  Timed (after a
  warm-up): one frame of the exact step with wind (one kernel), the counting-sort grid
  build, the bake of the lattice, and 1e6 queries of Ω⁻¹ through the particles (kernel sum
  over 27 voxels) and through the baked lattice (trilinear).  Expected: step and build
  linear in N, queries constant.
* Render: scenes/pawn_waving.xml against the same file without its deformation element,
  for both lookups, and with wind 0 (same bounds as the rest scene: the cost of the Ω⁻¹
  evaluation alone, apart from the bounds' growth).

    python benchmarks/bench_deformation.py            # writes its RESULTS.md section
    python benchmarks/bench_deformation.py --quick    # smoke run, to a temp folder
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
from mi_hypertex.deform import ParticleDeformation  # noqa: E402
from mi_hypertex.field.projection import Primitives  # noqa: E402
from mi_hypertex.geometry.boundary import Boundary, to_points  # noqa: E402
from mi_hypertex.geometry.skeleton import parse_skeleton  # noqa: E402

SECTION = "deformation"
PAWN = os.path.join(common.ROOT, "scenes", "pawn_waving.xml")


def best(fn, repeats=3):
    """Smallest wall time of ``fn`` over ``repeats`` runs (after one warm-up run)."""
    fn()
    common.sync()
    times = []
    for _ in range(repeats):
        common.sync()
        t0 = time.perf_counter()
        fn()
        common.sync()
        times.append(time.perf_counter() - t0)
    return min(times)


def scaling(counts, queries: int):
    sphere = Boundary(mi.load_dict({"type": "sphere"}))
    prims = Primitives(parse_skeleton("point 0 0 0"))
    rng = np.random.default_rng(0)
    q = rng.normal(size=(queries, 3))
    q = to_points(q / np.linalg.norm(q, axis=1, keepdims=True)
                  * rng.uniform(0, 1, (queries, 1)) ** (1 / 3))
    rows = []
    for n in counts:
        s = (4.19 / n) ** (1 / 3)
        d = ParticleDeformation(spacing=s, cutoff=2 * s, stiffness=20.0, wind_strength=3.0,
                                lookup="particles")
        d.bind(sphere, prims)
        d.set_time(0.5)
        d._ensure_lookup()
        u, v = d.u, d.v

        def step():
            dr.eval(d._advance(u, v, 0.5, 1 / 24, d.frame_substeps))

        x, disp = mi.Point3f(d.rest_d + d.u), mi.Vector3f(-d.u)
        grid = d.grid

        def build():
            grid.build(x, disp)

        def query_particles():
            dr.eval(grid.displacement(q))

        from mi_hypertex.deform.baked import BakedInverse
        baked = BakedInverse(2 * s / 6)

        def bake():
            baked.bake(grid)

        bake()

        def query_baked():
            dr.eval(baked.displacement(q))

        row = {"particles": d.count, "step_s": best(step), "build_s": best(build),
               "bake_s": best(bake, 1), "lattice_nodes": baked.nodes,
               "query_particles_s": best(query_particles),
               "query_baked_s": best(query_baked)}
        print(row, flush=True)
        rows.append(row)
        del d, grid, baked
    return rows


def pawn_renders(res, spp: int, repeats: int):
    text = open(PAWN).read()
    rest = re.sub(r'\s*<texture type="particle_deformation".*?</texture>', "", text,
                  flags=re.S)
    folder = os.path.dirname(PAWN)
    rest_path = os.path.join(folder, "_bench_pawn_rest.xml")
    with open(rest_path, "w") as f:
        f.write(rest)
    size = {"resx": str(res[0]), "resy": str(res[1]), "spp": str(spp)}
    cases = [("no deformation", rest_path, {}),
             ("deformation, lookup baked", PAWN, {}),
             ("deformation, lookup particles", PAWN, {"lookup": "particles"}),
             ("deformation, baked, wind 0", PAWN, {"wind_strength": "0"})]
    rows = []
    try:
        for name, path, extra in cases:
            defaults = dict(size, **{k: v for k, v in extra.items() if k != "lookup"})
            t0 = time.perf_counter()
            scene = mi_hypertex.load_file(path, defaults if path == PAWN else size)
            load_s = time.perf_counter() - t0
            medium = next(s.interior_medium() for s in scene.shapes()
                          if s.interior_medium() is not None)
            model = medium.field.deformation
            if model is not None and "lookup" in extra:
                model.lookup = extra["lookup"]
                model._lookup_time = None
                medium.parameters_changed()
            lo, hi = medium.bbox_arrays
            images, seconds, info = common.warm_and_time(scene, spp, seeds=range(1, 1 + repeats))
            row = {"case": name, "render_s": float(np.median(seconds)), "load_s": load_s,
                   "box_volume": float(np.prod(hi - lo)),
                   "particles": model.count if model else 0}
            print(row, flush=True)
            rows.append(row)
    finally:
        os.remove(rest_path)
    return rows


def report(scale_rows, render_rows, args) -> str:
    info = common.machine_info()
    lines = ["## Deformation: particle step, Ω⁻¹ grid and queries, pawn renders", "",
             f"Command: `{common.command_line()}`. {common.machine_markdown(info)} The "
             "machine was shared with other jobs: compare ratios within this run only.", "",
             "### Against the particle count (unit sphere, spacing (4.19/N)^(1/3), cutoff 2 "
             f"× spacing, wind on; {args.queries} queries)", ""]
    header = ["particles", "step (s/frame)", "step ns/particle", "grid build (s)",
              "build ns/particle", "bake (s)", "lattice nodes", "query particles (s)",
              "query baked (s)"]
    rows = [[r["particles"], r["step_s"], 1e9 * r["step_s"] / r["particles"], r["build_s"],
             1e9 * r["build_s"] / r["particles"], r["bake_s"], r["lattice_nodes"],
             r["query_particles_s"], r["query_baked_s"]] for r in scale_rows]
    lines += [common.markdown_table(header, rows), ""]
    base = render_rows[0]["render_s"]
    lines += [f"### Waving pawn ({args.res[0]}×{args.res[1]}, {args.spp} spp, median of "
              f"{args.repeats} warm renders)", ""]
    header = ["case", "render (s)", "× no deformation", "medium box volume", "load (s)",
              "particles"]
    rows = [[r["case"], r["render_s"], r["render_s"] / base, r["box_volume"], r["load_s"],
             r["particles"]] for r in render_rows]
    lines += [common.markdown_table(header, rows), ""]
    first, last = scale_rows[0], scale_rows[-1]
    grow = last["particles"] / first["particles"]
    lines += [
        "Reading: from the smallest to the largest particle count (×"
        f"{grow:.0f}) the step time grew ×{last['step_s'] / first['step_s']:.1f} and the "
        f"build ×{last['build_s'] / first['build_s']:.1f} (linear: small counts are "
        "dominated by launch overheads), while 1e6 queries went from "
        f"{first['query_particles_s']:.3g} s to {last['query_particles_s']:.3g} s through "
        f"the particles and {first['query_baked_s']:.3g} s to {last['query_baked_s']:.3g} s "
        "through the baked lattice (roughly constant: R scales with the spacing, so a "
        "query meets the same number of particles; the lattice grows, and so do cache "
        "misses).  The render ratios include the growth of the medium's box with the "
        "motion (more null collisions); the 'wind 0' row has the rest scene's box and "
        "measures the Ω⁻¹ evaluation alone.  The paper's renders went from 40 minutes to "
        "2 hours (×3) with deformation."]
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run")
    ap.add_argument("--out", help="folder for RESULTS.md (default: benchmarks/, quick: a "
                    "temporary folder)")
    ap.add_argument("--queries", type=int, default=1_000_000)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    counts = [1_000, 10_000, 100_000, 1_000_000]
    args.res = (120, 160)
    if args.quick:
        counts, args.queries, args.res, args.spp, args.repeats = [1_000, 10_000], 20_000, \
            (24, 32), 2, 1
    out = args.out or (tempfile.mkdtemp(prefix="bench_deform_") if args.quick
                       else common.HERE)
    t0 = time.perf_counter()
    scale_rows = scaling(counts, args.queries)
    render_rows = pawn_renders(args.res, args.spp, args.repeats)
    text = report(scale_rows, render_rows, args)
    text += f"\n\nTotal benchmark time: {time.perf_counter() - t0:.0f} s."
    common.write_section(SECTION, text, os.path.join(out, "RESULTS.md"))
    print(text)


if __name__ == "__main__":
    main()
