"""Fire benchmarks (issue 16), written into the "Fire" section of RESULTS.md.

Parts (``--parts``, default all):

- ``eval``: time per spp of ``scenes/fireball.xml`` (hypertexture_volpath) with one field
  evaluation per tentative collision (this tree) against two (``--before``, a git
  revision exported with ``git archive``), the two trees rendered alternately in fresh
  processes of the same run;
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
img = mi.render(scene, seed=100); dr.eval(img); dr.sync_thread()      # compile
out = []
for s in range(runs):
    t0 = time.perf_counter(); img = mi.render(scene, seed=s); dr.eval(img); dr.sync_thread()
    out.append((time.perf_counter() - t0) / spp)
print(json.dumps(out))
"""


def part_eval(args):
    """Fireball time per spp, before (two evaluations) and after (one)."""
    trees = {}
    tmp = tempfile.mkdtemp(prefix="bench_fire_")
    before = os.path.join(tmp, "before")
    os.makedirs(before)
    archive = subprocess.run(["git", "archive", args.before], cwd=ROOT, check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", before], input=archive, check=True)
    trees[f"before ({args.before}, W twice)"] = before
    trees["after (one evaluation)"] = ROOT
    scene = os.path.join(ROOT, "scenes", "fireball.xml")
    times = {k: [] for k in trees}
    for _ in range(args.rounds):                       # alternate: same machine load
        for name, tree in trees.items():
            env = dict(os.environ, PYTHONPATH=tree)
            r = subprocess.run([sys.executable, "-c", _WORKER, str(args.res), str(args.spp),
                                "3", scene], env=env, capture_output=True, text=True,
                               check=True, cwd=tree)
            times[name] += json.loads(r.stdout.strip().splitlines()[-1])
    rows = [[name, f"{1e3 * np.median(t):.1f}", f"{1e3 * np.min(t):.1f}", len(t)]
            for name, t in times.items()]
    keys = list(times)
    ratio = np.median(times[keys[0]]) / np.median(times[keys[1]])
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
                                     'integrator': integrator})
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
        rows.append([name, f"{v['first']:.1f}", f"{v['render']:.2f}", f"{h['first']:.1f}",
                     f"{h['render']:.2f}", f"{v['render'] / h['render']:.1f}×",
                     f"{v['mean']:.4f} / {h['mean']:.4f}"])
        print(rows[-1], flush=True)
    return rows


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
            markdown_table(["tree", "ms / spp (median)", "ms / spp (min)", "renders"], rows),
            "", f"Speed-up (median): **{ratio:.2f}×**.", ""])
        print(done["eval"])
    if "defaults" in parts:
        rows = part_defaults(args)
        done["defaults"] = "\n".join([
            "### Which integrator renders each shipped medium scene fastest", "", stamp, "",
            f"{args.defaults_res}², {args.defaults_spp} spp, each cell a fresh process. "
            "*first*: load + build (majorant grid) + compile + render, seconds; *render*: "
            "the best of two warm renders, seconds; *mean*: the image mean of the warm "
            "render (volpath / ours; volpath shows no medium emission, so the fire scenes "
            "differ).", "",
            markdown_table(["scene", "volpath first", "volpath render", "ours first",
                            "ours render", "render speed-up", "mean"], rows), ""])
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
