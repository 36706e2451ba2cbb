"""Where a Jacobian column's time goes (issue 12 item 3): the fuzzy ball at 48², 16 spp,
hypertexture_volpath's path replay (mi_hypertex.fit.objective), per column and per part.

    python benchmarks/bench_fit_cost.py                    # the phase table (prints)
    python benchmarks/bench_fit_cost.py --noise 8          # + a 4-unknown Jacobian's
                                                           #   CPU s and per-column noise R
                                                           #   over 8 seeds

Phases of one column (process clock, CPU s of this process, all threads): *set* (θ with
a gradient written into the scene, its tangent pushed through the scene), *trace* (the
Python tracing of the integrator's forward replay: ``integrator.sample`` returns an
unevaluated graph), *develop* (the film's gather: the kernels run here; from Dr.Jit's
kernel history the LLVM compile (codegen, cache misses only) and the kernels' execution
time).  Parts, by switching terms off: *replay* (the replayed tracking with no tangent),
*+ field AD* (the tangent of α, …), *+ derivative_nee* (the derivative NEE shadow rays).
The machine is shared: compare within one run.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

import mi_hypertex  # noqa: E402,F401
from mi_hypertex.fit import Objective, l2, resolve  # noqa: E402
from mi_hypertex.fit import objective as O  # noqa: E402
from mi_hypertex.fit.gauss_newton import tea  # noqa: E402

SCENE = os.path.join(common.ROOT, "scenes", "fuzzy_ball.xml")
NAMES = ("alpha", "density", "albedo", "radiance")


def objective(res=48, spp=16, names=NAMES, nee=True):
    s = mi_hypertex.load_file(SCENE, {"resx": str(res), "resy": str(res), "spp": str(spp)})
    integ = s.integrator()
    integ.null_margin = 0.2            # what fit() sets while it fits
    integ.derivative_nee = bool(nee)
    return Objective(s, resolve(mi.traverse(s), list(names)),
                     [(s.sensors()[0], np.zeros((res, res, 3)))], integ, spp, l2())


def _replay(obj, sampler, spp, ray, weight, pos, state, column, cache=None):
    """One forward replay of ``column`` (None: no tangent): (set, trace, develop) CPU s."""
    integ, scene, sensor = obj.integrator, obj.scene, obj.targets[0][0]
    c0 = time.process_time()
    variables = obj.set(obj.start, grad=True)
    if column is not None:
        dr.set_grad(variables[column], 1.0)
    dr.enqueue(dr.ADMode.Forward, *variables)
    dr.traverse(dr.ADMode.Forward, dr.ADFlag.ClearEdges)
    c1 = time.process_time()
    with dr.suspend_grad():
        δL, valid_2, δaovs, _ = integ.sample(
            mode=dr.ADMode.Forward, scene=scene, sampler=sampler.clone(), ray=ray,
            depth=mi.UInt32(0), δL=None, δaovs=None, state_in=state, active=mi.Bool(True))
        if cache is not None:
            cache.seal()
        c2 = time.process_time()
        film = sensor.film()
        film.prepare(integ.aov_names())
        O._develop(film, pos, δL * weight, valid_2, [a * weight for a in δaovs], ray, spp)
        dr.sync_thread()
    c3 = time.process_time()
    obj._release(variables)
    return c1 - c0, c2 - c1, c3 - c2


def phases(obj, seed, column=None, shared=False):
    """CPU s of one replayed column's phases (``column`` None: the replay with no
    tangent) after the primal pass, and the kernel history's split of the develop;
    ``shared``: with the derivative-NEE estimates read from the DirectCache that an
    untimed replay of column 0 filled (as the Jacobian's later columns do)."""
    integ, sensor = obj.integrator, obj.targets[0][0]
    obj.set(obj.start)
    with dr.suspend_grad():
        sampler, spp, ray, weight, pos, L, valid, aovs, state = \
            O._primal_pass(obj, sensor, seed)
        dr.eval(L, valid, aovs, state, sampler, ray, pos, weight)
        dr.sync_thread()
    cache = integ.keep_direct_light(dr.width(ray)) if shared else None
    try:
        if shared:
            _replay(obj, sampler, spp, ray, weight, pos, state, 0, cache)
        with common.KernelLog() as log:
            t_set, t_trace, t_dev = _replay(obj, sampler, spp, ray, weight, pos, state,
                                            column, cache)
    finally:
        integ.drop_direct_light()
    return dict(set=t_set, trace=t_trace, develop=t_dev, **_kernel_columns(log),
                total=t_set + t_trace + t_dev)


def _kernel_columns(log):
    """The table's kernel columns from a :class:`common.KernelLog`."""
    return dict(codegen=log.codegen_s, run=log.execution_s, kernels=len(log.kernels),
                misses=log.compiled)


def primal_phases(obj, seed):
    sensor = obj.targets[0][0]
    obj.set(obj.start)
    with common.KernelLog() as log:
        c0 = time.process_time()
        with dr.suspend_grad():
            sampler, spp, ray, weight, pos, L, valid, aovs, state = \
                O._primal_pass(obj, sensor, seed)
            c1 = time.process_time()
            dr.eval(L, valid, aovs, state, sampler, ray, pos, weight)
            O._develop(sensor.film(), pos, L * weight, valid, aovs, ray, spp)
            dr.sync_thread()
        c2 = time.process_time()
    return dict(set=0.0, trace=c1 - c0, develop=c2 - c1, **_kernel_columns(log),
                total=c2 - c0)


def table(reps=3, res=48, spp=16):
    rows = []
    for nee in (False, True):
        obj = objective(res, spp, nee=nee)
        cases = [("primal pass", None, "primal")] if not nee else []
        cases += [("replay, no tangent" + (" (+dnee traced)" if nee else ""), None, None)]
        cases += [(f"column {n}" + (" + derivative_nee" if nee else ""), j, j)
                  for j, n in enumerate(NAMES)]
        if nee:
            cases += [(f"column {n} + derivative_nee, shared", j, "shared")
                      for j, n in enumerate(NAMES) if j]
        for label, col, kind in cases:
            fn = (lambda s: primal_phases(obj, s)) if kind == "primal" else \
                (lambda s, c=col, k=kind: phases(obj, s, c, k == "shared"))
            fn(1)                                     # compile / warm
            got = [fn(tea(5, k)) for k in range(reps)]
            row = {k: float(np.median([g[k] for g in got])) for k in got[0]}
            rows.append((label, row))
            print(f"  {label:40s} " + "  ".join(f"{k} {v:.3f}" for k, v in row.items()),
                  flush=True)
    return rows


def noise(seeds=8, res=48, spp=16, nee=True):
    """A 4-unknown Jacobian's CPU s and its per-column noise R = ΣVar(J)/ΣJ̄² over seeds."""
    obj = objective(res, spp, nee=nee)
    obj.residual_jacobian(obj.start, 1)
    c0 = time.process_time()
    Js = np.array([obj.residual_jacobian(obj.start, tea(11, k))[1] for k in range(seeds)])
    cpu = (time.process_time() - c0) / seeds
    mean, var = Js.mean(0), Js.var(0, ddof=1)
    R = {n: float(var[:, j].sum() / max((mean[:, j] ** 2).sum() - var[:, j].sum() / seeds,
                                        1e-30)) for j, n in enumerate(NAMES)}
    print(f"  4-unknown Jacobian at {spp} spp: {cpu:.2f} CPU s; R "
          + ", ".join(f"{n} {v:.3g}" for n, v in R.items())
          + "; ΣVar " + ", ".join(f"{n} {var[:, j].sum():.3g}" for j, n in enumerate(NAMES))
          + "; ΣJ̄² " + ", ".join(f"{n} {(mean[:, j] ** 2).sum():.3g}"
                                  for j, n in enumerate(NAMES)), flush=True)
    return cpu, R, mean, var


def markdown(rows):
    keys = ("set", "trace", "develop", "codegen", "run", "total")
    return common.markdown_table(
        ["pass", *keys, "kernels (misses)"],
        [[label, *(r[k] for k in keys), f"{r['kernels']:.0f} ({r['misses']:.0f})"]
         for label, r in rows])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--res", type=int, default=48)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--noise", type=int, default=0, help="seeds of the noise part (0: off)")
    ap.add_argument("--no-table", action="store_true")
    ap.add_argument("--nee", default="on", choices=("on", "off", "both"),
                    help="the noise part with derivative_nee on, off or both")
    args = ap.parse_args()
    if not args.no_table:
        print(markdown(table(args.reps, args.res, args.spp)))
    for nee in {"on": [True], "off": [False], "both": [False, True]}[args.nee]:
        if args.noise:
            print(f"  derivative_nee {nee}:")
            noise(args.noise, args.res, args.spp, nee)


if __name__ == "__main__":
    main()
