"""Fire benchmarks (issue 16), written into the "Fire" section of RESULTS.md.

Parts (``--parts``, default all; ``plot`` redraws fire.png from the cached runs of
``fire_parts.json``):

- ``eval``: time per spp of ``scenes/fireball.xml`` as it was at ``--before`` (a git
  revision exported with ``git archive``; hypertexture_volpath, emission sampling off)
  with one field evaluation per tentative collision (this tree) against two (that
  revision), the two trees rendered alternately in fresh processes of the same run;
- ``floor``: a fire beside a diffuse floor and sphere: image RMSE against render time
  with and without emission sampling (``emission_sampling``), and the equal-time MSE
  ratio on the lit floor; plot ``benchmarks/fire.png``;
- ``ball``: an optically thick, black, uniformly emitting ball lighting a floor, with
  emission sampling, against the same ball as a Mitsuba area light rendered by ``path``
  (MSE on the floor at equal time).

    PYTHONPATH=. python benchmarks/bench_fire.py [--parts eval,floor,ball] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

_WORKER = r"""
import json, sys, time
import drjit as dr, mitsuba as mi
mi.set_variant('llvm_ad_rgb')
import mi_hypertex
res, spp, runs = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
scene = mi.load_file(sys.argv[4], resx=res, resy=res, spp=spp)
if hasattr(scene.integrator(), 'emission_sampling'):   # the same estimator in both trees
    scene.integrator().emission_sampling = False
img = mi.render(scene, seed=100); dr.eval(img); dr.sync_thread()      # compile
out = []
for s in range(runs):
    dr.set_flag(dr.JitFlag.KernelHistory, True); dr.kernel_history()
    t0 = time.perf_counter(); img = mi.render(scene, seed=s); dr.eval(img); dr.sync_thread()
    wall = time.perf_counter() - t0
    kern = sum(k.get('execution_time', 0.0) for k in dr.kernel_history()
               if k.get('type') == dr.KernelType.JIT) / 1000.0
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    out.append((kern / spp, wall / spp))
print(json.dumps(out))
"""


def part_eval(args):
    """Fireball time per spp, before (two evaluations) and after (one)."""
    import common
    trees = {}
    tmp = tempfile.mkdtemp(prefix="bench_fire_")
    before = common.extract_tree(args.before, os.path.join(tmp, "before"))
    trees[f"before ({args.before}, W twice)"] = before
    trees["after (one evaluation)"] = ROOT
    scene = os.path.join(before, "scenes", "fireball.xml")     # the same scene for both
    times = {k: [] for k in trees}
    for _ in range(args.rounds):                       # alternate: same machine load
        for name, tree in trees.items():
            env = dict(os.environ, PYTHONPATH=tree)
            r = subprocess.run([sys.executable, "-c", _WORKER, str(args.res), str(args.spp),
                                "3", scene], env=env, capture_output=True, text=True,
                               check=True, cwd=tree)
            times[name] += json.loads(r.stdout.strip().splitlines()[-1])
    rows = [[name, f"{1e3 * np.median([k for k, _ in t]):.1f}",
             f"{1e3 * np.min([k for k, _ in t]):.1f}",
             f"{1e3 * np.median([w for _, w in t]):.1f}", len(t)]
            for name, t in times.items()]
    keys = list(times)
    ratio = np.median([k for k, _ in times[keys[0]]]) / \
        np.median([k for k, _ in times[keys[1]]])
    return rows, ratio


_DEFAULTS_WORKER = r"""
import json, sys, time, warnings
import drjit as dr, mitsuba as mi, numpy as np
mi.set_variant('llvm_ad_rgb')
import mi_hypertex
path, integrator, res, spp = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
warnings.simplefilter('ignore')
t0 = time.perf_counter()
scene = mi_hypertex.load_file(path, {'resx': str(res), 'resy': str(res), 'spp': str(spp),
                                     'integrator': integrator}, parallel=False)
img = mi.render(scene, seed=100); dr.eval(img); dr.sync_thread()
first = time.perf_counter() - t0
times, means = [], []
for s in range(2):
    t0 = time.perf_counter(); img = mi.render(scene, seed=s); dr.eval(img); dr.sync_thread()
    times.append(time.perf_counter() - t0)
    means.append(float(np.mean(np.array(img))))
print(json.dumps({'first': first, 'render': min(times), 'mean': sum(means) / 2}))
"""

#: shipped scenes with a medium, rendered by Mitsuba's volpath and by ours
MEDIUM_SCENES = ("fur_ball", "ball_fluttering", "pawn_waving", "cotton_torus", "skin_ground",
                 "box_discontinuity", "teapot_disintegration", "fireball", "stick_burning",
                 "campfire")


def part_defaults(args):
    """Per medium scene: first render (load + compile + render) and a warm render with
    volpath and with hypertexture_volpath (fresh process each), and the image means."""
    rows = []
    for name in MEDIUM_SCENES:
        path = os.path.join(ROOT, "scenes", f"{name}.xml")
        out = {}
        for integrator in ("volpath", "hypertexture_volpath"):
            r = subprocess.run([sys.executable, "-c", _DEFAULTS_WORKER, path, integrator,
                                str(args.defaults_res), str(args.defaults_spp)],
                               env=dict(os.environ, PYTHONPATH=ROOT), capture_output=True,
                               text=True, cwd=ROOT)
            if r.returncode != 0:
                raise RuntimeError(f"{name} with {integrator}: {r.stderr[-2000:]}")
            out[integrator] = json.loads(r.stdout.strip().splitlines()[-1])
        v, h = out["volpath"], out["hypertexture_volpath"]
        # the scene's own resolution and spp: a full render ≈ setup + warm render × scale
        text = open(path).read()
        dflt = {k: int(re.search(rf'<default name="{k}" value="(\d+)"', text).group(1))
                for k in ("resx", "resy", "spp")}
        scale = dflt["resx"] * dflt["resy"] * dflt["spp"] / (args.defaults_res ** 2
                                                            * args.defaults_spp)
        full = [o["first"] - o["render"] + o["render"] * scale for o in (v, h)]
        rows.append([name, f"{v['first']:.1f}", f"{v['render']:.2f}", f"{h['first']:.1f}",
                     f"{h['render']:.2f}", f"{v['render'] / h['render']:.1f}×",
                     f"{full[0]:.0f} / {full[1]:.0f}",
                     f"{v['mean']:.4f} / {h['mean']:.4f}"])
        print(rows[-1], flush=True)
    return rows


T = None  # mi.ScalarTransform4f once a variant is set


def _camera(res, spp, origin, target, fov=40):
    import mitsuba as mi
    return {"type": "perspective", "fov": fov,
            "to_world": mi.ScalarTransform4f().look_at(origin=origin, target=target,
                                                       up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": res, "height": res,
                     "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": spp}}


def fire_beside_floor(mode, res, spp):
    """A thin, scattering flame (linear profile, fBm at P, blackbody ramp) beside a diffuse
    sphere on a diffuse floor, at night; ``mode``: 'off' (no emission sampling), 'cone'
    (the cone strategy only), 'all' (cone + points)."""
    import mitsuba as mi
    tf = mi.ScalarTransform4f
    flame = {"type": "hypertexture", "boundary": {"type": "sphere", "radius": 0.45,
                                                  "center": [-0.6, 0.6, 0]},
             "skeleton": "segment -0.6 0.4 0 -0.6 0.8 0", "profile": "linear",
             "density": 6.0, "albedo": 0.2, "alpha": 0.8,
             "perturbation": {"type": "noise", "fractal": "fbm", "octaves": 3,
                              "frequency": 4.0, "amplitude": 2.0},
             "temperature_skeleton": 1900.0, "temperature_boundary": 900.0,
             "emission_scale": 3.0}
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "hypertexture_volpath", "max_depth": 4,
                       "emission_sampling": mode != "off", "emission_points": mode == "all"},
        "sensor": _camera(res, spp, [0.3, 1.6, 3.6], [0, 0.35, 0]),
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.002}},
        "fire": {"type": "cube", "to_world": tf().translate([-0.6, 0.6, 0]).scale(0.85),
                 "bsdf": {"type": "null"}, "interior": flame},
        "ball": {"type": "sphere", "radius": 0.35, "center": [0.55, 0.35, 0.1],
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb",
                                                             "value": [0.7, 0.7, 0.7]}}},
        "floor": {"type": "rectangle", "to_world": tf().rotate([1, 0, 0], -90).scale(4),
                  "bsdf": {"type": "diffuse", "reflectance": 0.5}},
    })


def thick_ball(kind, res, spp):
    """An optically thick (σt = 2000), black (albedo 0), uniformly emitting (Le = 4) ball
    of radius 0.3 above a floor (alpha 0: no perturbation, so W > 0 exactly inside H, and
    the field's proved ball, the cone of emission sampling and the tracking interval are
    H itself): as a hypertexture with emission sampling ('medium', default majorant grid),
    or as a sphere area light of the same radiance rendered by Mitsuba's path ('area')."""
    import mitsuba as mi
    tf = mi.ScalarTransform4f
    scene = {"type": "scene", "sensor": _camera(res, spp, [0, 1.2, 3.0], [0, 0.3, 0]),
             "floor": {"type": "rectangle", "to_world": tf().rotate([1, 0, 0], -90).scale(3),
                       "bsdf": {"type": "diffuse", "reflectance": 0.5}}}
    if kind == "area":
        scene["integrator"] = {"type": "path", "max_depth": 4}
        scene["ball"] = {"type": "sphere", "radius": 0.3, "center": [0, 0.6, 0],
                         "emitter": {"type": "area", "radiance": 4.0}}
    else:
        scene["integrator"] = {"type": "hypertexture_volpath", "max_depth": 4}
        scene["ball"] = {"type": "sphere", "radius": 0.32, "center": [0, 0.6, 0],
                         "bsdf": {"type": "null"},
                         "interior": {"type": "hypertexture", "profile": "hard",
                                      "boundary": {"type": "sphere", "radius": 0.3,
                                                   "center": [0, 0.6, 0]},
                                      "skeleton": "point 0 0.6 0", "density": 2000.0,
                                      "albedo": 0.0, "emission": 4.0, "alpha": 0.0}}
    return mi.load_dict(scene)


def reference(make, mode, res, spp, parts=4):
    """The mean of ``parts`` independent renders of ``spp`` each (seeds 900…)."""
    from common import render
    scene = make(mode, res, spp)
    return np.mean([render(scene, spp, seed=900 + k) for k in range(parts)], axis=0)


def _efficiency_runs(make, modes, res, spp_list, ref, mask, seeds=3):
    """{mode: [(spp, kernel seconds, image RMSE, masked MSE, wall seconds)]} (warm
    renders, mean over seeds; the modes rendered in turn, seed by seed, so that the
    shared machine's load falls on all of them alike).  The time used for comparisons is
    the render kernels' execution time (Dr.Jit's kernel history, median over seeds): the
    per-render Python tracing of the integrator (seconds on the loaded shared machine,
    independent of spp) is left out."""
    from common import KernelLog, render
    out = {mode: [] for mode in modes}
    for spp in spp_list:
        scenes = {mode: make(mode, res, spp) for mode in modes}
        for scene in scenes.values():
            render(scene, spp, seed=10_000)                      # compile
        rec = {mode: ([], [], [], []) for mode in modes}
        for s in range(seeds):
            for mode, scene in scenes.items():
                t0 = time.perf_counter()
                with KernelLog() as log:
                    im = render(scene, spp, seed=s)
                err, mse, wall, kern = rec[mode]
                wall.append(time.perf_counter() - t0)
                kern.append(log.execution_s)
                err.append(np.sqrt(np.mean((im - ref) ** 2)))
                mse.append(np.mean((im - ref)[mask] ** 2))
        for mode in modes:
            err, mse, wall, kern = rec[mode]
            out[mode].append((spp, float(np.median(kern)), float(np.mean(err)),
                              float(np.mean(mse)), float(np.median(wall))))
            print(mode, out[mode][-1], flush=True)
    return out


def part_floor(args):
    res = 48 if args.quick else 64
    ref_spp = 512 if args.quick else 1024
    ref = reference(fire_beside_floor, "all", res, ref_spp)   # 4 × ref_spp, own seeds
    mask = np.zeros(ref.shape[:2], bool)
    mask[int(0.72 * res):, :] = True                      # the lit floor, below the fire
    runs = _efficiency_runs(fire_beside_floor, ("off", "cone", "all"), res,
                            (8, 32) if args.quick else (8, 32, 128), ref, mask)
    return runs, res, 4 * ref_spp


def part_ball(args):
    res = 48 if args.quick else 64
    ref_spp = 2048 if args.quick else 8192
    ref = reference(thick_ball, "area", res, ref_spp)
    mask = np.zeros(ref.shape[:2], bool)
    mask[int(0.75 * res):, :] = True
    runs = _efficiency_runs(thick_ball, ("area", "medium"), res,
                            (8, 32) if args.quick else (8, 32, 128), ref, mask)
    return runs, res, 4 * ref_spp


def _equal_time_ratio(runs, a, b):
    """MSE ratio of ``b`` over ``a`` at equal time, from each one's largest run:
    MSE ∝ 1/time for an unbiased estimator."""
    sa, ta, _, ma, _ = runs[a][-1]
    sb, tb, _, mb, _ = runs[b][-1]
    return (mb * tb) / (ma * ta)


def _run_table(runs):
    rows = []
    for mode, rs in runs.items():
        for spp, t, err, mse, wall in rs:
            rows.append([mode, spp, f"{t:.3f}", f"{wall:.2f}", f"{err:.4g}", f"{mse:.3g}",
                         f"{1.0 / (mse * t):.3g}"])
    return markdown_table(["estimator", "spp", "kernel s", "wall s", "image RMSE",
                           "floor MSE", "1 / (MSE·kernel s)"], rows)


def _plot(floor, ball, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, (runs, title) in zip(axes, ((floor, "fire beside a floor and a sphere"),
                                        (ball, "thick emitting ball vs area light"))):
        if runs is None:
            continue
        for k, (mode, rs) in enumerate(runs.items()):
            colour = f"C{k}"
            ax.loglog([r[1] for r in rs], [np.sqrt(r[3]) for r in rs], "o-", color=colour,
                      label=f"{mode}: floor")
            ax.loglog([r[1] for r in rs], [r[2] for r in rs], "s--", color=colour,
                      alpha=0.5, label=f"{mode}: image")
        ax.set_xlabel("render kernels' time (s)")
        ax.set_ylabel("RMSE (floor rows; whole image dashed)")
        ax.set_title(title, fontsize=10)
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def markdown_table(*a, **k):
    from common import markdown_table as table
    return table(*a, **k)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="eval,floor,ball")
    ap.add_argument("--before", default="801517e", help="revision with two evaluations")
    ap.add_argument("--res", type=int, default=96)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--defaults-res", type=int, default=64)
    ap.add_argument("--defaults-spp", type=int, default=8)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    parts = args.parts.split(",")

    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_hypertex  # noqa: F401
    from common import command_line, machine_info, machine_markdown, markdown_table, \
        write_section

    cache = os.path.join(HERE, "fire_parts.json")      # each part's latest markdown
    done = json.load(open(cache)) if os.path.exists(cache) else {}
    stamp = f"{machine_markdown(machine_info())} Command: `{command_line()}`."
    if "eval" in parts:
        rows, ratio = part_eval(args)
        done["eval"] = "\n".join([
            "### One field evaluation per tentative collision", "", stamp, "",
            f"`scenes/fireball.xml`, {args.res}², {args.spp} spp, hypertexture_volpath; "
            f"the two trees rendered alternately in fresh processes ({args.rounds} rounds "
            "× 3 renders each).", "",
            markdown_table(["tree", "kernel ms / spp (median)", "kernel ms / spp (min)",
                            "wall ms / spp (median)", "renders"], rows),
            "", f"Speed-up of the render kernels (median): **{ratio:.2f}×** (wall time "
            "also holds the per-render Python tracing of the integrator).", ""])
        print(done["eval"])
    floor = ball = None
    if "floor" in parts:
        floor, res, ref_spp = part_floor(args)
        ratio = _equal_time_ratio(floor, "all", "off")
        ratio_cone = _equal_time_ratio(floor, "cone", "off")
        done["floor"] = "\n".join([
            "### Emission sampling: a fire lighting a floor and a sphere", "", stamp, "",
            f"`fire_beside_floor` in `bench_fire.py`: a thin scattering flame (blackbody "
            f"ramp) beside a diffuse sphere on a diffuse floor, {res}², hypertexture_volpath "
            f"max_depth 4; reference: the mean of 4 independent renders with sampling, "
            f"{ref_spp} spp in all. *off*: emission found only by the paths' own free "
            "flights; *cone*: + the cone-direction strategy (its sphere: the flame's "
            "proved bounds); *all* (the default): + the point strategy, drawn with "
            "probability c from the visible share of its mass (here c ≈ 0.87), and the "
            "cone narrowed to the ball holding all but 0.2·c of the flame's majorant "
            "mass, three-way MIS. Floor MSE on the bottom rows (lit floor only); the "
            "estimators rendered in turn, seed by seed.", "", _run_table(floor), "",
            f"Equal-time floor MSE, off / all: **{ratio:.1f}×** (off / cone: "
            f"{ratio_cone:.1f}×). Plot: `benchmarks/fire.png` (left).", ""])
        print(done["floor"])
    if "ball" in parts:
        ball, res, ref_spp = part_ball(args)
        ratio = _equal_time_ratio(ball, "area", "medium")
        done["ball"] = "\n".join([
            "### Thick emitting ball vs the same ball as an area light", "", stamp, "",
            f"`thick_ball`: σt = 2000, albedo 0, Le = 4, radius 0.3, above a diffuse floor, "
            f"{res}². *medium*: hypertexture_volpath with emission sampling (defaults: "
            f"the cone is the field's proved ball, the tracking interval box ∩ ball, "
            f"point chance c ≈ 5·10⁻⁵); *area*: a sphere area light of radiance 4 "
            f"rendered by Mitsuba's `path`; reference: `path`, 4 renders, {ref_spp} spp in "
            f"all (both converge to it); rendered in turn, seed by seed.", "",
            _run_table(ball), "",
            f"Equal-time floor MSE, medium / area light: **{ratio:.1f}×** (1 would be the "
            "area light's efficiency). Plot: `benchmarks/fire.png` (right).", ""])
        print(done["ball"])
    if floor is not None:
        done["floor_runs"] = floor
    if ball is not None:
        done["ball_runs"] = ball
    if floor is not None or ball is not None or "plot" in parts:
        _plot(done.get("floor_runs"), done.get("ball_runs"), os.path.join(HERE, "fire.png"))
    if "defaults" in parts:
        rows = part_defaults(args)
        done["defaults"] = "\n".join([
            "### Which integrator renders each shipped medium scene fastest", "", stamp, "",
            f"{args.defaults_res}², {args.defaults_spp} spp, each cell a fresh process. "
            "*first*: load + build (majorant grid) + compile + render, seconds; *render*: "
            "the best of two warm renders, seconds; *mean*: the image mean of the warm "
            "render (volpath / ours; volpath shows no medium emission, so the fire scenes "
            "differ); *est. full render*: setup + the warm render scaled to the scene's "
            "own resx·resy·spp.", "",
            markdown_table(["scene", "volpath first", "volpath render", "ours first",
                            "ours render", "render speed-up",
                            "est. full render at the scene's defaults, s (volpath / ours)",
                            "mean"], rows), ""])
        print(done["defaults"])
    if not args.no_write:
        with open(cache, "w") as f:
            json.dump(done, f, indent=1)
        body = ["## Fire: emission sampling and one evaluation per collision "
                "(`bench_fire.py`)", ""]
        body += [done[k] for k in ("floor", "ball", "eval", "defaults") if k in done]
        write_section("bench_fire", "\n".join(body))


if __name__ == "__main__":
    main()
