"""The CUDA check of issue 15 (run by scripts/gpu_check.sh): on a machine with a CUDA
device, every shipped scene rendered small on cuda_ad_rgb and llvm_ad_rgb and compared
(independent seeds, block z-scores), a fit and an animation frame on cuda_ad_rgb, with
timings.  Prints one line per check and a summary; exits 1 when a check fails, 3 when
there is no CUDA device (nothing is run then).

    python scripts/gpu_check.py [--res 32x24] [--spp 16] [--seeds 6] [--out DIR]

``--device-variant llvm_ad_rgb --scenes 'fur*'`` dry-runs the whole flow on the CPU
(LLVM against LLVM) to check the script itself where no GPU is lent.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, ROOT)


def _cuda_available() -> str | None:
    """None when a CUDA device is usable by Dr.Jit, else the reason."""
    try:
        import mitsuba as mi
        if "cuda_ad_rgb" not in mi.variants():
            return "this Mitsuba build has no cuda_ad_rgb variant"
        import drjit as dr
        if not dr.has_backend(dr.JitBackend.CUDA):
            return "Dr.Jit finds no CUDA device (driver or GPU missing)"
    except Exception as e:          # noqa: BLE001
        return f"CUDA cannot start: {type(e).__name__}: {e}"
    return None


def _render_scene(variant: str, path: str, res, spp: int, seeds: int, first_seed: int):
    """Mean images of ``seeds`` renders of one scene in a fresh process on ``variant``
    (a variant switch in one process would keep both JIT states alive)."""
    code = f"""
import json, sys, time, numpy as np
sys.path.insert(0, {ROOT!r})
import mitsuba as mi
import mi_hypertex
mi_hypertex.set_variant({variant!r})
import drjit as dr
scene = mi_hypertex.load_file({path!r}, {{"resx": "{res[0]}", "resy": "{res[1]}",
                                          "spp": "{spp}"}})
t0 = time.perf_counter(); img = np.array(mi.render(scene, seed={first_seed})); dr.sync_thread()
first = time.perf_counter() - t0
imgs = [img]
t0 = time.perf_counter()
for s in range(1, {seeds}):
    imgs.append(np.array(mi.render(scene, seed={first_seed} + s)))
dr.sync_thread()
rest = (time.perf_counter() - t0) / max(1, {seeds} - 1)
np.save(sys.argv[1], np.stack(imgs)[..., :3])
print(json.dumps({{"first": first, "per_render": rest}}))
"""
    out = os.path.join(ARGS.out, f"{os.path.basename(path)}.{variant}.npy")
    r = subprocess.run([sys.executable, "-c", code, out], capture_output=True, text=True,
                       timeout=600)
    if r.returncode != 0:
        raise RuntimeError(r.stderr.strip().splitlines()[-1] if r.stderr.strip() else
                           f"exit {r.returncode}")
    return np.load(out), json.loads(r.stdout.strip().splitlines()[-1])


def check_scenes(results):
    from helpers import block_z
    for path in sorted(glob.glob(os.path.join(ROOT, "scenes", ARGS.scenes + ".xml"))):
        name = os.path.basename(path)
        try:
            cuda, tc = _render_scene(ARGS.device_variant, path, ARGS.res, ARGS.spp, ARGS.seeds, 0)
            llvm, tl = _render_scene("llvm_ad_rgb", path, ARGS.res, ARGS.spp, ARGS.seeds,
                                     1 << 20)            # independent seeds
        except Exception as e:      # noqa: BLE001
            results.append((f"scene {name}", False, f"{type(e).__name__}: {e}"))
            continue
        finite = bool(np.all(np.isfinite(cuda)))
        z = block_z(cuda, None, block=4, b=llvm)
        z = z[~np.isnan(z)]
        max_z = float(np.max(np.abs(z))) if z.size else float("nan")
        ratio = float(cuda.mean() / max(llvm.mean(), 1e-12))   # device / llvm
        ok = finite and z.size > 0 and max_z < 8 and abs(ratio - 1) < 0.05
        results.append((f"scene {name}", ok,
                        f"finite={finite} max|z|={max_z:.2f} mean device/llvm={ratio:.4f} "
                        f"render {ARGS.device_variant} {tc['per_render'] * 1e3:.0f} ms (first "
                        f"{tc['first']:.1f} s) llvm {tl['per_render'] * 1e3:.0f} ms"))


def check_tests(results):
    """The statistical oracles of the suite, on cuda_ad_rgb (MI_HYPERTEX_VARIANT)."""
    tests = ["tests/test_volpath.py", "tests/test_medium.py", "tests/test_grid_tracking.py",
             "tests/test_emission.py", "tests/test_validation.py", "tests/test_bounded.py"]
    env = dict(os.environ, MI_HYPERTEX_VARIANT=ARGS.device_variant, PYTHONPATH=ROOT)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                        *tests], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=900)
    tail = (r.stdout.strip().splitlines() or ["(no output)"])[-1]
    results.append((f"statistical oracles on {ARGS.device_variant}", r.returncode == 0,
                    f"{tail} ({time.perf_counter() - t0:.0f} s)"))


def check_fit_and_frame(results):
    env = dict(os.environ, MI_HYPERTEX_VARIANT=ARGS.device_variant, PYTHONPATH=ROOT)
    exe = [sys.executable, "-m", "mi_hypertex.cli"]
    scene = os.path.join(ROOT, "scenes", "fit_closeup.xml")
    target = os.path.join(ARGS.out, "target.exr")
    steps = [
        (f"render a fit target on {ARGS.device_variant}",
         exe + ["render", scene, "-o", target, "--res", "32x32", "--spp", "64", "-q"]),
        (f"fit alpha on {ARGS.device_variant} (Adam, 30 steps)",
         exe + ["fit", scene, "--target", target, "--params", "alpha", "--iterations",
                "30", "-D", "alpha=0.3", "-D", "resx=32", "-D", "resy=32", "-q",
                "--report", os.path.join(ARGS.out, "fit.json")]),
        (f"an animation frame on {ARGS.device_variant}",
         exe + ["animate", os.path.join(ROOT, "scenes", "fur_ball.xml"), "--frames", "0:2",
                "--res", "32x32", "--spp", "4", "-o", os.path.join(ARGS.out, "anim"), "-q",
                "--no-video"]),
    ]
    for what, argv in steps:
        t0 = time.perf_counter()
        r = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True,
                           timeout=600)
        msg = (r.stdout + r.stderr).strip().splitlines()
        results.append((what, r.returncode == 0,
                        f"{time.perf_counter() - t0:.1f} s: {msg[-1] if msg else ''}"))
    try:                # the target was rendered at the scene's alpha 0.5, the fit began at 0.3
        with open(os.path.join(ARGS.out, "fit.json"), encoding="utf-8") as f:
            fitted = [v for k, v in json.load(f)["values"].items() if k.endswith("alpha")][0]
        results.append(("fit moved alpha from 0.3 towards the target's 0.5",
                        abs(fitted - 0.5) < 0.5 * abs(0.3 - 0.5), f"fitted alpha {fitted:.4f}"))
    except Exception as e:          # noqa: BLE001
        results.append(("fit report", False, f"{type(e).__name__}: {e}"))


def main(argv=None) -> int:
    global ARGS
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--res", default="32x24")
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--seeds", type=int, default=6)
    p.add_argument("--out", default=os.path.join(ROOT, "out", "gpu_check"))
    p.add_argument("--skip-tests", action="store_true")
    p.add_argument("--scenes", default="*", help="glob of scenes/NAME.xml (default all)")
    p.add_argument("--device-variant", default="cuda_ad_rgb",
                   help="the variant under test (llvm_ad_rgb: a CPU dry run)")
    ARGS = p.parse_args(argv)
    ARGS.res = tuple(int(x) for x in ARGS.res.lower().split("x"))
    os.makedirs(ARGS.out, exist_ok=True)
    reason = _cuda_available() if ARGS.device_variant.startswith("cuda") else None
    if reason is not None:
        print(f"gpu_check: no CUDA: {reason}. Nothing was run.", file=sys.stderr)
        return 3
    t0 = time.perf_counter()
    results = []
    if not ARGS.skip_tests:
        check_tests(results)
    check_scenes(results)
    check_fit_and_frame(results)
    for what, ok, detail in results:
        print(f"{'PASS' if ok else 'FAIL'}  {what}: {detail}")
    failed = [w for w, ok, _ in results if not ok]
    print(f"gpu_check: {len(results) - len(failed)} of {len(results)} checks passed in "
          f"{time.perf_counter() - t0:.0f} s" + (f"; failed: {', '.join(failed)}"
                                                 if failed else ""))
    return 1 if failed else 0


ARGS = None

if __name__ == "__main__":
    sys.exit(main())
