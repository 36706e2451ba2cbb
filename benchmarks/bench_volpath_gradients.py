"""Derivatives of hypertexture_volpath (forward and reverse mode) and of Mitsuba's
prbvolpath against central finite differences of Mitsuba's volpath, on one scene:
a noisy scattering hypertexture lit by a point light and an environment, over a floor.

    python benchmarks/bench_volpath_gradients.py            # writes its RESULTS.md section
    python benchmarks/bench_volpath_gradients.py --quick    # smoke run, prints only

The quantity is d mean(image)/dθ for θ = density (which is also the majorant) and α.
Each estimate is the mean over independent seeds, ± its standard error; z is the
difference to the finite differences in units of the combined standard error.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import drjit as dr
import mitsuba as mi
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402

import mi_hypertex  # noqa: E402,F401  (registers the plugins)

SECTION = "bench_volpath_gradients"
PARAMS = {"density": (6.0, 0.3), "alpha": (0.5, 0.05)}      # value, FD half-step


def scene(integrator: str, res: int):
    T = mi.ScalarTransform4f
    medium = {"type": "hypertexture", "boundary": {"type": "sphere"},
              "skeleton": "point 0 0 0", "profile": "linear", "density": 6.0,
              "alpha": 0.5, "albedo": {"type": "rgb", "value": [0.9, 0.7, 0.5]},
              "perturbation": {"type": "noise", "frequency": 3.0}}
    return mi.load_dict({
        "type": "scene", "integrator": {"type": integrator, "max_depth": 6},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, 1, 5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent"}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.3}},
        "light": {"type": "point", "position": [2, 3, 2],
                  "intensity": {"type": "rgb", "value": [15, 12, 10]}},
        "ball": {"type": "sphere", "radius": 1.6, "bsdf": {"type": "null"},
                 "interior": medium},
        "floor": {"type": "rectangle",
                  "to_world": T().translate([0, -1.7, 0]).rotate([1, 0, 0], -90).scale(5),
                  "bsdf": {"type": "diffuse",
                           "reflectance": {"type": "rgb", "value": [0.5, 0.4, 0.3]}}},
    })


def mean_image(sc, spp, seed):
    return float(np.mean(np.array(mi.render(sc, spp=spp, seed=seed))))


def finite_differences(sc, key, value, h, spp, seeds):
    params = mi.traverse(sc)
    out = {}
    for sign in (1, -1):
        params[key] = value + sign * h
        params.update()
        out[sign] = np.array([mean_image(sc, spp, s) for s in seeds])
    params[key] = value
    params.update()
    return (out[1] - out[-1]) / (2 * h)


def backward(sc, key, spp, seeds):
    params = mi.traverse(sc)
    size = sc.sensors()[0].film().crop_size()
    grad_in = dr.full(mi.TensorXf, 1.0 / (size[0] * size[1] * 3), (size[1], size[0], 3))
    out = []
    for s in seeds:
        dr.enable_grad(params[key])
        params.update()
        sc.integrator().render_backward(sc, params, grad_in, seed=s, spp=spp)
        out.append(float(np.array(dr.grad(params[key])).ravel()[0]))
        dr.disable_grad(params[key])
        params.update()
    return np.array(out)


def forward(sc, key, spp, seeds):
    params = mi.traverse(sc)
    value = type(params[key])(params[key])
    out = []
    for s in seeds:
        theta = mi.Float(0.0)
        dr.enable_grad(theta)
        params[key] = value + theta
        params.update()
        dr.forward(theta, dr.ADFlag.ClearEdges)
        out.append(float(np.mean(np.array(sc.integrator().render_forward(sc, params,
                                                                         seed=s, spp=spp)))))
        params[key] = dr.detach(value)
        params.update()
    return np.array(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny run, no RESULTS.md")
    args = ap.parse_args(argv)
    res, n, spp_fd, spp_ad = (8, 3, 128, 32) if args.quick else (16, 8, 1024, 256)
    seeds = list(range(n))
    info = common.machine_info()
    t_start = time.time()
    rows = []
    for name, (value, h) in PARAMS.items():
        key = f"ball.interior_medium.{name}"
        t0 = time.time()
        fd = finite_differences(scene("volpath", res), key, value, h, spp_fd, seeds)
        estimates = [("volpath, central FD", fd, time.time() - t0, spp_fd)]
        for label, integrator, fn in (
                ("hypertexture_volpath, forward", "hypertexture_volpath", forward),
                ("hypertexture_volpath, reverse", "hypertexture_volpath", backward),
                ("prbvolpath, reverse", "prbvolpath", backward)):
            sc = scene(integrator, res)
            fn(sc, key, 4, [999])                                  # compile
            t0 = time.time()
            g = fn(sc, key, spp_ad, [100 + s for s in seeds])
            estimates.append((label, g, time.time() - t0, spp_ad))
        se_fd = np.std(fd, ddof=1) / np.sqrt(n)
        for label, g, secs, spp in estimates:
            se = np.std(g, ddof=1) / np.sqrt(n)
            z = (np.mean(g) - np.mean(fd)) / np.sqrt(se ** 2 + se_fd ** 2) \
                if label != estimates[0][0] else float("nan")
            rows.append([name, label, f"{n}×{spp}", float(np.mean(g)), float(se), float(z),
                         float(secs)])
            print(rows[-1], flush=True)
    table = common.markdown_table(
        ["θ", "estimator", "seeds × spp", "d mean(L)/dθ", "± s.e.", "z vs FD", "seconds"],
        rows)
    text = (f"## Derivatives of `hypertexture_volpath` (`{SECTION}.py`)\n\n"
            f"d mean(image)/dθ of a {res}×{res} render (noisy scattering hypertexture, point "
            "light, environment, floor), against central finite differences of Mitsuba's "
            "`volpath` (common random numbers per seed).\n\n" + table + "\n\n"
            "The density is also the majorant. `hypertexture_volpath` keeps the "
            "majorant's derivative in its free-flight weights (f/p with the pdf p "
            "detached, `mi_hypertex/tracking.py`) and in its ratio tracking. `prbvolpath`'s "
            "ratio tracking differentiates σn/σ̄ with σ̄ attached on both sides, which drops "
            "the derivative of the tentative-collision density; that is one reason its "
            "density derivative is off here (we did not isolate every cause). α leaves "
            "the majorant alone: both integrators then use the same estimator and the "
            "same random numbers. The machine was shared with other jobs: seconds are "
            "indicative only.\n\n"
            f"{common.machine_markdown(info)} Command: `{common.command_line()}`, "
            f"{time.time() - t_start:.0f} s in all.")
    if args.quick:
        print(text)
    else:
        common.write_section(SECTION, text)
        print(f"wrote {common.RESULTS}")


if __name__ == "__main__":
    main()
