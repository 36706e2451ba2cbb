"""Deformation inside a texel skin (issue 17 §3): the cost of a frame of the fur pawn in
the wind (scenes/pawn_fur.xml) against the same skin without its deformation, in one run.

Per frame: the time step (``params.update()``: simulate to the new time, rebuild Ω⁻¹'s
voxel grid and baked lattice, the fold check of the deformed skin) and the render, in
process CPU seconds (``time.process_time``: all threads of this process, steadier than
wall time on a shared machine).  A warm-up frame first (it compiles, and the deformed
scene simulates from 0 to the first time); then ``--frames`` frames 1/12 s apart.

    python benchmarks/bench_skin_deform.py            # writes its RESULTS.md section
    python benchmarks/bench_skin_deform.py --quick    # smoke run, prints only
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

import mi_hypertex  # noqa: E402,F401  (variant + plugins)
from mi_hypertex.deform.skin import check_skin_folds  # noqa: E402

SECTION = "bench_skin_deform"
SCENE = os.path.join(common.ROOT, "scenes", "pawn_fur.xml")


def _cpu(fn):
    t0 = time.process_time()
    out = fn()
    dr.sync_thread()
    return out, time.process_time() - t0


def frames(path, size, times, spp):
    scene = mi_hypertex.load_file(path, size)
    params = mi.traverse(scene)
    key = next((k for k in params.keys() if k.endswith("deformation.time")), None)
    medium = next(s.interior_medium() for s in scene.shapes()
                  if s.interior_medium() is not None)
    rows = []
    for i, t in enumerate(times):
        def update():
            if key is not None:
                params[key] = float(t)
                params.update()
        _, up = _cpu(update)
        _, maj = _cpu(medium.majorant_grid)      # rebuilt when the time changed
        img, ren = _cpu(lambda: dr.eval(mi.render(scene, spp=spp, seed=i)))
        rows.append((up, maj, ren))
        print(f"{os.path.basename(path)} t={t:.3f}: update {up:.2f} s, majorant {maj:.2f} s, "
              f"render {ren:.2f} s CPU", flush=True)
    model = medium.field.deformation
    fold = 0.0
    if model is not None:
        fold = float(np.median([_cpu(lambda: check_skin_folds(model))[1] for _ in range(3)]))
    return rows, model, fold


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", default="64x85")
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--majorant", default=None,
                    help="majorant_resolution (default: the scene's)")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    if args.quick:
        args.res, args.spp, args.frames = "32x42", 2, 2
    w, h = args.res.split("x")
    size = {"resx": w, "resy": h, "spp": str(args.spp)}
    if args.majorant is not None:
        size["majorant_resolution"] = args.majorant
    text = open(SCENE).read()
    rest = re.sub(r'\s*<texture type="particle_deformation".*?</texture>', "", text,
                  flags=re.S)
    rest_path = os.path.join(os.path.dirname(SCENE), "_bench_pawn_fur_rest.xml")
    with open(rest_path, "w") as f:
        f.write(rest)
    times = [1.0 + k / 12.0 for k in range(args.frames + 1)]      # first: warm-up
    try:
        rest_rows, _, _ = frames(rest_path, size, times, args.spp)
        def_rows, model, fold = frames(SCENE, size, times, args.spp)
    finally:
        os.remove(rest_path)
    r_up, r_maj, r_ren = np.median(np.array(rest_rows[1:]), axis=0)
    d_up, d_maj, d_ren = np.median(np.array(def_rows[1:]), axis=0)
    r_all, d_all = r_up + r_maj + r_ren, d_up + d_maj + d_ren
    table = common.markdown_table(
        ["case", "time step (CPU s)", "majorant grid (CPU s)", "render (CPU s)",
         "frame (CPU s)", "frame / rest"],
        [["skin, no deformation", float(r_up), float(r_maj), float(r_ren), float(r_all), 1.0],
         ["skin + particle_deformation", float(d_up), float(d_maj), float(d_ren),
          float(d_all), float(d_all / r_all)]])
    body = "\n".join([
        "## Deformation inside a texel skin: the fur pawn in the wind (`bench_skin_deform.py`)",
        "",
        common.machine_markdown(common.machine_info()),
        "",
        f"`python benchmarks/bench_skin_deform.py --res {args.res} --spp {args.spp} "
        f"--frames {args.frames}" + (f" --majorant {args.majorant}" if args.majorant else "")
        + f"`: scenes/pawn_fur.xml at {args.res}, {args.spp} spp, "
        f"median of {args.frames} frames 1/12 s apart after a warm-up frame (t = 1 s), "
        "against the same file without its `particle_deformation` (same run, process "
        "CPU seconds). The time step simulates 1/12 s, rebuilds Ω⁻¹'s voxel grid and "
        f"baked lattice ({model.baked.nodes} nodes) and runs the fold check of the "
        f"deformed skin ({fold:.2f} CPU s of it, median of 3); {model.count} particles "
        "(lattice nodes in the prisms, vertex columns, halo). The majorant grid "
        "(the scene's `majorant_resolution`) depends on the time (W⁺ on boxes "
        "shifted by Ω⁻¹'s offset range), so a deforming skin rebuilds it every frame, the undeformed skin once.",
        "",
        table,
        "",
        f"Render alone: {d_ren / r_ren:.2f}× the undeformed skin's.",
    ])
    print(body)
    if not args.quick:
        common.write_section(SECTION, body)


if __name__ == "__main__":
    main()
