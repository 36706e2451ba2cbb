"""What a scene's first render pays that its second does not, through the CLI's own path.

    python benchmarks/bench_first_render.py --before 1ae9776            # writes its section
    python benchmarks/bench_first_render.py --before 1ae9776 --quick    # small, prints only

Each (scene, tree) runs in a fresh process, *before* (the tree of git revision REV, ``git
archive`` into a temporary folder) and *after* (this checkout) alternating.  The process
calls :func:`mi_hypertex.commands.render.render` — what ``mi-hypertex render SCENE --res
WxH --spp N --passes 2 -q`` runs after parsing its arguments — with ``mi.render`` wrapped
to time each pass on the process clock (CPU s) and to count the JIT kernels it compiled
(Dr.Jit's kernel history: a cache hit, in memory or on disk, compiles nothing) and their
compile time.  Then it renders the same loaded scene again with the same passes: the
*second render*, what every later render of a session costs.  The majorant grid is built
inside the first render's first pass, as in the command.

``cold``: a fresh ``$HOME`` (Dr.Jit's kernel cache is ``$HOME/.drjit``): a user's first
run on a machine.  ``warm``: the same ``$HOME`` again (the kernels on disk): every later
run.  For texel-skin scenes a separate process per tree counts the skin's locate lanes
(``mi_hypertex.geometry.skin.STATS``) of each render: the first holds the majorant grid's
witnesses.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SECTION = "bench_first_render"
SCENES = ["cotton_torus", "skin_ground", "fireball", "fur_ball", "teapot_disintegration"]
SKIN_SCENES = {"cotton_torus", "skin_ground"}

WORKER = r'''
import json, os, sys, time
import drjit as dr, mitsuba as mi
t0 = time.process_time()
import mi_hypertex
sys.path.insert(0, os.environ["BENCH_DIR"])
from common import KernelLog              # (this checkout's benchmarks, either tree)
from mi_hypertex.commands import render as command
import mi_hypertex.scene as scene_mod
import mi_hypertex.geometry.skin as skin
path, out, res, spp, count = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5] == "1"
res = tuple(int(x) for x in res.split("x"))
info = {"import_s": time.process_time() - t0, "passes": []}
if count:
    skin.STATS = {"count": dr.zeros(mi.UInt32, 1)}
load = scene_mod.load_scene
def timed_load(*a, **k):
    c = time.process_time()
    r = load(*a, **k)
    dr.sync_thread()
    info["load_s"] = time.process_time() - c
    return r
scene_mod.load_scene = timed_load
kept = {}
render = mi.render
def timed_render(scene, *a, **k):
    kept.setdefault("scene", scene)
    kept.setdefault("calls", []).append((a, k))
    with KernelLog() as log:
        c, w = time.process_time(), time.perf_counter()
        img = render(scene, *a, **k)
        dr.eval(img)
        dr.sync_thread()
        p = {"cpu_s": time.process_time() - c, "wall_s": time.perf_counter() - w}
    ks = log.kernels
    p["kernels"] = len(ks)
    p["compiled"] = log.compiled
    p["compile_s"] = log.codegen_s
    p["compiled_ops"] = [(x.get("operation_count"), x.get("size")) for x in ks
                         if not x.get("cache_hit", False)]
    # the path tracer's kernel: the largest over the pass's wavefront (a grid build's
    # kernels can be larger)
    lanes = res[0] * res[1] * int(k.get("spp", 0))
    big = max([x for x in ks if x.get("size") == lanes] or ks,
              key=lambda x: x.get("operation_count", 0))
    p["render_kernel"] = big.get("hash", "")[:10]
    if count:
        p["skin_lanes"] = int(skin.STATS["count"][0])
        skin.STATS["count"] = dr.zeros(mi.UInt32, 1)
    info["passes"].append(p)
    return img
mi.render = timed_render
command.render(path, out, spp=spp, res=res, passes=2, progress=False)
for a, k in list(kept["calls"]):          # the second render: the same passes again
    timed_render(kept["scene"], *a, **k)
media = [s.interior_medium() for s in kept["scene"].shapes() if s.interior_medium() is not None]
info["variant"] = mi.variant()
info["majorant_builds"] = sum(getattr(m, "majorant_builds", 0) for m in media)
print("RESULT " + json.dumps(info))
'''


def run_worker(tree, scene, res, spp, home, count, tmp):
    worker = os.path.join(tmp, "worker.py")
    with open(worker, "w") as f:
        f.write(WORKER)
    env = {**os.environ, "PYTHONPATH": tree, "HOME": home, "BENCH_DIR": HERE}
    out = os.path.join(tmp, f"{scene}.exr")
    p = subprocess.run([sys.executable, worker, os.path.join("scenes", f"{scene}.xml"), out,
                        res, str(spp), "1" if count else "0"], cwd=tree, env=env,
                       capture_output=True, text=True, timeout=1800)
    lines = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
    if p.returncode or not lines:
        raise RuntimeError(f"worker failed ({tree}, {scene}):\n{p.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def summary(info):
    """(first render, second render) dicts summed over their passes."""
    n = len(info["passes"]) // 2
    out = []
    for part in (info["passes"][:n], info["passes"][n:]):
        out.append({k: sum(p[k] for p in part) for k in ("cpu_s", "wall_s", "compiled",
                                                          "compile_s", "kernels")} |
                   {"each": [round(p["cpu_s"], 2) for p in part],
                    "kernel": [p["render_kernel"] for p in part],
                    "skin_lanes": [p.get("skin_lanes") for p in part]})
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", required=True, help="git revision of the 'before' tree")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--res", default="128x96")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=1, help="cold+warm runs per tree")
    ap.add_argument("--quick", action="store_true", help="32x24, 4 spp, print only")
    args = ap.parse_args(argv)
    if args.quick:
        args.res, args.spp = "32x24", 4
    scenes = args.scenes.split(",")
    sys.path.insert(0, HERE)
    import common                                         # noqa: E402  (after the parse)
    t_start = time.perf_counter()
    rows, counts, variant = [], [], [None]
    with tempfile.TemporaryDirectory() as tmp:
        before = common.extract_tree(args.before, os.path.join(tmp, "before"))
        trees = {f"before ({args.before})": before, "after": ROOT}
        for scene in scenes:
            for r in range(args.rounds):
                for name, tree in trees.items():
                    home = tempfile.mkdtemp(dir=tmp)
                    for cache in ("cold", "warm"):
                        info = run_worker(tree, scene, args.res, args.spp, home, False, tmp)
                        variant[0] = info["variant"]
                        first, second = summary(info)
                        row = [scene, name, cache, f"{info['load_s']:.2f}",
                               f"{first['cpu_s']:.2f} ({' + '.join(map(str, first['each']))})",
                               first["compiled"], f"{first['compile_s']:.2f}",
                               f"{second['cpu_s']:.2f}", second["compiled"],
                               f"{second['compile_s']:.2f}",
                               f"{first['cpu_s'] / max(second['cpu_s'], 1e-9):.1f}×",
                               " / ".join(first["kernel"] + second["kernel"]),
                               info["majorant_builds"]]
                        rows.append(row)
                        print(row, flush=True)
            if scene in SKIN_SCENES:
                for name, tree in trees.items():
                    home = tempfile.mkdtemp(dir=tmp)
                    first, second = summary(run_worker(tree, scene, args.res, args.spp, home,
                                                       True, tmp))
                    counts.append([scene, name, " + ".join(map(str, first["skin_lanes"])),
                                   " + ".join(map(str, second["skin_lanes"]))])
                    print(counts[-1], flush=True)
    total = time.perf_counter() - t_start
    body = report(rows, counts, args, common, total, variant[0])
    print(body)
    if not args.quick:
        common.write_section(SECTION, body)


def report(rows, counts, args, common, total, variant):
    info = {**common.machine_info(), "variant": variant}
    return "\n".join([
        "## A scene's first render against its second: the render command "
        "(`bench_first_render.py`)", "",
        f"Generated by `{common.command_line()}` (before = `git archive {args.before}`, "
        f"after = this checkout, alternating, one fresh process each; total {total:.0f} s).",
        "", common.machine_markdown(info),
        "The machine was shared with other jobs (2 cores, 3 helpers and a lead): compare "
        "rows of one scene within this table.", "",
        f"`mi-hypertex render scenes/SCENE.xml --res {args.res} --spp {args.spp} --passes 2 "
        "-q` (its `render()` in a fresh process, `mi.render` timed per pass), then the "
        "same loaded scene rendered again with the same passes. CPU s of the process; "
        "*first* includes the majorant grid's build (inside its first pass, as in the "
        "command) and the kernels it compiles; *cold*: an empty Dr.Jit kernel cache (a "
        "fresh `$HOME`: a user's first run), *warm*: the same `$HOME` again (the kernels "
        "on disk). *render kernel*: the hash of each pass's largest kernel (first "
        "render's two passes / second render's).", "",
        common.markdown_table(
            ["scene", "tree", "cache", "load CPU s", "first render CPU s (passes)",
             "compiled", "compile s", "second render CPU s", "compiled", "compile s",
             "first / second", "render kernel per pass", "grid builds"], rows),
        "",
        "Skin locate lanes per pass (`skin.STATS`, a separate process per tree; the "
        "first pass holds the majorant grid's witnesses, W at the centres of the boxes "
        "its bounds left positive):", "",
        common.markdown_table(["scene", "tree", "first render (passes)",
                               "second render (passes)"], counts) if counts else "(none)",
    ])


if __name__ == "__main__":
    main()
