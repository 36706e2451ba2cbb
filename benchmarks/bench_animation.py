"""Animation (issue 8 §6): seconds per frame of a timeline-driven animation, frame 1
(trace + compile) against frames 2…N (same kernels, new parameter values), and frames
farmed out as Ray tasks on 2 local workers against 1.

    python benchmarks/bench_animation.py            # full, writes RESULTS.md
    python benchmarks/bench_animation.py --quick    # smoke run into a temp folder

Scene: scenes/fur_ball.xml driven by scenes/fur_ball.anim.json (the noise offset moves:
the wind; alpha sways), rendered with ``mi_hypertex.anim.FrameRenderer`` exactly as
``mi-hypertex animate`` does (timeline applied through mi.traverse, one mi.render per
frame, Dr.Jit's kernel history per frame).  A private, cold kernel cache
(``DRJIT_CACHE_DIR``) makes frame 1's compilation real.

Ray: a fresh local instance per configuration (``ray.init(num_cpus=2)``), so each
worker process loads the scene and traces its kernels itself (from the disk cache the
local run filled, the same for both); 1 worker with 2 CPU (Dr.Jit: 2 threads) against 2
workers with 1 CPU each (1 thread each), the same frames and seeds.  Wall times include
the workers' scene loading; Ray's own start-up is reported apart.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import tempfile
import time

import numpy as np

os.environ["DRJIT_CACHE_DIR"] = tempfile.mkdtemp(prefix="bench_anim_kernels_")

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402

import mitsuba as mi  # noqa: E402

import mi_hypertex  # noqa: E402,F401
from mi_hypertex.anim import FrameJob, FrameRenderer, Timeline  # noqa: E402

SECTION = "bench_animation"
print = functools.partial(print, flush=True)  # noqa: A001  (progress in a log file)
SCENE = os.path.join(common.ROOT, "scenes", "fur_ball.xml")
TIMELINE = os.path.join(common.ROOT, "scenes", "fur_ball.anim.json")

FULL = dict(res=(48, 48), spp=8, frames=8, ray_frames=8)
QUICK = dict(res=(24, 24), spp=2, frames=4, ray_frames=4)


def job(cfg, seed=0):
    return FrameJob(scene=SCENE, timeline=Timeline.from_file(TIMELINE), spp=cfg["spp"],
                    res=cfg["res"], seed=seed, variant=mi.variant())


def local_run(cfg):
    t0 = time.perf_counter()
    renderer = FrameRenderer(job(cfg))
    load_s = time.perf_counter() - t0
    entries, images = [], []
    for f in range(cfg["frames"]):
        image, e = renderer.render(f)
        entries.append(e)
        images.append(image)
    return load_s, entries, images


def ray_run(cfg, workers, cpus_per_worker):
    import ray

    from mi_hypertex.anim.farm import ray_frames
    root = os.path.dirname(os.path.dirname(mi_hypertex.__file__))
    env = {"PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH"))
                                         if p),
           "DRJIT_CACHE_DIR": os.environ["DRJIT_CACHE_DIR"]}
    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             configure_logging=False, runtime_env={"env_vars": env})
    init_s = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        got = list(ray_frames(job(cfg), list(range(cfg["ray_frames"])), workers=workers,
                              cpus_per_worker=cpus_per_worker, log=lambda m: None))
        wall = time.perf_counter() - t0
    finally:
        ray.shutdown()
    return init_s, wall, got


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run")
    ap.add_argument("--out", help="folder of RESULTS.md (default: benchmarks/, or a "
                    "temporary folder with --quick)")
    args = ap.parse_args()
    cfg = QUICK if args.quick else FULL
    out_dir = args.out or (tempfile.mkdtemp(prefix="bench_anim_") if args.quick
                           else common.HERE)
    info = common.machine_info()
    print(common.machine_markdown(info))

    load_start = os.getloadavg()[0]
    load_s, entries, images = local_run(cfg)
    sec = np.array([e["seconds"] for e in entries])
    comp = [e["kernels_compiled"] for e in entries]
    later = sec[1:]
    print(f"local: load {load_s:.2f} s, frame 1 {sec[0]:.2f} s ({comp[0]} kernels, "
          f"{entries[0]['compile_seconds']:.2f} s codegen), frames 2..N "
          f"{later.mean():.3f} ± {later.std(ddof=1):.3f} s, compiled after frame 1: "
          f"{sum(comp[1:])}")

    ray_rows, ray_ok = [], True
    try:
        import ray  # noqa: F401
    except ImportError:
        ray_ok = False
    if ray_ok:
        results = {}
        for workers, cpus in ((1, 2), (2, 1)):
            init_s, wall, got = ray_run(cfg, workers, cpus)
            per = [e["seconds"] for _, _, e in got]
            # frames that neither compiled nor loaded a kernel: the workers' steady state
            steady = [e["seconds"] for _, _, e in got
                      if e["kernels_compiled"] == 0 and e["kernels_from_disk_cache"] == 0]
            err = max(float(np.max(np.abs(img - images[f]))) for f, img, _ in got
                      if f < len(images))
            results[workers] = wall
            ray_rows.append([f"Ray, {workers} worker(s) × {cpus} CPU", init_s, wall,
                             wall / len(got), float(np.mean(steady)) if steady else
                             float("nan"), sum(e["kernels_compiled"] for _, _, e in got),
                             err])
            print(f"ray {workers}x{cpus}: init {init_s:.2f} s, wall {wall:.2f} s for "
                  f"{len(got)} frames, per-frame render {np.mean(per):.3f} s, "
                  f"max |Δ| vs local {err:.2e}")
        speedup = results[1] / results[2]
    else:
        speedup = float("nan")
    # the local run once more, after Ray: how much the shared machine drifted meanwhile
    load_again, entries_again, _ = local_run(cfg)
    sec_again = np.array([e["seconds"] for e in entries_again])
    print(f"local again: frames 2..N {sec_again[1:].mean():.3f} s")
    load_end = os.getloadavg()[0]

    local_wall = load_s + float(sec[: cfg["ray_frames"]].sum())
    local_wall_again = load_again + float(sec_again[: cfg["ray_frames"]].sum())
    rows = [["frame 1 (trace + compile)", sec[0], comp[0], entries[0]["compile_seconds"]],
            ["frames 2…N, mean", float(later.mean()), sum(comp[1:]),
             sum(e["compile_seconds"] for e in entries[1:])],
            ["frames 2…N, min / max", f"{later.min():.3g} / {later.max():.3g}", "", ""],
            ["(same, run again after the Ray runs) frame 1 / frames 2…N mean",
             f"{sec_again[0]:.3g} / {sec_again[1:].mean():.3g}",
             f"{entries_again[0]['kernels_compiled']} / {sum(e['kernels_compiled'] for e in entries_again[1:])}",
             ""]]
    text = [f"## Animation: frames of a timeline, and Ray frame farms (`{SECTION}`)", "",
            common.machine_markdown(info), "",
            f"Command: `{common.command_line()}`. Scene: `scenes/fur_ball.xml` with "
            f"`scenes/fur_ball.anim.json` (noise offset moving like wind, alpha swaying), "
            f"{cfg['res'][0]}×{cfg['res'][1]} px, {cfg['spp']} spp, volpath, "
            f"{cfg['frames']} frames, rendered as `mi-hypertex animate` does "
            "(`mi_hypertex.anim.FrameRenderer`). Cold private kernel cache. The machine "
            f"was shared with other jobs while this ran (2 cores; 1-minute load average "
            f"{load_start:.1f} at the start, {load_end:.1f} at the end), so absolute "
            "times are noisy: compare within a table, and see how far the repeated "
            "local run drifted.", "",
            "### Frame 1 against frames 2…N (one process, 2 threads)", "",
            common.markdown_table(["frames", "seconds per frame", "kernels compiled",
                                   "Dr.Jit codegen s"], rows), "",
            f"Scene load (parse and plugin construction): {load_s:.2f} s, not in the frame "
            f"times. Frame 1 costs {sec[0] / later.mean():.1f}× a later frame: the "
            "extra is tracing and compiling the megakernel (the codegen column is "
            "Dr.Jit's own compile time); frames 2…N change every timeline parameter "
            "(offset, alpha) through `mi.traverse` as opaque JIT variables and compile "
            "**no kernel** (Dr.Jit's kernel history, `cache_hit` of every launch). The "
            "repeated run's frame 1 finds the kernels in the process's cache: it costs "
            "about a later frame, which is the compile cost shown the other way.", ""]
    if ray_rows:
        text += ["### Ray: 2 local workers against 1", "",
                 common.markdown_table(["configuration", "Ray start s", "wall s (all frames)",
                                        "wall s / frame", "render s / frame, warm "
                                        "frames", "kernels compiled (all workers)",
                                        "max abs diff to local"], ray_rows), "",
                 f"Local, same {cfg['ray_frames']} frames in this process: "
                 f"{local_wall:.2f} s before the Ray runs, {local_wall_again:.2f} s after "
                 "(scene load + frames; the second without compilation). Speed-up of 2 "
                 f"workers over 1 (wall time of 1 ÷ wall time of 2): {speedup:.2f}. "
                 "Honest reading for this machine: it has "
                 "2 cores, and one Dr.Jit process already uses both (its LLVM kernels run "
                 "on a thread pool), so 2 workers × 1 thread cannot beat 1 worker × 2 "
                 "threads by much: at best 2 workers overlap one worker's Python-side "
                 "tracing and scene loading with the other's rendering, against the cost "
                 "of a second process and of single-threaded kernels. Each "
                 "worker loads the scene and traces the kernels once (its first frame), "
                 "then reuses them (*warm*: frames that neither compiled nor loaded a kernel). "
                 "Ray pays off across machines (`--ray ADDRESS`), where "
                 "frames scale with the number of nodes; the images are the same as local "
                 "ones up to float rounding (last column: same seeds, different thread "
                 "counts reorder the film's atomic adds). Compare a Ray worker's warm frame with the "
                 "local frames 2…N only with care: both use 2 Dr.Jit threads in the 1-worker "
                 "case, and where they differ by more than the local run's own drift we "
                 "have no explanation beyond the shared machine.", ""]
    else:
        text += ["Ray is not installed: no farm measurements (pip install ray).", ""]
    common.write_section(SECTION, "\n".join(text), os.path.join(out_dir, "RESULTS.md"))
    print(f"wrote {os.path.join(out_dir, 'RESULTS.md')}")


if __name__ == "__main__":
    main()
