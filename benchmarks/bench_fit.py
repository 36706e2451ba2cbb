"""Inverse tuning with known truth (issue 7 §3, §4): Adam against optimistix's LM,
Gauss–Newton and BFGS, parameter error and loss against wall time and iterations, and
the basin of convergence in the noise frequency with and without coarse-to-fine.

    python benchmarks/bench_fit.py            # full, writes RESULTS.md + benchmarks/fit.png
    python benchmarks/bench_fit.py --quick    # smoke run, prints only

Problems (targets rendered from the truth at high spp, fits at low spp; starts 30–50 %
off):
* ``closeup`` — α + perturbation frequency of scenes/fit_closeup.xml (a
  hypertexture_surface seen inside its silhouette, solid-noise albedo) with Mitsuba's
  ``prb``: the problem with forward mode today, where LM and Gauss–Newton run;
* ``fur_ball`` — α + density of scenes/fur_ball.xml, a medium: ``prbvolpath`` has reverse
  mode only (Adam, BFGS); with ``hypertexture_volpath`` registered, it is used instead
  and LM joins;
* ``teapot`` — α of scenes/teapot_disintegration.xml with the linear profile (the hard
  profile has zero derivative almost everywhere).

Parameter error = max over the unknowns of |θ − θ*|/θ*.  "time to 1 %" is the wall time
after which every later iterate stays under 1 % (Adam's iterates jitter; its reported
result is the mean of the last quarter).  Curves count one iteration per derivative
evaluation (Adam step, LM/GN Jacobian, BFGS gradient).  The machine is shared: compare
ratios within one run.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402

import mitsuba as mi  # noqa: E402

import mi_hypertex  # noqa: E402,F401
from mi_hypertex.fit import fit, multiscale  # noqa: E402
from mi_hypertex.fit.objective import FORWARD_INTEGRATOR, _registered  # noqa: E402

SECTION = "bench_fit"
SCENES = os.path.join(common.ROOT, "scenes")

FULL = dict(res=32, spp=4, target_spp=256, adam=100, lm=12, bfgs=20, media_res=24,
            media_adam=40, media_bfgs=12, media_bfgs_spp=16, teapot_res=(24, 16),
            teapot_adam=25, basin=(0.1, 0.3, 0.6), basin_its=8)
QUICK = dict(res=16, spp=2, target_spp=32, adam=6, lm=3, bfgs=3, media_res=12,
             media_adam=4, media_bfgs=3, media_bfgs_spp=4, teapot_res=(12, 8),
             teapot_adam=3, basin=(0.1, 0.5), basin_its=3)


def problems(cfg):
    volpath = FORWARD_INTEGRATOR if _registered(FORWARD_INTEGRATOR) else "prbvolpath"
    media_opts = ["adam", "bfgs"] + (["lm"] if volpath == FORWARD_INTEGRATOR else [])
    r, mr = cfg["res"], cfg["media_res"]
    return [
        dict(name="closeup", path="fit_closeup.xml", defaults={"resx": r, "resy": r},
             names=("field.alpha", "perturbation.frequency"), truth=(0.5, 1.5),
             start=(0.325, 2.0), integrator=None,
             optimizers=["adam", "lm", "gauss-newton", "bfgs"], lr=0.05),
        dict(name="fur_ball", path="fur_ball.xml",
             defaults={"resx": mr, "resy": mr, "integrator": volpath},
             names=("interior_medium.alpha",), truth=(0.9,), start=(0.6,),
             integrator=volpath, optimizers=media_opts, lr=0.1),
        dict(name="teapot", path="teapot_disintegration.xml",
             defaults={"resx": cfg["teapot_res"][0], "resy": cfg["teapot_res"][1],
                       "profile": "linear"},
             names=("interior_medium.alpha",), truth=(0.6,), start=(0.4,),
             integrator=volpath, optimizers=media_opts, lr=0.1),
    ]


def load(problem, values, spp):
    d = dict(problem["defaults"], spp=spp)
    keys = {"field.alpha": "alpha", "perturbation.frequency": "frequency",
            "interior_medium.alpha": "alpha", "interior_medium.density": "density"}
    for n, v in zip(problem["names"], values):
        d[keys[n]] = v
    return mi_hypertex.load_file(os.path.join(SCENES, problem["path"]),
                                 {k: str(v) for k, v in d.items()})


def target_of(problem, cfg):
    scene = load(problem, problem["truth"], cfg["target_spp"])
    integ = problem["integrator"]
    if integ is not None:
        scene_integrator = mi.load_dict({"type": integ, "max_depth": 6})
        img = scene_integrator.render(scene, seed=12345, spp=cfg["target_spp"])
    else:
        img = mi.render(scene, seed=12345)
    return np.array(img)[..., :3]


def param_error(values, truth):
    return max(abs(v - t) / abs(t) for v, t in zip(values, truth))


def curve_errors(result, truth):
    names = result.names
    return (np.array([c["iteration"] for c in result.curve]),
            np.array([c["seconds"] for c in result.curve]),
            np.array([c["loss"] for c in result.curve]),
            np.array([param_error([c["params"][n] for n in names], truth)
                      for c in result.curve]))


def time_to(err, seconds, iters, level=0.01):
    """(seconds, iteration) after which every later error is < level, or (nan, nan)."""
    above = np.nonzero(err >= level)[0]
    k = 0 if len(above) == 0 else above[-1] + 1
    if k >= len(err):
        return float("nan"), float("nan")
    return float(seconds[k]), float(iters[k])


def run_problem(problem, cfg):
    target = target_of(problem, cfg)
    rows, curves = [], {}
    for opt in problem["optimizers"]:
        medium = problem["name"] != "closeup"
        its = {"adam": cfg["adam"] if not medium else cfg["teapot_adam"]
               if problem["name"] == "teapot" else cfg["media_adam"],
               "bfgs": cfg["bfgs"] if not medium else cfg["media_bfgs"]}.get(opt, cfg["lm"])
        # a 4-spp delta-tracking loss at a fixed seed is too rough for BFGS's line search
        spp = cfg["media_bfgs_spp"] if medium and opt == "bfgs" else cfg["spp"]
        # warm-up: one iteration compiles this optimiser's kernels (primal, forward or
        # reverse mode), so that the timed run compares optimisers, not compilers
        t0 = time.perf_counter()
        fit(load(problem, problem["start"], spp), target, list(problem["names"]),
            optimizer=opt, iterations=1, spp=spp, integrator=problem["integrator"])
        warm = time.perf_counter() - t0
        scene = load(problem, problem["start"], spp)
        t0 = time.perf_counter()
        result = fit(scene, target, list(problem["names"]), optimizer=opt, iterations=its,
                     spp=spp, integrator=problem["integrator"], lr=problem["lr"])
        wall = time.perf_counter() - t0
        it, sec, loss, err = curve_errors(result, problem["truth"])
        final = param_error([result.values[n] for n in result.names], problem["truth"])
        t1, i1 = time_to(err, sec, it)
        curves[opt] = (it, sec, loss, err)
        rows.append(dict(optimizer=opt, integrator=result.integrator, warm=warm, spp=spp,
                         iterations=result.iterations, evaluations=result.evaluations,
                         seconds=wall, final_error=final, loss=result.loss,
                         t_1pct=t1, it_1pct=i1,
                         values=[result.values[n] for n in result.names]))
        print(f"  {problem['name']:8s} {opt:12s} {wall:7.1f} s  error {final:.4f}  "
              f"to 1 %: {t1:.1f} s / it {i1}", flush=True)
    return rows, curves


def basin(cfg):
    """Frequency only (α at the truth) from starts off by ±e: plain L2 LM against LM on a
    4-level multiscale loss in 2 coarse-to-fine stages."""
    problem = problems(cfg)[0]
    truth = problem["truth"][1]
    target = target_of(problem, cfg)
    out = []
    for e in cfg["basin"]:
        for sign in (+1, -1):
            start = truth * (1 + sign * e)
            if start <= 0:
                continue
            for label, kw in (("l2", {}), ("coarse-to-fine",
                                            dict(loss=multiscale(4), coarse_to_fine=2))):
                scene = load(problem, (0.5, start), cfg["spp"])
                t0 = time.perf_counter()
                res = fit(scene, target, "perturbation.frequency", optimizer="lm",
                          iterations=cfg["basin_its"], spp=cfg["spp"], **kw)
                got = list(res.values.values())[0]
                out.append(dict(offset=sign * e, loss=label, start=start, end=got,
                                error=abs(got - truth) / truth,
                                seconds=time.perf_counter() - t0))
                print(f"  basin {sign * e:+.2f} {label:15s} -> {got:.4f} "
                      f"({out[-1]['error']:.4f})", flush=True)
    return out


def plot(curves, basin_rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    for opt, (it, sec, loss, err) in curves.items():
        ax[0].semilogy(sec, np.maximum(err, 1e-5), ".-", label=opt)
        ax[1].semilogy(it, np.maximum(err, 1e-5), ".-", label=opt)
    for a, x in ((ax[0], "seconds"), (ax[1], "iterations")):
        a.axhline(0.01, color="grey", ls=":")
        a.set_xlabel(x)
        a.set_ylabel("parameter error (max relative)")
        a.set_title("closeup: α + frequency")
        a.legend()
    for label, marker in (("l2", "o"), ("coarse-to-fine", "s")):
        rows = [r for r in basin_rows if r["loss"] == label]
        ax[2].semilogy([r["offset"] for r in rows], [max(r["error"], 1e-5) for r in rows],
                       marker, label=label, alpha=0.7)
    ax[2].axhline(0.01, color="grey", ls=":")
    ax[2].set_xlabel("start error of the frequency (relative)")
    ax[2].set_ylabel("final error")
    ax[2].set_title("basin of convergence (LM)")
    ax[2].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def markdown(cfg, results, basin_rows, info, total):
    lines = ["## Inverse tuning: Adam vs optimistix (`bench_fit.py`)", "",
             common.machine_markdown(info), "",
             f"Command: `{common.command_line()}` (total {total:.0f} s; the machine was "
             "shared with other jobs, so compare ratios within this run).", "",
             "Method. Targets are rendered from known parameters at "
             f"{cfg['target_spp']} spp; the fits render at the *spp* of their row from a "
             "start 30–50 % off. Adam (Dr.Jit, re-seeded every step, cosine step size "
             "from 0.05 (surface) or 0.1 (media) in the unconstrained coordinates, "
             "result = mean of the last quarter of the iterates) "
             "against optimistix's Levenberg–Marquardt, Gauss–Newton and BFGS on the "
             "fixed-seed loss through the JAX bridge (Jacobian by forward-mode passes, "
             "BFGS by reverse mode). *error*: max relative parameter error of the "
             "result; *to 1 %*: the wall time and iteration after which every iterate "
             "stays below 1 %; *iterations* count derivative evaluations; *renders* "
             "count primal evaluations. Each optimiser first runs a 1-iteration warm-up "
             "fit (its time: *warm-up*, mostly tracing and compiling its kernels); "
             "*seconds* is the timed run after it, including the surface's "
             "re-extraction at every new value.", ""]
    for name, (rows, _) in results.items():
        lines += [f"### {name}", ""]
        truth = [p for p in problems(cfg) if p["name"] == name][0]
        lines.append(f"Unknowns {', '.join(truth['names'])}: truth "
                     f"{', '.join(f'{t:g}' for t in truth['truth'])}, start "
                     f"{', '.join(f'{t:g}' for t in truth['start'])}.")
        lines.append("")
        lines.append(common.markdown_table(
            ["optimizer", "integrator", "spp", "iterations", "renders", "seconds",
             "warm-up (s)", "error", "to 1 % (s)", "to 1 % (it)", "final loss", "fitted"],
            [[r["optimizer"], r["integrator"], r["spp"], r["iterations"], r["evaluations"],
              r["seconds"], r["warm"], r["final_error"], r["t_1pct"], r["it_1pct"], r["loss"],
              ", ".join(f"{v:.4g}" for v in r["values"])] for r in rows]))
        lines.append("")
        by = {r["optimizer"]: r for r in rows}
        if "lm" in by and "adam" in by:
            a, l = by["adam"], by["lm"]
            ta = a["t_1pct"] if a["t_1pct"] == a["t_1pct"] else a["seconds"]
            ratio = l["t_1pct"] / ta if l["t_1pct"] == l["t_1pct"] else float("nan")
            reached = "reached" if a["t_1pct"] == a["t_1pct"] else "did not reach (its run time is used)"
            lines.append(f"LM time to 1 % ÷ Adam's ({'Adam ' + reached}): "
                         f"**{ratio:.3g}** (target ≤ 0.2).")
            lines.append("")
        if name != "closeup" and "lm" not in by:
            lines.append(f"No LM/Gauss–Newton here: `prbvolpath` has no forward mode and "
                         f"`{FORWARD_INTEGRATOR}` is not registered on this branch.")
            lines.append("")
    lines += ["### Basin of convergence in the noise frequency", "",
              "closeup scene, frequency alone (α at its truth 0.5, frequency truth 1.5), "
              f"LM with {cfg['basin_its']} iterations from starts off by ±e: plain L2 vs a "
              "4-level blur-pyramid loss in 2 coarse-to-fine stages (the coarsest level "
              "alone, then all levels). Success: final error < 1 %.", ""]
    rows = []
    for e in cfg["basin"]:
        row = [f"±{e:g}"]
        for label in ("l2", "coarse-to-fine"):
            sel = [r for r in basin_rows if r["loss"] == label and abs(abs(r["offset"]) - e) < 1e-9]
            ok = sum(r["error"] < 0.01 for r in sel)
            row += [f"{ok}/{len(sel)}", ", ".join(f"{r['end']:.3g}" for r in sel)]
        rows.append(row)
    lines.append(common.markdown_table(
        ["start error", "L2: success", "L2: ends (+, −)", "coarse-to-fine: success",
         "coarse-to-fine: ends (+, −)"], rows))
    lines += ["", "![fit](fit.png)", ""]
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    cfg = QUICK if args.quick else FULL
    info = common.machine_info()
    t0 = time.perf_counter()
    results = {}
    for p in problems(cfg):
        print(p["name"], flush=True)
        results[p["name"]] = run_problem(p, cfg)
    basin_rows = basin(cfg)
    total = time.perf_counter() - t0
    text = markdown(cfg, results, basin_rows, info, total)
    if args.quick:
        print(text)
        return
    plot(results["closeup"][1], basin_rows, os.path.join(common.HERE, "fit.png"))
    common.write_section(SECTION, text)
    print(f"wrote {common.RESULTS} ({total:.0f} s)")


if __name__ == "__main__":
    main()
