"""Majorant grids (issue 6 §3, §6): what a grid of proved per-cell bounds of σt buys.

Part 1 (runs anywhere): for the fur ball (scenes/fur_ball.xml), the disintegrating teapot
(scenes/teapot_disintegration.xml: a mesh H, hard profile) and a fireball-like sparse
turbulent sphere, at grid resolutions 8…128 and for the global majorant (resolution 0):
- tightness: mean σt / mean μ̄ over the box (σt sampled by ``verify_majorant``, which
  also checks that no sample exceeds the grid), i.e. the fraction of real collisions
  in delta tracking (the rest are null collisions the grid saves);
- build seconds (after a warm-up build that compiles), memory of the grid;
- delta tracking of an orthographic bundle of rays through the box
  (``track_transmittance``: the grid's DDA nested in a symbolic tracking loop): seconds,
  tentative collisions (σt evaluations) per ray, and the transmittance (which must agree
  across resolutions within its standard error).
The resolution with the fastest tracking wins.

Part 2 (needs the ``hypertexture_volpath`` integrator; skipped with a message when it
is not registered): RMSE against a high-spp reference versus seconds, on the fur ball
and the fire (scenes/fireball.xml), for (a) Mitsuba's volpath (not on the fire: it ignores
emission), (b) hypertexture_volpath with the global majorant (``majorant_grid`` false),
(c) hypertexture_volpath with the grid at the fastest of 16³, 32³, 64³ on that scene (or
``--resolution``); and the time ratio at equal error.  Each part writes its own section
of RESULTS.md.

    python benchmarks/bench_majorant.py                 # both parts, writes RESULTS.md
    python benchmarks/bench_majorant.py --part 1        # grid only
    python benchmarks/bench_majorant.py --part 2        # the path tracers only
    python benchmarks/bench_majorant.py --quick         # smoke run, to a temp dir
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402

sys.path.insert(0, os.path.join(common.ROOT, "tests"))

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

import mi_hypertex  # noqa: E402,F401  (variant + plugins)
from mi_hypertex.field.majorant import build_majorant_grid, verify_majorant  # noqa: E402
from reference_tracking import track_transmittance  # noqa: E402  (tests' reference tracker)

SECTION = "bench_majorant"
SCENES = os.path.join(common.ROOT, "scenes")

FULL = dict(resolutions=(8, 16, 32, 64, 128), samples=1 << 21, rays=1 << 16, builds=3,
            img=64, ladder=(2, 8, 32), ref_spp=512, max_depth=6, sweep=(16, 32, 64))
QUICK = dict(resolutions=(8, 16), samples=1 << 16, rays=1 << 12, builds=1,
             img=16, ladder=(2, 4), ref_spp=16, max_depth=3, sweep=(8, 16))

#: The fireball-like sparse turbulent sphere of part 1 (when no --fire scene is given):
#: Φ = clamp(−2.5·(2t − 1)), t a 4-octave Perlin turbulence, is +1 (σ = 1) where the
#: turbulence is low and −1 (σ = 1 + α = 2) where it is high: a dense unit ball with
#: sparse flame-like tongues out to radius 2.
FIRE = {"type": "hypertexture", "boundary": {"type": "sphere"}, "skeleton": "point 0 0 0",
        "perturbation": {"type": "noise", "basis": "perlin", "fractal": "turbulence",
                         "octaves": 4, "frequency": 2.0, "amplitude": -2.5, "seed": 7},
        "alpha": 1.0, "phi_at": "point", "profile": "linear", "density": 20.0,
        "albedo": {"type": "rgb", "value": [0.9, 0.6, 0.3]}}


# -- scenes -------------------------------------------------------------------------------
def field_medium(scene):
    for shape in scene.shapes():
        m = shape.interior_medium()
        if m is not None and hasattr(m, "majorant_grid"):
            return m
    raise ValueError("no hypertexture medium in the scene")


def fur_scene(res, spp):
    return mi.load_file(os.path.join(SCENES, "fur_ball.xml"), resx=res, resy=res, spp=spp)


def teapot_scene(res, spp):
    return mi.load_file(os.path.join(SCENES, "teapot_disintegration.xml"), resx=res,
                        resy=res, spp=spp)


def fire_scene(res, spp, path=None):
    if path:
        return mi.load_file(path, resx=res, resy=res, spp=spp)
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "volpath", "max_depth": 6},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0.8, 6.5],
                                                              target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "emitter": {"type": "constant", "radiance": {"type": "rgb", "value": 0.3}},
        "light": {"type": "directional", "direction": [-0.5, -0.7, -0.5],
                  "irradiance": {"type": "rgb", "value": 3.0}},
        "container": {"type": "sphere", "radius": 2.2, "bsdf": {"type": "null"},
                      "interior": FIRE},
    })


# -- part 1 -------------------------------------------------------------------------------
def bundle(medium, n):
    """An orthographic bundle along −z covering the medium's box (o, d), in scanline
    order like a camera's pixels (neighbouring lanes see neighbouring rays)."""
    lo, hi = medium.bbox_arrays
    side = int(round(np.sqrt(n)))
    u = (np.arange(side) + 0.5) / side
    xx, yy = np.meshgrid(lo[0] + u * (hi[0] - lo[0]), lo[1] + u * (hi[1] - lo[1]))
    xy = np.column_stack([xx.ravel(), yy.ravel()])
    n = len(xy)
    o = np.column_stack([xy, np.full(n, hi[2] + 0.1)]).astype(np.float32)
    return mi.Point3f(*(mi.Float(np.ascontiguousarray(o[:, k])) for k in range(3))), \
        mi.Vector3f(0.0, 0.0, -1.0)


def track(medium, grid, o, d, n, seed):
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, n)
    est, count = track_transmittance(medium, grid, o, d, mi.Float(dr.inf), sampler)
    dr.eval(est, count)
    return np.array(est, dtype=np.float64), np.array(count, dtype=np.float64)


def part1(name, medium, cfg):
    rows, summary = [], {}
    o, d = bundle(medium, cfg["rays"])
    density = float(medium.density[0])
    for res in (0, *cfg["resolutions"]):
        row = {"res": res}
        if res:
            grid = build_majorant_grid(medium.field, res, medium.density, medium.profile,
                                       medium.exponent, medium._noise_of)   # compiles
            seconds = []
            for _ in range(cfg["builds"]):
                grid, s = common.timed(build_majorant_grid, medium.field, res, medium.density,
                                       medium.profile, medium.exponent, medium._noise_of)
                seconds.append(s)
            row["build_s"] = float(np.median(seconds))
            row["memory_mib"] = grid.nbytes / 2 ** 20
            row["k"] = grid.subdivision
            n = max(1, cfg["samples"] // (res ** 3))
            check = verify_majorant(medium, grid, n=n, seed=2)
            row["valid"] = check.valid
            row["max_ratio"] = check.max_ratio
            row["tightness"] = check.tightness
            summary["mean_sigma_t"] = check.mean_sigma_t
        else:
            grid = None
            row.update(build_s=0.0, memory_mib=0.0, k=0, valid=True, max_ratio=float("nan"))
        track(medium, grid, o, d, cfg["rays"], 100)                          # warm-up
        (est, count), row["track_s"] = common.timed(track, medium, grid, o, d, cfg["rays"], 1)
        row["collisions"] = float(count.mean())
        row["T"] = float(est.mean())
        row["T_err"] = float(est.std() / np.sqrt(len(est)))
        rows.append(row)
        print(f"[{name}] res {res}: {row}", flush=True)
    rows[0]["tightness"] = summary["mean_sigma_t"] / density     # global: mean σt / density
    winner = min(rows[1:], key=lambda r: r["track_s"])
    return rows, winner["res"]


def part1_table(rows):
    base = rows[0]
    table = []
    for r in rows:
        table.append([r["res"] or "global", r["k"] or "–", r["tightness"],
                      "yes" if r["valid"] else "**NO**", r["max_ratio"], r["build_s"],
                      r["memory_mib"], r["collisions"], base["collisions"] / r["collisions"],
                      r["track_s"], base["track_s"] / r["track_s"],
                      f"{r['T']:.4f} ± {r['T_err']:.4f}"])
    return common.markdown_table(
        ["resolution", "k", "mean σt / mean μ̄", "valid", "max σt/μ̄", "build s",
         "grid MiB", "σt evals / ray", "fewer evals ×", "tracking s", "speed-up ×",
         "transmittance"], table)


# -- part 2 -------------------------------------------------------------------------------
def volpath_registered() -> bool:
    try:
        mi.load_dict({"type": "hypertexture_volpath"})
        return True
    except Exception as e:  # unknown plugin (or a required parameter we do not know)
        return "unknown plugin" not in str(e).lower()


def render(scene, integrator, spp, seed):
    img = mi.render(scene, spp=spp, seed=seed, integrator=integrator)
    dr.eval(img)
    common.sync()
    return np.array(img, dtype=np.float64)[..., :3]


def part2(name, scene, resolution, cfg):
    """Rows (method, spp, seconds, RMSE), the equal-error table and the notes of one
    scene.  ``resolution`` None: the fastest of ``cfg['sweep']`` at ``cfg['ladder'][1]``
    spp (same estimator, so equal spp is equal error up to noise)."""
    medium = field_medium(scene)
    depth = cfg["max_depth"]

    def ours(grid):
        return mi.load_dict({"type": "hypertexture_volpath", "max_depth": depth,
                             "majorant_grid": grid})
    notes, sweep = [], []
    if resolution is None:
        for res in cfg["sweep"]:
            medium.majorant_resolution = res
            render(scene, ours(True), cfg["ladder"][1], 999)           # build, compile
            _, s = common.timed(render, scene, ours(True), cfg["ladder"][1], 7)
            sweep.append([f"{res}³", s])
            print(f"[{name}] grid {res}³: {s:.2f} s at {cfg['ladder'][1]} spp", flush=True)
        resolution = cfg["sweep"][int(np.argmin([r[1] for r in sweep]))]
    medium.majorant_resolution = resolution
    methods = []
    if not medium.has_emission:
        methods.append(("(a) volpath", mi.load_dict({"type": "volpath", "max_depth": depth})))
    else:
        notes.append("(a) volpath is left out: it ignores medium emission.")
    methods += [("(b) hypertexture_volpath, global majorant", ours(False)),
                (f"(c) hypertexture_volpath, grid {resolution}³", ours(True))]
    # reference: two independent halves, so its own noise can be taken out of the MSE
    half = cfg["ref_spp"] // 2
    h1 = render(scene, ours(True), half, 12345)
    h2 = render(scene, ours(True), half, 54321)
    ref, ref_mse = 0.5 * (h1 + h2), float(np.mean((h1 - h2) ** 2)) / 4
    rows, points = [], {}
    for label, integrator in methods:
        for spp in cfg["ladder"]:
            render(scene, integrator, spp, 999)        # warm-up: kernels depend on spp
            img, s = common.timed(render, scene, integrator, spp, spp)
            mse = max(common.rmse(img, ref) ** 2 - ref_mse, 1e-30)
            rows.append([label, spp, s, np.sqrt(mse)])
            print(f"[{name}] {label} spp {spp}: {s:.2f} s, RMSE {np.sqrt(mse):.4g}",
                  flush=True)
        points[label] = (s, mse)              # the largest spp: least launch overhead
    # equal error: MSE ∝ 1/spp, so the time to reach MSE e² is s·mse/e²
    target = max(mse for _, mse in points.values())
    at = {k: s * mse / target for k, (s, mse) in points.items()}
    grid_label = methods[-1][0]
    ratios = [[k, at[k], at[k] / at[grid_label]] for k in at]
    notes.append(f"Reference noise (MSE {ref_mse:.3g}) subtracted from every MSE.")
    return rows, ratios, float(np.sqrt(target)), sweep, notes


# -- main ---------------------------------------------------------------------------------
def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run")
    ap.add_argument("--part", choices=("1", "2", "both"), default="both")
    ap.add_argument("--resolution", type=int, help="grid resolution of part 2 (default: "
                    "the fastest of 16, 32, 64 on each scene)")
    ap.add_argument("--fire", help="an XML scene for the fire (default: the built-in "
                    "sparse turbulent sphere; part 2 uses scenes/fireball.xml if present)")
    ap.add_argument("--out", help="folder for RESULTS.md (default: benchmarks/, quick: temp)")
    args = ap.parse_args()
    cfg = QUICK if args.quick else FULL
    out_dir = args.out or (tempfile.mkdtemp(prefix="bench_majorant_") if args.quick
                           else common.HERE)
    info = common.machine_info()
    fire_path = args.fire
    if fire_path is None and os.path.isfile(os.path.join(SCENES, "fireball.xml")):
        fire_path_2 = os.path.join(SCENES, "fireball.xml")
    else:
        fire_path_2 = fire_path
    scenes = {"fur ball": lambda r, s, part: fur_scene(r, s),
              "teapot": lambda r, s, part: teapot_scene(r, s),
              "fire": lambda r, s, part: fire_scene(r, s, fire_path if part == 1
                                                    else fire_path_2)}
    text = [f"Generated by `{common.command_line()}`.", "", common.machine_markdown(info),
            "The machine was shared with other jobs: compare ratios within one table.", ""]
    winners = {}
    header = list(text)
    if args.part in ("1", "both"):
        text += ["### Part 1: tightness, build cost and tracking speed against resolution",
                 "", "Tightness = mean σt / mean μ̄ over the medium's box (uniform samples; "
                 "for the global majorant mean σt / density): the fraction of tentative "
                 "collisions that are real.  Build: median of warm builds (`k` sub-boxes "
                 "per cell axis bound the noise; fixed budget of 2²² sub-boxes).  "
                 f"Tracking: delta tracking of {cfg['rays']} parallel rays through the box "
                 "(grid DDA nested in the tracking loop), warm.  'valid' = no sampled σt "
                 "above the grid.", ""]
        for name, make in scenes.items():
            medium = field_medium(make(8, 1, 1))
            medium.majorant_resolution = 0          # grids are built here, by hand
            rows, winners[name] = part1(name, medium, cfg)
            text += [f"**{name}** (density {float(medium.density[0]):g}; "
                     f"winner: {winners[name]}³)", "", part1_table(rows), ""]
    if args.part in ("1", "both"):       # part 2 has a section of its own
        common.write_section(SECTION, "\n".join(text), os.path.join(out_dir, "RESULTS.md"))
    if args.part in ("2", "both"):
        text = header + ["### Part 2: error against time of the path tracers", ""]
        if not volpath_registered():
            msg = ("Skipped: the integrator `hypertexture_volpath` is not registered on "
                   "this branch; rerun `python benchmarks/bench_majorant.py --part 2` "
                   "after it is merged.")
            print(msg)
            text += [msg, ""]
        else:
            text += ["RMSE against a reference of hypertexture_volpath with the grid "
                     f"({cfg['ref_spp']} spp, two halves of independent seeds), each render "
                     "warm (compiled); equal-error time from each method's largest spp "
                     "with MSE ∝ 1/spp.", ""]
            for name in ("fur ball", "fire"):        # the scenes of issue 6 §6
                make = scenes[name]
                scene = make(cfg["img"], 1, 2)
                rows, ratios, target, sweep, notes = part2(name, scene, args.resolution, cfg)
                text += [f"**{name}**, {cfg['img']}², max_depth {cfg['max_depth']}", ""]
                if sweep:
                    text += [f"Grid resolution (seconds at {cfg['ladder'][1]} spp; the "
                             "fastest is used):", "",
                             common.markdown_table(["grid", "seconds"], sweep), ""]
                text += [common.markdown_table(["method", "spp", "seconds", "RMSE"], rows),
                         "", f"Time to reach RMSE {target:.4g}:", "",
                         common.markdown_table(["method", "seconds", "× the grid's"], ratios),
                         "", *notes, ""]
        common.write_section(SECTION + "_render", "\n".join(text),
                             os.path.join(out_dir, "RESULTS.md"))
    print(f"wrote {os.path.join(out_dir, 'RESULTS.md')}")


if __name__ == "__main__":
    main()
