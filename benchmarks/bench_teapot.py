"""The paper's own figure as a yardstick (issue 17 §4): ``scenes/teapot_disintegration.xml``
at the paper's 400×300 and 9 spp in ``hypertexture_volpath``, before and after, and a
block z-test showing that the image's expectation did not change.

    python benchmarks/bench_teapot.py                  # before = 5c648bb, writes RESULTS.md
    python benchmarks/bench_teapot.py --before REV     # another baseline
    python benchmarks/bench_teapot.py --quick          # smoke run, prints only

*Before* is the tree of git revision REV (``git archive`` into a temporary folder), run by
this same script in a subprocess; *after* is this checkout; the parts alternate between
the two in one run.  Timings are CPU seconds of the rendering process (all its threads,
``time.process_time``) and wall seconds; on a machine shared with other jobs compare the
ratio of one run, not seconds across runs.

1. Speed: the scene as shipped (its majorant grid at 64³), ``-D resx=400 resy=300
   spp=9``.  *First* = the first ``mi.render`` after loading (majorant grid build and
   kernel compilation included), *warm* = a second render (what every further frame of
   an animation costs).
2. Expectation: K independent renders (distinct seeds) per tree at a small size; per
   block of B×B pixels the mean over the K renders and its standard error;
   z = (after − before)/√(se²_after + se²_before) per block and channel.  Under an
   unchanged expectation the z are about N(0, 1) (Student-t with 2K − 2 degrees of
   freedom): mean ≈ 0, RMS ≈ 1, few beyond 3.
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
BEFORE = "5c648bb"
SCENE = os.path.join("scenes", "teapot_disintegration.xml")
FULL = dict(speed=(400, 300, 9), images=(100, 75, 16, 8), block=5)
QUICK = dict(speed=(64, 48, 2), images=(32, 24, 2, 3), block=4)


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
    ap.add_argument("--part", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    if args.part == "speed":
        return part_speed(cfg, args.out)
    if args.part == "images":
        return part_images(cfg, args.out, args.seed)

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        before = os.path.join(tmp, "before")
        os.makedirs(before)
        archive = subprocess.run(["git", "archive", args.before], cwd=ROOT,
                                 capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", before], input=archive, check=True)
        trees = {"before": before, "after": ROOT}
        speed, images = {}, {}
        for name, tree in trees.items():
            out = os.path.join(tmp, f"speed_{name}.json")
            run_in(tree, "speed", args.quick, out)
            speed[name] = json.load(open(out))
            print(name, speed[name], flush=True)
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


def report(speed, z, cfg, before, total):
    sys.path.insert(0, HERE)
    from common import machine_info, machine_markdown
    b, a = speed["before"], speed["after"]
    w, h, spp = cfg["speed"]
    iw, ih, ispp, k = cfg["images"]
    rows = [f"| {name} | {s['first_cpu']:.1f} / {s['first_wall']:.1f} | "
            f"{s['warm_cpu']:.1f} / {s['warm_wall']:.1f} |" for name, s in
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
        "*warm* is the next frame.",
        "",
        "| tree | first render (CPU / wall s) | warm render (CPU / wall s) |",
        "|---|---|---|",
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
