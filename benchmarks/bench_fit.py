"""Inverse tuning with known truth (issue 12): parameter recovery against wall time for
Levenberg–Marquardt / Gauss–Newton on unbiased normal equations and Dr.Jit's Adam, on the
fuzzy noisy ball (scenes/fuzzy_ball.xml), the fur ball and the fireball; where a
Jacobian column's time goes; the majorant grid's cost in a fit; whether the reported
standard errors cover the true error.

    python benchmarks/bench_fit.py            # writes its RESULTS.md section + fit.png
    python benchmarks/bench_fit.py --quick    # smoke run (tiny), prints only
    python benchmarks/bench_fit.py --headline # only the goal row (fuzzy ball 48², 4
                                              # unknowns, LM, 60 s budget), prints only
    python benchmarks/bench_fit.py --headline --adam   # the same row for Adam too
    python benchmarks/bench_fit.py --floor fur,fire    # the fur/fire rows' precision
                                              # floors at the truth, printed

Targets are rendered from the truth at ``target_spp``; every fit starts from the stated
offsets.  *worst error* = max over the unknowns of |θ − θ*|/θ*; *to 2 %*: the wall time
after which every later iterate stays under 2 %; *image RMSE*: sqrt(r_aᵀr_b) of two
independent 64-spp renders at the result against the target (unbiased for the expected
image's RMSE; the target's own noise included).  Each fit gets a time budget; LM stops
earlier when its step is within its own noise at the largest spp.  The machine is shared
(six sessions on 2 cores): absolute times are inflated and noisy, compare ratios within
one run.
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
from mi_hypertex.fit import Objective, fit, l2, render_reference, resolve  # noqa: E402
from mi_hypertex.fit.gauss_newton import tea  # noqa: E402

SECTION = "bench_fit"
#: the clock the fits' time budgets run on (``--clock``): 'process' CPU seconds by
#: default — the machine is shared, and a wall budget then gives a fit a few CPU seconds
CLOCK = ["process"]
#: process CPU seconds per quiet wall second, measured last round (111.6 s CPU in 63.4 s)
CPU_PER_WALL = 1.75
SCENES = os.path.join(common.ROOT, "scenes")

#: LM/GN's options on the fuzzy ball (every part of the full run): none — fit()'s
#: defaults, which choose max_spp and the Jacobians' spp cap from one pair's measured
#: noise at the start (mi_hypertex.fit.fit.plan_spp).  Until 2026-12-25 the fuzzy ball
#: ran fit(jacobian_spp=16, max_spp=256), better than the defaults of then (max_spp
#: 64, Jacobians at the residual's spp); the plan chooses max_spp 256 and a cap of 4 or
#: 8 there from the measured noise
FUZZY_LM = {}


def lm_options() -> str:
    """FUZZY_LM as the fit() arguments the tables name."""
    return ", ".join(f"{k}={v}" for k, v in FUZZY_LM.items())


# budgets (seconds on --clock) per number of unknowns: (LM, Adam); None: not run.  Adam
# gets 90 s on one unknown: ≥ 3× LM's time to 2 % there (27 s CPU), so "3× sooner" can be seen
FULL = dict(res=48, fur_res=32, fire_res=32, target_spp=512,
            budget={1: (60, 90), 2: (90, 90), 4: (105, 150), 6: (180, None)},
            fur_budget={1: 60, 2: 150, 4: 180}, fire_budget={1: 90, 2: 120, 3: 150},
            coverage_seeds=6,
            coverage_budget={2: 60, 4: 105}, views_budget={1: 300, 3: 480}, cost_spp=16,
            rmse_spp=64, basin_res=16, basin_iterations=12, grid_res=32,
            fuzzy_lm=FUZZY_LM,
            # the adam part's Adam budgets: at least 3× LM's whole budget on 4 unknowns,
            # so that "never within 2 %" still measures the ratio as > 3
            adam_budget={1: 90, 2: 90, 4: 320},
            # … and its most steps (400 ended the 4-unknown row at 185 of its 320 s)
            adam_iterations={4: 1000})
QUICK = dict(res=12, fur_res=12, fire_res=12, target_spp=32,
             budget={1: (8, 8), 2: (8, 8), 4: (10, 10), 6: (10, None)},
             fur_budget=8, fire_budget=8, coverage_seeds=2,
             coverage_budget={2: 6, 4: 6}, views_budget={1: 10, 3: 10}, cost_spp=2,
             rmse_spp=4, basin_res=8, basin_iterations=2, grid_res=12)

# scene file, -D names of the unknowns, fit names, truth, start
FUZZY = dict(path="fuzzy_ball.xml", defaults={})
UNKNOWNS = {
    1: [("alpha", "alpha", 0.6, 0.45)],
    2: [("alpha", "alpha", 0.6, 0.45), ("albedo", "albedo", 0.7, 0.55)],
    4: [("alpha", "alpha", 0.6, 0.5), ("density", "density", 8.0, 6.8),
        ("albedo", "albedo", 0.7, 0.6), ("sky", "radiance", 0.3, 0.26)],
    6: [("alpha", "alpha", 0.6, 0.5), ("density", "density", 8.0, 6.8),
        ("albedo", "albedo", 0.7, 0.6), ("sky", "radiance", 0.3, 0.26),
        ("amplitude", "amplitude", 1.0, 0.85), ("frequency", "frequency", 2.0, 1.85)],
}
# the fur ball's and fireball's rows by number of unknowns (a -D name None: the start
# is written through mi.traverse, the truth is the scene file's value).  The fur ball's
# fourth unknown is the sky (the constant emitter's green radiance): with the noise
# amplitude there, α and amplitude are determined only as a combination (the fit names
# them), which measures the identifiability check, not the recovery.
_FUR_ALL = [("alpha", "alpha", 0.9, 0.7), ("density", "density", 30.0, 24.0),
            (None, "albedo_boundary[1]", 0.8, 0.7), (None, "radiance[1]", 0.28, 0.24)]
# target_scale: the target at this many times cfg's target_spp (the fur ball's density
# at 512 spp: a relative SE of 0.64 % on 2 unknowns and 1.0 % on 4 (amplitude 1.8 %) from
# the target's noise alone, at 4096 0.23 / 0.36 / 0.63 %: `bench_fit.py --floor fur`);
# truths_are_defaults: every row's truths are the scene's values (-D defaults below),
# so one target per film serves all rows
FUR = dict(path="fur_ball.xml", defaults={"integrator": "hypertexture_volpath"},
           unknowns=_FUR_ALL[:2], rows={1: _FUR_ALL[:1], 2: _FUR_ALL[:2], 4: _FUR_ALL},
           target_scale=8, truths_are_defaults=True)
_FIRE_ALL = [("t_core", "temperature_skeleton", 3400.0, 3000.0),
             ("t_rim", "temperature_boundary", 1000.0, 1150.0),
             ("brightness", "emission_scale", 0.9, 0.7)]
FIRE = dict(path="fireball.xml", defaults={u[0]: u[2] for u in _FIRE_ALL},
            unknowns=_FIRE_ALL, rows={1: _FIRE_ALL[:1], 2: _FIRE_ALL[:2], 3: _FIRE_ALL},
            target_scale=2, truths_are_defaults=True)


#: camera origins of the several-view fuzzy ball (front: the scene's own; side; above)
VIEWS = ("0, 0.5, 5.5", "5.5, 0.5, 0.5", "0.4, 5.2, 1.8")


def views_file(n_views):
    """scenes/fuzzy_ball.xml with its sensor repeated for the first ``n_views`` of
    :data:`VIEWS` (one target per sensor), written to the temporary directory."""
    import re
    text = open(os.path.join(SCENES, FUZZY["path"])).read()
    block = re.search(r"<sensor .*?</sensor>", text, re.S).group(0)
    sensors = "\n    ".join(block.replace('origin="0, 0.5, 5.5"', f'origin="{o}"')
                           for o in VIEWS[:n_views])
    import tempfile
    path = os.path.join(tempfile.gettempdir(), f"mi_hypertex_fuzzy_ball_{n_views}views.xml")
    with open(path, "w") as f:
        f.write(text.replace(block, sensors))
    return path


def load(spec, res, values, spp=4):
    d = dict(spec["defaults"], resx=res, resy=res, spp=spp)
    d.update({k: v for k, v in values.items()})
    path = spec.get("file") or os.path.join(SCENES, spec["path"])
    return mi_hypertex.load_file(path, {k: str(v) for k, v in d.items()})


def load_at(spec, res, unknowns, which):
    """The scene with the unknowns at their truth (``which`` 2) or start (3): through
    ``-D`` where the unknown has a ``-D`` name, else written through ``mi.traverse``
    (its truth must then be the scene file's own value)."""
    scene = load(spec, res, {u[0]: u[which] for u in unknowns if u[0]})
    direct = [u for u in unknowns if not u[0]]
    if direct:
        from mi_hypertex.fit.strategies import _write
        _write([scene], [u[1] for u in direct], [u[which] for u in direct])
    return scene


_TARGETS = {}


TARGET_SEED = 12345


def target_of(spec, res, unknowns, cfg, seed=TARGET_SEED):
    """The target (cached: the unknowns' truths are the scene's defaults, so one image
    per scene, film and ``seed``; sensor k renders at seed + k), by
    ``fit.render_reference``: the same bits in every process (``integrator.render``'s
    film adds with float atomics, so a figure's target, and its fit, moved from run to
    run within their noise)."""
    key = (spec.get("file", spec["path"]), res, tuple((u[0], u[2]) for u in unknowns))
    if spec.get("truths_are_defaults"):      # the fur/fire rows: one target per film
        key = key[:2]
    key += (seed,)
    if key not in _TARGETS:
        scene = load_at(spec, res, unknowns, 2)
        _TARGETS[key] = [img[..., :3] for img in
                         render_reference(scene, target_spp(spec, cfg), seed)]
    return _TARGETS[key]


def target_spp(spec, cfg):
    """The target's spp: the run's, times the scene's ``target_scale`` (a 512-spp
    target alone leaves the fur ball's density a relative SE of 0.64–1.0 % at the
    truth, amplitude 1.8 %: ``--floor fur``)."""
    return int(cfg["target_spp"] * spec.get("target_scale", 1))


def worst(values, truths):
    return max(abs(v - t) / abs(t) for v, t in zip(values, truths))


def time_to(curve, names, truths, level=0.02):
    pts = [c for c in curve if c.get("kind", "iterate") != "trial"]
    errs = [worst([c["params"][n] for n in names], truths) for c in pts]
    k = len(errs)
    while k > 0 and errs[k - 1] < level:
        k -= 1
    at = pts[k] if k < len(errs) else None
    return (at["seconds"] if at else float("nan")), \
        [(c["seconds"], e) for c, e in zip(pts, errs)], \
        (at.get("cpu_seconds", float("nan")) if at else float("nan"))


def image_rmse(scene, target, names, cfg, renders=4):
    """(RMSE, SE of RMSE², RMSE²): the image RMSE of the expected render at the scene's
    current values against the target, from ``renders`` independent renders at
    ``rmse_spp``: the mean over pairs i < j of r_iᵀr_j is unbiased for
    |E[I] − target|² (each pair's factors are independent); its standard error comes
    from the pixel blocks' spread.  One pair alone, as before, has a standard error of
    the order of the target's own noise where the render noise is heavy-tailed (the
    fireball: per-pixel kurtosis ≈ 35; its LM row read an RMSE of 0 because one pair's
    r_aᵀr_b was −8e-7 against a mean of 3e-5 and was clamped): the table shows
    "< bound" (the estimate + 2 SE) where the estimate is within 2 SE of zero."""
    obj = Objective(scene, resolve(mi.traverse(scene), names),
                    list(zip(scene.sensors(), target)), scene.integrator(),
                    cfg["rmse_spp"], l2())
    rs = np.array([obj.residual(obj.start, tea(5, k + 1)) for k in range(renders)])
    k = len(rs)
    # per entry: Σ_{i<j} r_i r_j / (k(k−1)/2) = ((Σ r)² − Σ r²) / (k(k−1))
    per = (rs.sum(axis=0) ** 2 - (rs ** 2).sum(axis=0)) / (k * (k - 1))
    sq = float(per.sum())
    blocks = per[: len(per) // 3 * 3].reshape(-1, 3).sum(axis=1)
    se = float(np.sqrt(len(blocks) * blocks.var(ddof=1)))
    return float(np.sqrt(max(sq, 0.0))), se, sq


def rmse_cell(r):
    """The image-RMSE cell: the estimate, or '< bound' where it is within 2 SE of 0."""
    sq, se = r.get("rmse_sq"), r.get("rmse_sq_se")
    if sq is None or se is None or not se == se:
        return _f(r["rmse"])
    if sq < 2.0 * se:
        return f"< {np.sqrt(max(sq, 0.0) + 2.0 * se):.3g}"
    return f"{np.sqrt(sq):.3g} ± {0.5 * se / np.sqrt(sq):.2g}"



def run(spec, res, unknowns, optimizer, budget, cfg, seed=1, label="",
        target_seed=TARGET_SEED, **kw):
    """One fit from the start values to the target of ``target_seed`` (its render
    noise: a coverage over seeds redraws it too, since a fit's error bars include it)."""
    if spec is FUZZY and optimizer != "adam":
        for k, v in cfg.get("fuzzy_lm", {}).items():
            kw.setdefault(k, v)
    target = target_of(spec, res, unknowns, cfg, target_seed)
    scene = load_at(spec, res, unknowns, 3)
    names = [u[1] for u in unknowns]
    truths = [u[2] for u in unknowns]
    t0, c0 = time.perf_counter(), time.process_time()
    kw.setdefault("error_bars", optimizer != "adam")
    kw.setdefault("budget_clock", CLOCK[0])
    its = kw.pop("iterations", 30 if optimizer != "adam" else 400)
    r = fit(scene, target, names, optimizer=optimizer, spp=4, time_budget=budget,
            seed=seed, iterations=its, **kw)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    values = list(r.values.values())
    t2, curve, t2_cpu = time_to(r.curve, r.names, truths)
    rmse, rmse_sq_se, rmse_sq = image_rmse(scene, target, names, cfg)
    se = [r.errors.get(n, float("nan")) for n in r.names]
    # LM/GN: the result is the mean of the end points at max spp where there were
    # several (run_gauss_newton's average_ends); the last one alone, for comparison
    av = next((e["averaged"] for e in r.log[::-1] if "averaged" in e), None)
    alone = worst(av["alone"], truths) if av else None
    row = dict(scene=label, unknowns=len(unknowns), optimizer=optimizer, seconds=wall,
               cpu=cpu, t2_cpu=t2_cpu,
               worst=worst(values, truths), t2=t2, rmse=rmse, rmse_sq=rmse_sq,
               rmse_sq_se=rmse_sq_se, values=values, se=se,
               truths=truths, iterations=r.iterations, final_spp=r.final_spp,
               message=r.message, curve=curve, views=len(target),
               start=[u[3] for u in unknowns], names=[u[0] or u[1] for u in unknowns],
               seed=seed,
               weak=[w["message"] for w in r.identifiability],
               weak_at=[w.get("stage", "") for w in r.identifiability],
               error_cost=r.error_cost, notes_cpu=None,
               end_points=av["end_points"] if av else 1, worst_alone=alone,
               polish=_polish_of(r))
    print(f"  {label:10s} n={len(unknowns)} {optimizer:12s} {wall:6.1f} s wall "
          f"({cpu:.1f} s process CPU) worst {row['worst']:.4f} to 2 %: {t2:.1f} s wall "
          f"({t2_cpu:.1f} s CPU) "
          f"rmse {rmse:.4g} ({r.message})\n    values {np.round(values, 4).tolist()} "
          f"± {np.round(se, 4).tolist()} truth {truths}; error bars {r.error_cost}",
          flush=True)
    if av:
        print(f"    mean of {av['end_points']} end points; the last alone: worst "
              f"{alone:.4f}", flush=True)
    for w in r.identifiability:
        print(f"    identifiability [{w.get('stage', '')}]: {w['message']}", flush=True)
    return row


def _polish_of(r):
    """What LM/GN's end polish did (its spp, chord steps, accepted), or None."""
    p = next((e["polish"] for e in (r.log or [])[::-1] if "polish" in e), None)
    if not p:
        return None
    return {k: p.get(k) for k in ("spp", "stages", "accepted", "event")}


def error_bars_cell(r):
    """Where a row's ± come from: the polished point's covariance where the end polish
    took a step (its residual renders' own groups), else the last iteration's own
    sub-pairs or the pairs rendered at the result."""
    c = r.get("error_cost") or {}
    p = r.get("polish") or {}
    if p.get("accepted"):
        return (f"the polished point's: {p.get('stages') or 1} chord step(s) on "
                f"{p.get('spp')} spp of residuals, the last Jacobian held")
    if c.get("own"):
        return f"own sub-pairs: {c['pairs']} at {c['spp']} spp, no extra renders"
    if c:
        return f"{c['pairs']} pairs at {c['spp']} spp: {c['cpu_seconds']:.1f} CPU s"
    return "–"


# -- costs -----------------------------------------------------------------------------
def costs(cfg):
    """Primal, a Jacobian column (shared primal replay vs render_forward per column), a
    reverse-mode pass, and the majorant grid on/off when α changes."""
    import mi_hypertex.fit.objective as O
    out = {}
    names = ["alpha", "density", "albedo", "radiance"]
    for grid in ("false", "true"):
        s = load(FUZZY, cfg["res"], {"majorant_grid": grid})
        target = np.zeros((cfg["res"], cfg["res"], 3))
        obj = Objective(s, resolve(mi.traverse(s), names), [(s.sensors()[0], target)],
                        s.integrator(), cfg["cost_spp"], l2())
        th = obj.start
        obj.residual_jacobian(th, 1)                                     # warm-up
        obj.residual(th, 1)
        obj.loss_grad(th, 1)

        def timed(fn, reps=2):
            t = time.perf_counter()
            for k in range(reps):
                fn(k)
            return (time.perf_counter() - t) / reps
        same = timed(lambda k: obj.residual(th, 10 + k))
        new_alpha = timed(lambda k: obj.residual(th * np.array([1 + 0.01 * (k + 1), 1, 1,
                                                                1]), 20 + k))
        obj.set(th)
        if grid == "false":
            shared = timed(lambda k: obj.residual_jacobian(th, 30 + k))
            saved = O._replayable
            O._replayable = lambda i: False
            try:
                per_col = timed(lambda k: obj.residual_jacobian(th, 40 + k))
            finally:
                O._replayable = saved
            back = timed(lambda k: obj.loss_grad(th, 50 + k))
            out.update(primal=same, jac_shared=shared, jac_per_column=per_col,
                       backward=back, n=len(names))
        out[f"grid_{grid}_same"] = same
        out[f"grid_{grid}_new_alpha"] = new_alpha
    print("  costs:", {k: round(v, 3) for k, v in out.items()}, flush=True)
    return out


#: the spps of the compile part (the fit's schedule 4 → 16 → 64)
COMPILE_SPPS = (4, 16, 64)


def compile_probe(res, spps=COMPILE_SPPS, reps=2):
    """In this process (started on an empty Dr.Jit kernel cache by :func:`compile_costs`):
    CPU s and kernels compiled of the fuzzy ball's first and second 4-column Jacobian at
    each spp in turn, as a fit renders them (``hypertexture_volpath``, shared primal +
    replayed columns, ``null_margin`` 0.2)."""
    import drjit as dr
    from mi_hypertex.fit.fit import FIT_NULL_MARGIN
    scene = load_at(FUZZY, res, UNKNOWNS[4], 3)
    integ = scene.integrator()
    integ.null_margin = FIT_NULL_MARGIN
    names = [u[1] for u in UNKNOWNS[4]]
    obj = Objective(scene, resolve(mi.traverse(scene), names),
                    [(scene.sensors()[0], np.zeros((res, res, 3)))], integ, spps[0], l2())
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()
    out = []
    for spp in spps:
        obj.spp = spp
        for k in range(reps):
            c = time.process_time()
            obj.residual_jacobian(obj.start, 7 + k)
            dr.sync_thread()
            c = time.process_time() - c
            jit = [e for e in dr.kernel_history() if e["type"] == dr.KernelType.JIT]
            out.append(dict(spp=spp, rep=k, cpu=c, kernels=len(jit),
                            compiled=sum(1 for e in jit if not e["cache_hit"]
                                         and not e["cache_disk"]),
                            from_disk=sum(1 for e in jit if e["cache_disk"])))
    return out


def compile_costs(cfg):
    """:func:`compile_probe` in a child process whose DRJIT_CACHE_DIR is an empty
    temporary directory (Dr.Jit 1.5 reads it at start; default ``$HOME/.drjit``), so
    every kernel is compiled, none read from an earlier run's disk cache."""
    import json
    import subprocess
    import tempfile
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, DRJIT_CACHE_DIR=cache)
        run_ = subprocess.run([sys.executable, os.path.abspath(__file__),
                               "--compile-probe", str(cfg["res"])], env=env,
                              capture_output=True, text=True)
    if run_.returncode != 0:
        raise RuntimeError(f"compile probe failed:\n{run_.stderr[-2000:]}")
    rows = json.loads(run_.stdout.strip().splitlines()[-1])
    for r in rows:
        print(f"  compile: {r}", flush=True)
    return rows


def compile_markdown(cfg, rows, info, total):
    first = {r["spp"]: r for r in rows if r["rep"] == 0}
    second = {r["spp"]: r for r in rows if r["rep"] == 1}
    table = [[f"{spp} spp", f"{first[spp]['cpu']:.2f}", first[spp]["compiled"],
              f"{second[spp]['cpu']:.2f}" if spp in second else "–",
              second[spp]["compiled"] if spp in second else "–"] for spp in first]
    return "\n".join([
        f"### Kernels compiled per spp (fuzzy ball {cfg['res']}², 4-column Jacobian, one "
        "process, empty kernel cache)", "",
        common.markdown_table(["Jacobian at", "first: CPU s", "kernels compiled",
                               "second: CPU s", "kernels compiled"], table), "",
        "The Jacobians a fit renders at each spp of its schedule, in turn, in a child "
        "process started on an empty `DRJIT_CACHE_DIR` (`compile_costs`); *kernels "
        "compiled*: kernel-history entries neither in memory nor on disk.  A new spp "
        "compiles nothing since `tracking.real_probability` stopped using `dr.mean` over "
        "the channels (Dr.Jit 1.5 scales it by the wavefront size as a literal).  Before "
        "that (commit c1a34da, the same probe): first Jacobian 7.75 / 8.41 / 13.75 CPU s "
        "at 4 / 16 / 64 spp with 7 / 5 / 5 kernels compiled, second 0.93 / 2.35 / 7.58.",
        "", run_note(info, total, "Run"), ""])


#: (label, null_margin, derivative_nee) of the --variance table's columns
VARIANCE_CONFIGS = (("null_margin 0", 0.0, False), ("0.2", 0.2, False),
                    ("0.2 + derivative_nee", 0.2, True))


def derivative_variance(seeds=12, res=48, spp=16, configs=VARIANCE_CONFIGS):
    """Per-pixel noise of the Jacobian columns of the fuzzy ball (hypertexture_volpath,
    forward mode, the fit's path) for each estimator (``null_margin``,
    ``derivative_nee``): over independent seeds, R = Σᵢ Var(Jᵢ) / Σᵢ J̄ᵢ² (the one-render
    JᵀJ diagonal's bias relative to its value; J̄ᵢ² estimated unbiasedly as
    mean² − Var/K) and the median per-pixel |J̄|/sd."""
    names = ["alpha", "density", "albedo", "radiance", "amplitude"]
    out = {}
    for label, m, nee in configs:
        s = load(FUZZY, res, {}, spp=spp)
        s.integrator().null_margin = float(m)
        s.integrator().derivative_nee = bool(nee)
        obj = Objective(s, resolve(mi.traverse(s), names),
                        [(s.sensors()[0], np.zeros((res, res, 3)))], s.integrator(), spp,
                        l2())
        obj.residual_jacobian(obj.start, 1)                             # compile
        w0, c0 = time.perf_counter(), time.process_time()
        Js = np.array([obj.residual_jacobian(obj.start, tea(7, k))[1] for k in range(seeds)])
        wall, cpu = (time.perf_counter() - w0) / seeds, (time.process_time() - c0) / seeds
        out[label] = dict(mean=Js.mean(0), var=Js.var(0, ddof=1), wall=wall, cpu=cpu)
    # every estimator is unbiased: the signal Σ J̄² from the pooled means
    labels = [c[0] for c in configs]
    k = seeds * len(labels)
    pooled = sum(out[m]["mean"] for m in labels) / len(labels)
    pooled_var = sum(out[m]["var"] for m in labels) / len(labels)
    for m in labels:
        row = {}
        for j, n in enumerate(names):
            signal = max(float((pooled[:, j] ** 2).sum() - pooled_var[:, j].sum() / k),
                         1e-30)
            var = out[m]["var"][:, j]
            snr = np.abs(pooled[:, j]) / np.sqrt(var + 1e-30)
            row[n] = (float(var.sum()) / signal, float(np.median(snr)))
        out[m]["columns"] = row
        print(f"  {m}: " + ", ".join(f"{n} R={v[0]:.3g}" for n, v in row.items())
              + f"; per Jacobian {out[m]['wall']:.2f} s wall, {out[m]['cpu']:.2f} s CPU",
              flush=True)
    return out


def variance_markdown(v, seeds=12, res=48, spp=16):
    ms = list(v)
    names = list(v[ms[0]]["columns"])

    def ratio(a, b, n):
        return f"{v[a]['columns'][n][0] / v[b]['columns'][n][0]:.2f}×"
    rows = [[n] + [f"{v[m]['columns'][n][0]:.3g} ({v[m]['columns'][n][1]:.2f})" for m in ms]
            + [ratio(ms[-2], ms[-1], n), ratio(ms[0], ms[-1], n)] for n in names]
    rows.append(["CPU s per Jacobian (5 columns)"] + [f"{v[m]['cpu']:.2f}" for m in ms]
                + [f"{v[ms[-1]]['cpu'] / v[ms[-2]]['cpu']:.2f}× the cost",
                   f"{v[ms[-1]]['cpu'] / v[ms[0]]['cpu']:.2f}× the cost"])
    return "\n".join([
        f"### Variance of the derivative estimators (fuzzy ball {res}², {spp} spp, "
        f"{seeds} seeds, `python benchmarks/bench_fit.py --variance`)", "",
        "R = Σᵢ Var(Jᵢ) / Σᵢ J̄ᵢ² per Jacobian column (one render; the one-render JᵀJ "
        "diagonal is (1 + R)× too large; J̄ from the pooled means of all estimators, "
        "all unbiased), in brackets the median per-pixel |J̄|/sd; the ratios are "
        "those of Σᵢ Var(Jᵢ) (= of R).  `null_margin` 0: the tight attached majorant; "
        "0.2: the detached raised majorant (what fit() uses); `derivative_nee` "
        "(hypertexture_volpath, default on): the direct-light part of ∂σs·Ls "
        "estimated at every tentative collision by its own NEE and taken off the real "
        "collision's score ∂σs/σs (plugins/_in_scatter.py).", "",
        common.markdown_table(["unknown"] + ms + [f"{ms[-2]} → {ms[-1]}",
                                                   f"{ms[0]} → {ms[-1]}"], rows), ""])


def profile(cfg, budget=None, seed=1):
    """Where the headline fit's CPU time goes: every residual / Jacobian the objective
    renders, by kind and spp (wrapped Objective methods), the error bars, the rest."""
    import mi_hypertex.fit.objective as O
    spent = {}
    inside = [0]

    def wrap(name):
        orig = getattr(O.Objective, name)

        def timed(self, theta, seed, *a, **k):
            if inside[0]:
                return orig(self, theta, seed, *a, **k)
            inside[0] += 1
            c = time.process_time()
            try:
                return orig(self, theta, seed, *a, **k)
            finally:
                inside[0] -= 1
                key = (name, int(self.spp))
                n, t = spent.get(key, (0, 0.0))
                spent[key] = (n + 1, t + time.process_time() - c)
        return orig, timed
    saved = {}
    for name in ("residual", "residual_jacobian"):
        saved[name], new = wrap(name)
        setattr(O.Objective, name, new)
    try:
        budget = budget or 60.0 * CPU_PER_WALL
        row = run(FUZZY, cfg["res"], UNKNOWNS[4], "lm", budget, cfg, seed=seed,
                  label="fuzzy")
    finally:
        for name, f in saved.items():
            setattr(O.Objective, name, f)
    cost = row["error_cost"] or {}
    eb_spp, eb_cpu = cost.get("spp"), cost.get("cpu_seconds", 0.0)
    rows, accounted = [], 0.0
    for (name, spp), (n, t) in sorted(spent.items(), key=lambda kv: (kv[0][0], kv[0][1])):
        what = "Jacobian (1 primal + 4 replays)" if name == "residual_jacobian" else \
            "residual only (trial steps, final loss)"
        rows.append([what, spp, n, t, t / n, 100 * t / row["cpu"]])
        accounted += t
    rows.append(["rest (NumPy, probe, target, compiles, Python)", "", "", row["cpu"] - accounted,
                 "", 100 * (row["cpu"] - accounted) / row["cpu"]])
    text = "\n".join([
        f"### Where the headline fit's time goes (fuzzy ball 48², 4 unknowns, LM, budget "
        f"{budget:g} s on the {CLOCK[0]} clock)", "",
        f"Total {row['cpu']:.1f} s CPU ({row['seconds']:.1f} s wall), worst error "
        f"{100 * row['worst']:.2f} %, {row['iterations']} iterations, under 2 % from "
        f"{_f(row['t2_cpu'])} s CPU; the error bars ({cost.get('pairs')} pairs at "
        f"{eb_spp} spp, included in the Jacobian rows at that spp) took {eb_cpu:.1f} s CPU.",
        "", common.markdown_table(["pass", "spp", "calls", "CPU s", "CPU s each",
                                   "% of the fit"], rows), "",
        "The 64-spp residual row includes the benchmark's own two image-RMSE renders after "
        "the fit (outside its CPU total), hence a slightly negative rest.", ""])
    print(text, flush=True)
    return text, row


#: the coverage parts: part -> (scene, film key of cfg, unknowns, budget key of cfg); the
#: fur ball's 2-unknown row (α, density) is the noisiest Jacobian of the fits
COVER_PARTS = {"cover": ("fuzzy ball", "res", UNKNOWNS[2], ("coverage_budget", 2)),
               "cover4": ("fuzzy ball", "res", UNKNOWNS[4], ("coverage_budget", 4)),
               "coverfur": ("fur ball", "fur_res", None, ("fur_budget", 2))}


def coverage(cfg, part="cover"):
    label, res, unknowns, (bkey, n) = COVER_PARTS[part]
    spec = FUR if label == "fur ball" else FUZZY
    unknowns = unknowns or FUR["rows"][2]
    rows = []
    for k in range(cfg["coverage_seeds"]):
        # each fit against its own target: the target's noise is part of the error the
        # standard errors must cover (one shared target is one draw of it for all)
        rows.append(run(spec, cfg[res], unknowns, "lm", cfg[bkey][n], cfg,
                        seed=100 + 17 * k, label=f"cover{k}", error_bars=True,
                        target_seed=TARGET_SEED + 7919 * (k + 1)))
    return rows


# -- output ----------------------------------------------------------------------------
def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    scenes = list(dict.fromkeys(r["scene"] for r in rows if not r["scene"].startswith("cover")))
    fig, axes = plt.subplots(1, len(scenes), figsize=(5 * len(scenes), 4), squeeze=False)
    for ax, name in zip(axes[0], scenes):
        for r in rows:
            if r["scene"] != name:
                continue
            t = [c[0] for c in r["curve"]]
            e = [max(c[1], 1e-4) for c in r["curve"]]
            ax.semilogy(t, e, ".-" if r["optimizer"] != "adam" else "-",
                        label=f"{r['optimizer']}, {r['unknowns']} unknown(s)", alpha=0.8)
        ax.axhline(0.02, color="grey", ls=":")
        ax.set_xlabel("seconds (shared 2-core machine)")
        ax.set_ylabel("worst relative parameter error")
        ax.set_title(name)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _f(x):
    return "–" if x != x else f"{x:.3g}"


def run_note(info, total, what):
    return (f"{what}: `{common.command_line()}` (total {total:.0f} s; commit "
            f"{info.get('commit', '?')}, {info.get('date', '')}; load average "
            f"{os.getloadavg()[0]:.1f} on 2 cores at the end: the machine was shared by "
            "five sessions, wall times are inflated and noisy, *CPU s* is this process's "
            "CPU time (all its threads; quiet wall ≈ CPU / 1.75, measured last round), "
            "compare within one run).")


def _unknowns_and_fitted(r):
    """A row's 'name truth←start' list and its 'value ± SE' list, as table cells."""
    unk = ", ".join(f"{n} {t:g}←{s:g}" for n, t, s in zip(r["names"], r["truths"],
                                                         r["start"]))
    fitted = ", ".join(f"{v:.4g}" + (f" ± {e:.2g}" if e == e else "")
                       for v, e in zip(r["values"], r["se"]))
    return unk, fitted


def rows_markdown(rows, title):
    header = ["scene", "film", "views", "unknowns (truth ← start)", "optimizer", "wall s",
              "CPU s", "to 2 %: wall s (CPU s)", "worst error", "image RMSE",
              "fitted ± SE", "stop"]
    table = []
    for r in rows:
        unk, fitted = _unknowns_and_fitted(r)
        table.append([r["scene"], r.get("film", ""), r.get("views", 1), unk,
                      r["optimizer"], r["seconds"], r.get("cpu", float("nan")),
                      f"{_f(r['t2'])} ({_f(r.get('t2_cpu', float('nan')))})",
                      f"{100 * r['worst']:.2f} %", rmse_cell(r), fitted,
                      r["message"][:70]])
    lines = [title, "", common.markdown_table(header, table), ""]
    for r in rows:
        for w, at in zip(r.get("weak", []), r.get("weak_at", [])):
            lines.append(f"* {r['scene']}, {r['unknowns']} unknowns, {r.get('views', 1)} "
                         f"view(s), {r['optimizer']} — identifiability [{at}]: {w}")
    lines.append("")
    return lines


def ratio_lines(rows):
    lines = []
    by = {(r["scene"], r["unknowns"], r["optimizer"]): r for r in rows}
    for n in (1, 2, 4, 6):
        lm, ad = by.get(("fuzzy", n, "lm")), by.get(("fuzzy", n, "adam"))
        if lm and ad:
            reached = ad["t2_cpu"] == ad["t2_cpu"]
            ta = ad["t2_cpu"] if reached else ad["cpu"]
            rel = "" if reached else "> "
            note = "" if reached else (f" (Adam never reached 2 %: ended at "
                                       f"{100 * ad['worst']:.1f} % after its whole "
                                       f"{ad['cpu']:.0f} CPU s, so the ratio is only a "
                                       "lower bound)")
            ratio = f"{rel}{_f(ta / lm['t2_cpu'])}" if lm["t2_cpu"] == lm["t2_cpu"] else "–"
            lines.append(f"* fuzzy ball, {n} unknown(s): time to 2 %, CPU s: LM "
                         f"{_f(lm['t2_cpu'])}, Adam {_f(ad['t2_cpu'])}{note}: ratio "
                         f"Adam/LM **{ratio}** (goal ≥ 3).")
    return lines + [""]


#: the versus part's Adam step counts (its cosine schedule spans them: fewer steps decay
#: sooner) and budgets per number of unknowns (CPU s; Adam stops at whichever ends first)
VERSUS_STEPS = (200, 400)
#: the versus part's Adam step size (``--adam-lr``): the adam part's best on one unknown
#: (0.05 < 0.1 on 2 unknowns too: 20.0 / 59.1 / 20.7 against 90.1 / 76.1 / 56.4 CPU s to
#: 2 %, seeds 1–3, measured by the since removed adam2 part, which ``--parts versus
#: --versus 2`` supersedes)
VERSUS_LR = 0.05


def versus_markdown(cfg, n, seeds, steps, lr, info, t0):
    """LM against a fairly tuned Adam on the fuzzy ball's ``n`` unknowns, per seed: LM
    (fit()'s defaults, budget cfg['budget'][n][0]) and Adam at each of ``steps`` step
    counts (lr ``lr``, budget cfg['budget'][n][1]), one after the other seed by seed;
    the ratio is Adam's best time to 2 % over LM's (Adam's budget where no Adam run got
    there: then a lower bound, '>')."""
    b_lm, b_adam = cfg["budget"][n]
    u = UNKNOWNS[n]
    head = " | ".join(f"Adam {st} steps to 2 % (worst)" for st in steps)
    lines = [f"### LM against Adam at {', '.join(map(str, steps))} steps, {n} unknowns "
             f"(`{common.command_line()}`)", "",
             f"| seed | LM to 2 % (CPU s) | LM worst | {head} | best Adam / LM |",
             "|---|---|---|" + "---|" * len(steps) + "---|"]
    ratios = []
    for seed in seeds:
        lm = run(FUZZY, cfg["res"], u, "lm", b_lm, cfg, seed=seed, label="fuzzy")
        ads = [run(FUZZY, cfg["res"], u, "adam", b_adam, cfg, seed=seed, label="fuzzy",
                   lr=lr, iterations=st) for st in steps]
        times = [a["t2_cpu"] for a in ads if a["t2_cpu"] == a["t2_cpu"]]
        best = min(times) if times else max(a["cpu"] for a in ads)
        ratio = best / lm["t2_cpu"] if lm["t2_cpu"] == lm["t2_cpu"] else float("nan")
        ratios.append((ratio, bool(times)))
        cells = " | ".join((_f(a["t2_cpu"]) if a["t2_cpu"] == a["t2_cpu"] else
                            f"– ({_f(a['cpu'])})") + f" ({100 * a['worst']:.2f} %)"
                           for a in ads)
        lines.append(f"| {seed} | {_f(lm['t2_cpu'])} | {100 * lm['worst']:.2f} % | "
                     f"{cells} | {'' if times else '> '}**{_f(ratio)}** |")
    met = sum(r >= 3 for r, _ in ratios)
    lines += ["", f"Best Adam / LM ≥ 3 on {met} of {len(ratios)} seeds.  Fuzzy ball "
              f"{cfg['res']}², {', '.join(f'{x[1]} {x[2]:g} from {x[3]:g}' for x in u)}. "
              f"LM: `fit({lm_options()})`{'' if FUZZY_LM else ' (the defaults)'}, budget "
              f"{b_lm} s; Adam: lr {lr:g}, 4 spp a step, cosine decay over its steps (or "
              f"its budget, {b_adam} s, whichever ends first) and the mean of the last "
              "quarter; *to 2 %*: process CPU s from the fit's start until every later "
              "iterate is within 2 % ('– (s)': never, in s).",
              run_note(info, time.perf_counter() - t0, "Run"), ""]
    return "\n".join(lines)


def costs_markdown(cfg, cost):
    n = cost["n"]
    return "\n".join([
        "### Where a Jacobian column's time goes (fuzzy ball, "
        f"{cfg['res']}², {cfg['cost_spp']} spp, {n} unknowns, grid off)", "",
        common.markdown_table(
            ["pass", "seconds"],
            [["primal render", cost["primal"]],
             [f"Jacobian, shared primal + {n} replays", cost["jac_shared"]],
             [f"Jacobian, render_forward per column ({n} primal+replay)",
              cost["jac_per_column"]],
             ["per column (shared)", (cost["jac_shared"] - cost["primal"]) / n],
             ["one reverse-mode pass (primal + backward: loss_grad)", cost["backward"]],
             ["primal, majorant grid on, α unchanged", cost["grid_true_same"]],
             ["primal, majorant grid on, new α (grid rebuilt)",
              cost["grid_true_new_alpha"]],
             ["primal, grid off, new α", cost["grid_false_new_alpha"]]]), ""])


def headline_markdown(rows, budget, clock, info, load0, total):
    """The goal row (fuzzy ball 48², 4 unknowns) for each seed run by ``--headline``."""
    u = UNKNOWNS[4]
    lines = [f"### The headline row (`{common.command_line()}`)", "",
             f"Fuzzy ball 48², {', '.join(x[1] for x in u)} from "
             f"{', '.join(f'{x[3]:g}' for x in u)} (truth {', '.join(f'{x[2]:g}' for x in u)}), "
             f"budget {budget:g} s on the {clock} clock (the whole fit, error bars "
             "included); commit "
             f"{info.get('commit', '?')}, {info.get('date', '')}; load average "
             f"{load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end "
             f"(total {total:.0f} s wall).", "",
             "| seed | optimizer | wall s | CPU s | to 2 %: CPU s | worst | "
             "fitted ± SE | error bars | stop |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        eb = error_bars_cell(r)
        fitted = ", ".join(f"{v:.4g}" + (f" ± {e:.2g}" if e == e else "")
                           for v, e in zip(r["values"], r["se"]))
        lines.append(f"| {r['seed']} | {r['optimizer']} | {r['seconds']:.1f} | "
                     f"{r['cpu']:.1f} | {_f(r['t2_cpu'])} | **{100 * r['worst']:.2f} %** | "
                     f"{fitted} | {eb} | {r['message'][:90]} |")
    ok = sum(r["worst"] <= 0.02 for r in rows if r["optimizer"] == "lm")
    n = sum(r["optimizer"] == "lm" for r in rows)
    top = max(r['cpu'] for r in rows if r['optimizer'] == 'lm')
    lines += ["", f"LM (`fit({lm_options()})`{'' if FUZZY_LM else ': the defaults'}): all 4 within 2 % in "
              f"**{ok} of {n}** seeds, the whole fit in at most {top:.1f} CPU s (budget "
              f"{budget:g} s, {clock} clock; quiet wall ≈ CPU / {CPU_PER_WALL:g} ≈ "
              f"{top / CPU_PER_WALL:.0f} s).", ""]
    return "\n".join(lines)


def polish_note(rows):
    """'; k of n fits …': where LM's end polish stepped, the ± are its point's."""
    k = sum(bool((r.get("polish") or {}).get("accepted")) for r in rows)
    return (f"; in {k} of {len(rows)} fits the end polish stepped (residual-only chord "
            "steps, the last Jacobian held) and their ± are the polished point's "
            "covariance (from its residual renders' groups), not the sub-pairs'"
            if k else "")


def cover_markdown(cfg, cover, part="cover"):
    label, res, _, (bkey, n) = COVER_PARTS[part]
    spp = target_spp(FUR if label == "fur ball" else FUZZY, cfg)
    hits = total_ = 0
    pairs = []
    for r in cover:
        for v, t, e in zip(r["values"], r["truths"], r["se"]):
            total_ += 1
            hits += abs(v - t) <= e
    for r in cover:
        pairs.append(", ".join(f"{nm} {100 * (v - t) / t:+.2f} % (SE {100 * e / t:.2f} %)"
                               for nm, v, t, e in zip(r["names"], r["values"], r["truths"],
                                                      r["se"])))
    cost = [r.get("error_cost") or {} for r in cover]
    raw = [(c.get("unpolished"), c.get("unpolished_errors")) for c in cost]
    raw_hits = sum(abs(v - t) <= e for r, (vs, es) in zip(cover, raw) if vs
                   for v, t, e in zip(vs, r["truths"], es))
    raw_note = ("  The optimiser's own end points (before any polishing step) against "
                "the same pairs' one-step error bars: within 1 SE in "
                f"**{raw_hits} of {total_}**; signed errors "
                + "; ".join(", ".join(f"{100 * (v - t) / t:+.2f} % (SE {100 * e / t:.2f} %)"
                                      for v, t, e in zip(vs, r["truths"], es))
                            for r, (vs, es) in zip(cover, raw) if vs) + ".") \
        if all(vs for vs, _ in raw) and cost[0].get("polished") else ""
    mean = lambda k: float(np.mean([c.get(k, float("nan")) for c in cost]))  # noqa: E731
    names = ", ".join(cover[0]["names"])
    z = [(v - t) / e for r in cover for v, t, e in zip(r["values"], r["truths"], r["se"])
         if e == e and e > 0]
    rms = (f"  RMS of (θ − θ*)/SE over the {len(z)}: **{np.sqrt(np.mean(np.square(z))):.2f}** "
           "(≈ 1 for calibrated SEs; < 1 conservative).") if z else ""
    return "\n".join([
        f"### Do the standard errors cover the true error? ({len(cover)} seeds, {label} "
        f"{cfg[res]}², {names}, LM, {cfg[bkey][n]} s budget each)", "",
        f"|θ − θ*| ≤ SE in **{hits} of {total_}** (parameter, seed) pairs (≈ 68 % "
        f"expected for a correct SE; 2 SE: "
        f"{sum(abs(v - t) <= 2 * e for r in cover for v, t, e in zip(r['values'], r['truths'], r['se']))}"
        f" of {total_}, ≈ 95 % expected).  Error bars from {cost[0].get('pairs', '?')} "
        + (f"independent sub-pairs of the last iteration's own Jacobians "
           f"({', '.join(str(c.get('spp', '?')) for c in cost if c.get('own'))} spp each: its renders "
           f"split, no renders after the fit; {sum(1 for c in cost if c.get('own'))} of "
           f"{len(cost)} fits had them, the others K more pairs at the result)"
           if any(c.get("own") for c in cost) else
           f"independent pairs of Jacobians at the result ({cost[0].get('spp', '?')} spp "
           f"each{', the result polished by their mean step' if cost[0].get('polished') else ''}"
           ")") + f": on average "
        f"{mean('cpu_seconds'):.1f} CPU s ({mean('seconds'):.1f} s wall) per fit"
        + polish_note(cover) + ".  Each fit has its own target (the same truth, "
        f"{spp} spp, its own seed), so the target's noise, part of every "
        "standard error, is redrawn with the fit's.  "
        "Signed errors (fitted − truth)/truth: " + "; ".join(pairs) + "." + rms + raw_note,
        "",
        "Stops: " + "; ".join(f"seed {r['seed']}: {r['iterations']} iterations, "
                              f"{r['message'][:60]}" for r in cover) + ".", ""])


#: the names ``--parts`` takes (each selects a part of the run; others are refused)
PARTS = frozenset({"costs", "compile", "profile", "fuzzy", "adam", "versus", "views",
                   "cover", "cover4", "coverfur", "fur", "fire", "basin", "grid",
                   "jaccost"})
#: removed parts, and what replaces each (named in ``--parts``' refusal)
REMOVED = {"adam2": "`--parts versus --versus 2` (LM against Adam at 200 and 400 steps, "
                    "per --seeds) supersedes it"}
CACHE = os.path.join(common.HERE, "fit_parts.json")
#: the order of the section's parts (each part's latest markdown is kept in CACHE)
ORDER = ("fuzzy", "headline", "versus4", "versus2", "profile", "adam", "views",
         "costs", "compile", "cover",
         "cover4", "coverfur", "variance", "fur", "fire")


def write_parts(new: dict):
    import json
    cache = json.load(open(CACHE)) if os.path.exists(CACHE) else {}
    cache.update(new)
    from mi_hypertex.atomic import write_text
    write_text(CACHE, json.dumps(cache, indent=1, ensure_ascii=False) + "\n")
    keys = [k for k in ORDER if k in cache] + sorted(k for k in cache if k not in ORDER)
    text = "\n".join(["## Inverse tuning: unbiased LM / Gauss–Newton vs Adam "
                      "(`bench_fit.py`)", "",
                      "Each part below is rerun by `python benchmarks/bench_fit.py --parts "
                      "NAME` and states its own command, commit and load; the others keep "
                      "their last run (`benchmarks/fit_parts.json`).  Method: targets "
                      "rendered from the truth at 512 spp by `hypertexture_volpath`; fits "
                      "start at 4 spp (LM/GN raise it ×4 as they reach the noise floor: up "
                      "to max_spp: since 2026-12-25 (commit d136dc8) fit()'s defaults, "
                      "max_spp and the Jacobians' spp cap chosen from one pair's measured "
                      "noise at the start, `plan_spp`, printed in each row's stop message; "
                      "before, 64, and the fuzzy ball's LM rows from commit bdc19b6 "
                      "`fit(jacobian_spp=16, max_spp=256)`) under the stated time budget. "
                      "*worst*: max relative "
                      "parameter error of the result; *to 2 %*: the time after which every "
                      "later iterate stays under 2 % (– never); *RMSE*: unbiased image "
                      "RMSE at the result (64 spp, the mean of the pairwise products of "
                      "four renders' residuals; '< x' where it is within 2 of its standard "
                      "errors of 0); *± SE*: the reported standard errors.", ""]
                     + [cache[k] for k in keys] + ["![fit](fit.png)", ""])
    common.write_section(SECTION, text)


# -- the majorant grid during a fit (its own section) --------------------------------------
GRID_SECTION = "bench_fit_grid"
GRID_SPP = 16          # fixed (no spp schedule): every policy does the same work per step
GRID_POLICIES = (("off", None), ("rebuild", None), ("interval", 0.1), ("interval", 0.25))


def _field_medium(scene):
    return [sh.interior_medium() for sh in scene.shapes()
            if hasattr(sh.interior_medium(), "majorant_builds")][0]


def _trajectory(start, truth, steps):
    """θ after each of ``steps`` LM-like iterations: the gap to the truth shrinks 2.5×
    per step (with one overshoot), as an LM run's accepted points do."""
    start, truth = np.asarray(start, float), np.asarray(truth, float)
    gaps = [0.6, 0.25, -0.08, 0.03, 0.01, 0.004, 0.0015, 0.0006][:steps]
    return [truth + g * (start - truth) for g in gaps]


def grid_fits(cfg, problems=(1, 4), iterations=6, seed=3):
    """The cost of the work an LM fit does (two Jacobians and two primal renders per
    iteration at a new θ, one rejected trial) along the same θ path for every grid policy
    (so equal work, unlike whole fits whose paths and stops differ): process CPU s, wall
    s and W⁺ builds.  ``fit()``'s own policy code sets the grid up (``_grid_policy``)."""
    F = sys.modules["mi_hypertex.fit.fit"]        # (the package exports the function fit)
    rows = []
    for n in problems:
        unknowns = UNKNOWNS[n]
        names = [u[1] for u in unknowns]
        path = _trajectory([u[3] for u in unknowns], [u[2] for u in unknowns], iterations)
        for policy, slack in (("warm-up", None),) + GRID_POLICIES:
            scene = load(FUZZY, cfg["grid_res"], {**{u[0]: u[3] for u in unknowns},
                                                  "majorant_grid": "true"})
            medium = _field_medium(scene)
            zero = np.zeros((cfg["grid_res"], cfg["grid_res"], 3))
            obj = Objective(scene, resolve(mi.traverse(scene), names),
                            [(scene.sensors()[0], zero)], scene.integrator(), GRID_SPP, l2())
            saved = F.FIT_GRID_SLACK
            F.FIT_GRID_SLACK = slack or saved
            mode = "interval" if policy == "warm-up" else policy
            restore = F._grid_policy([obj.integrator], obj.unknowns, mode, [obj.params])
            try:
                theta = obj.start
                obj.residual_jacobian(theta, 1)          # the first θ's grid and kernels
                builds0 = medium.majorant_builds
                t0, c0 = time.perf_counter(), time.process_time()
                for k, nxt in enumerate(path[:2] if policy == "warm-up" else path):
                    for sd in (2 * k + 10, 2 * k + 11):
                        obj.residual_jacobian(theta, sd)
                    if k == 1:                           # a rejected trial: there and back
                        obj.residual(theta + 1.5 * (nxt - theta), 7)
                    for sd in (2 * k + 10, 2 * k + 11):
                        obj.residual(nxt, sd)
                    theta = nxt
                import drjit as dr
                dr.sync_thread()
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            finally:
                for o, attr, was in restore:
                    setattr(o, attr, was)
                F.FIT_GRID_SLACK = saved
            if policy == "warm-up":
                continue
            row = dict(unknowns=n, policy=policy, slack=slack, seconds=wall, cpu=cpu,
                       builds=medium.majorant_builds - builds0, iterations=len(path),
                       names=[u[0] for u in unknowns])
            rows.append(row)
            print(f"  grid n={n} {policy:8s} slack {slack}: {wall:.1f} s wall, {cpu:.1f} s "
                  f"CPU, {row['builds']} builds over {len(path)} iterations", flush=True)
    return rows


JAC_NAMES = ("alpha", "density", "albedo", "radiance", "amplitude", "frequency")


def jacobian_costs(cfg, names=JAC_NAMES, reps=2):
    """Where a Jacobian column's time goes, grid off and on: primal, the shared-primal
    Jacobian (1 primal + n replays), one reverse-mode pass (primal + backward), CPU s."""
    out = {}
    for grid in ("false", "true"):
        s = load(FUZZY, cfg["res"], {"majorant_grid": grid})
        obj = Objective(s, resolve(mi.traverse(s), list(names)),
                        [(s.sensors()[0], np.zeros((cfg["res"], cfg["res"], 3)))],
                        s.integrator(), cfg["cost_spp"], l2())
        th = obj.start
        obj.residual_jacobian(th, 1)
        obj.residual(th, 1)
        obj.loss_grad(th, 1)

        def timed(fn):
            import drjit as dr
            w, c = time.perf_counter(), time.process_time()
            for k in range(reps):
                fn(k)
            dr.sync_thread()
            return (time.perf_counter() - w) / reps, (time.process_time() - c) / reps
        out[grid] = dict(primal=timed(lambda k: obj.residual(th, 10 + k)),
                         jacobian=timed(lambda k: obj.residual_jacobian(th, 30 + k)),
                         backward=timed(lambda k: obj.loss_grad(th, 50 + k)), n=len(names))
        print(f"  jacobian costs grid={grid}: "
              + ", ".join(f"{k} {v[0]:.2f} s wall / {v[1]:.2f} s CPU"
                          for k, v in out[grid].items() if k != "n"), flush=True)
    return out


def _col(c, n):
    """CPU s of one Jacobian column (a forward replay) from the timings of a Jacobian."""
    return (c["jacobian"][1] - c["primal"][1]) / n


def grid_markdown(cfg, rows, jac, info, total, iterations):
    lines = ["### The majorant grid during a fit: off, rebuilt per step, proved over a "
             "parameter box (`bench_fit.py --parts grid`)", "",
             common.machine_markdown(info), "",
             f"Command: `{common.command_line()}` (total {total:.0f} s; load average "
             f"{os.getloadavg()[0]:.1f} on 2 cores at the end, five sessions: compare CPU s "
             "and ratios within this run).  The fuzzy ball "
             f"{cfg['grid_res']}² with `majorant_grid` on, {GRID_SPP} spp: the work of "
             f"{iterations} LM iterations (per iteration two Jacobians at θ and two primal "
             "renders at the next θ, plus one rejected trial) along one fixed θ path "
             "towards the truth (the gap shrinking ~2.5× per step, one overshoot), the same "
             "for every policy, set up by fit()'s own `_grid_policy`: *off* renders "
             "without the grid, *rebuild* rebuilds W⁺ at every new α (or noise value), "
             "*interval s* proves W⁺ over v ± s·|v| of every geometry unknown and "
             "rebuilds only when a step leaves that box (FIT_GRID_SLACK = s; "
             f"{sys.modules['mi_hypertex.fit.fit'].FIT_GRID_SLACK:g} is the default).", ""]
    if rows:
        base = {r["unknowns"]: r for r in rows if r["policy"] == "off"}
        table = []
        for r in rows:
            b = base.get(r["unknowns"])
            table.append([", ".join(r["names"]),
                          r["policy"] + ("" if r["slack"] is None else f" {r['slack']:g}"),
                          r["seconds"], r["cpu"],
                          f"{r['cpu'] / b['cpu']:.2f}" if b else "–", r["builds"],
                          r["iterations"]])
        lines += [common.markdown_table(
            ["unknowns", "grid policy", "wall s", "CPU s", "CPU / off", "W⁺ builds",
             "iterations"], table), ""]
    if jac:
        n = jac["false"]["n"]
        t = []
        for grid in ("false", "true"):
            c = jac[grid]
            col = tuple((c["jacobian"][i] - c["primal"][i]) / n for i in range(2))
            t.append([f"grid {'on' if grid == 'true' else 'off'}",
                      f"{c['primal'][0]:.2f} / {c['primal'][1]:.2f}",
                      f"{c['jacobian'][0]:.2f} / {c['jacobian'][1]:.2f}",
                      f"{col[0]:.2f} / {col[1]:.2f}",
                      f"{c['backward'][0]:.2f} / {c['backward'][1]:.2f}",
                      f"{(c['backward'][1] - c['primal'][1]) / max(col[1], 1e-9):.2f}"])
        off, on = jac["false"], jac["true"]
        k_max = [c["jacobian"][1] / c["backward"][1] for c in (off, on)]
        note = (f"Reverse mode with K random probe directions z costs K reverse passes "
                f"(primal + backward: {off['backward'][1]:.2f} s CPU grid off, "
                f"{on['backward'][1]:.2f} s on) against one primal + {n} forward replays "
                f"({off['jacobian'][1]:.2f} s, {on['jacobian'][1]:.2f} s), so it is "
                f"cheaper only for K < {k_max[0]:.1f} (off) or {k_max[1]:.1f} (on).  But "
                "LM needs JᵀJ, and probes give it only as (1/K)·Σ Jᵀz zᵀJ (unbiased "
                "for z ~ N(0, I)): rank ≤ K, so K ≥ n, and its relative noise ~√(2/K) "
                f"needs K ≫ n.  For n = {n} forward mode wins; reverse mode wins only "
                "for the gradient Jᵀr alone (one pass: what adam and bfgs use).  A "
                f"column (one forward replay) costs {_col(off, n) / off['primal'][1]:.1f}"
                f"× a primal's CPU grid off, {_col(on, n) / on['primal'][1]:.1f}× on "
                "(the replay re-evaluates the field at every collision of the primal's "
                "paths with its tangent); W⁺ builds are counted after the first θ's.")
        lines += [f"Where a Jacobian column's time goes ({n} unknowns: "
                  f"{', '.join(JAC_NAMES[:n])}; "
                  f"{cfg['res']}², {cfg['cost_spp']} spp; wall s / CPU s):", "",
                  common.markdown_table(
                      ["", "primal", f"Jacobian (1 primal + {n} replays)",
                       "per column (replay)", "reverse pass (primal + backward)",
                       "backward / replay (CPU)"], t), "", note, ""]
    return "\n".join(lines)


# -- basins of frequency and offset (their own section) -----------------------------------
BASIN_SECTION = "bench_fit_basin"
# (fit name, -D name or None, truth, starts, tolerance, relative?)
BASIN = [("frequency", "frequency", 2.0, (2.2, 2.6, 3.2), 0.05, True),
         ("offset[0]", None, 0.0, (0.1, 0.3, 0.6), 0.05, False)]
BASIN_STRATEGIES = (("plain", {}), ("film_levels 2", {"film_levels": 2}),
                    ("starts 3", {"starts": 3}))


def basin(cfg):
    """From which starts does an LM fit of frequency (or offset[0]) alone converge, plain,
    coarse-to-fine over 2 film levels, and with 3 starts (the others spread about it)."""
    from mi_hypertex.fit.strategies import fit_strategies
    res, budget = cfg["basin_res"], cfg["basin_iterations"]
    rows = []
    for name, d_name, truth, starts, tol, relative in BASIN:
        target = target_of(FUZZY, res, [("frequency", "frequency", 2.0, 2.0)], cfg)
        for start in starts:
            for label, kw in BASIN_STRATEGIES:
                scene = load(FUZZY, res, {"frequency": start} if d_name else {})
                if not d_name:                        # offset[0]: written through traverse
                    p = mi.traverse(scene)
                    key = resolve(p, "offset")[0].key
                    p[key] = type(p[key])(start, 0.0, 0.0)
                    p.update()
                t0, c0 = time.perf_counter(), time.process_time()
                r = fit_strategies(scene, target, name, optimizer="lm", spp=4,
                                   max_spp=32, iterations=budget, seed=5, **kw)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                value = list(r.values.values())[0]
                err = abs(value - truth) / (abs(truth) if relative else 1.0)
                rows.append(dict(name=name, truth=truth, start=start, strategy=label,
                                 value=value, error=err, ok=err < tol, seconds=wall,
                                 cpu=cpu, tol=tol, relative=relative,
                                 se=r.errors.get(r.names[0], float("nan"))))
                print(f"  basin {name} {start:g} {label:14s}: {value:.4f} (err {err:.3f}, "
                      f"{'ok' if err < tol else 'MISSED'}) {wall:.0f} s wall / {cpu:.0f} s CPU",
                      flush=True)
    return rows


def basin_markdown(cfg, rows, info, total):
    lines = ["### Basins of frequency and offset: plain LM, film-resolution coarse-to-fine, "
             "several starts (`bench_fit.py --parts basin`)", "",
             common.machine_markdown(info), "",
             f"Command: `{common.command_line()}` (total {total:.0f} s; load average "
             f"{os.getloadavg()[0]:.1f} on 2 cores at the end).  The fuzzy ball "
             f"{cfg['basin_res']}², one unknown at a time (the others at their truth), LM "
             f"from 4 to 32 spp, {cfg['basin_iterations']} iterations (no time budget: "
             "the load would decide; split between the film levels' stages, each of the "
             "3 starts gets its own); target "
             f"{cfg['target_spp']} spp.  *film_levels 2*: "
             f"{cfg['basin_res'] // 2}² then {cfg['basin_res']}²; *starts 3*: the given "
             "start and two spread log-normally (σ 0.3) or additively about it, best "
             "loss kept.  ✓: within 5 % of the truth (frequency) or 0.05 lattice units "
             "(offset, truth 0).", ""]
    strategies = [s for s, _ in BASIN_STRATEGIES]
    table = []
    for name, _, truth, starts, tol, relative in BASIN:
        for start in starts:
            cells = []
            for st in strategies:
                r = next((x for x in rows if x["name"] == name and x["start"] == start
                          and x["strategy"] == st), None)
                cells.append("–" if r is None else
                             f"{'✓' if r['ok'] else '✗'} {r['value']:.3g} "
                             f"({r['seconds']:.0f} s / {r['cpu']:.0f} s CPU)")
            off = (f"{100 * (start - truth) / truth:+.0f} %" if relative else
                   f"{start - truth:+g}")
            table.append([name, f"{start:g} ({off})"] + cells)
    lines += [common.markdown_table(["unknown (truth)", "start (offset)"] + strategies,
                                    table), ""]
    for st in strategies:
        ok = sum(r["ok"] for r in rows if r["strategy"] == st)
        n = sum(1 for r in rows if r["strategy"] == st)
        lines.append(f"* {st}: {ok} of {n} starts converge.")
    lines.append("")
    return "\n".join(lines)


# -- the fur ball and fireball rows (their own section) -----------------------------------
ROWS_SECTION = "bench_fit_rows"
ROW_PARTS = {"fur", "fire"}


def _dump(obj, name):
    """The raw rows as JSON (out/, not committed)."""
    import json
    out = os.path.join(common.ROOT, "out")
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, f"bench_fit_{name}.json"), "w") as f:
        json.dump(obj, f, default=float, indent=1)


def _kw_note(kw):
    """The non-default fit options of a row, for its 'stop' cell."""
    return "".join(f"{k} {v}; " for k, v in sorted(kw.items()))


def floor_table(spec, res, cfg, renders=16, spp=32, fit_spp=(64, 256, 1024), seed=1):
    """The precision floor of each row of a fur/fire scene at its truth
    (:func:`mi_hypertex.fit.objective.floor_covariance`): ``renders`` Jacobians of the
    largest row's unknowns and as many residuals at ``spp``; a smaller row is the same
    columns' subset (its other unknowns held at the truth).  Returns the markdown lines:
    per row and unknown the relative SE the target's noise alone leaves (at 512 spp and
    at this scene's target spp) and the render part of a fit's last pair at S spp."""
    from mi_hypertex.fit.objective import floor_covariance
    big = spec["rows"][max(spec["rows"])]
    scene = load_at(spec, res, big, 2)
    names = [u[1] for u in big]
    obj = Objective(scene, resolve(mi.traverse(scene), names),
                    [(scene.sensors()[0], np.zeros((res, res, 3)))], scene.integrator(),
                    spp, l2())
    theta = np.asarray(obj.start, np.float64)
    c0 = time.process_time()
    Js = np.array([obj.residual_jacobian(theta, tea(seed, 9100 + k))[1]
                   for k in range(renders)])
    rs = np.array([obj.residual(theta, tea(seed, 9300 + k)) for k in range(renders)])
    cpu = time.process_time() - c0
    T = target_spp(spec, cfg)
    Jm, var = Js.mean(axis=0), Js.var(axis=0, ddof=1).sum(axis=0)
    R1 = spp * var / np.maximum((Jm ** 2).sum(axis=0) - var / renders, 1e-300)
    header = ["unknowns", "unknown", "R₁", "target 512 spp", f"target {T} spp"] + \
        [f"fit's last pair at {S} spp" for S in fit_spp]
    table = []
    for n, unk in sorted(spec["rows"].items()):
        idx = [names.index(u[1]) for u in unk]
        rel = lambda total: np.sqrt(np.diag(floor_covariance(  # noqa: E731
            rs, Js[:, :, idx], spp, total))) / np.abs(theta[idx])
        cols = [rel(512), rel(T)] + [rel(2 * S) for S in fit_spp]
        for j, i in enumerate(idx):
            table.append([n, big[i][0] or big[i][1], f"{R1[i]:.3g}"]
                         + ["–" if c[j] != c[j] else f"{100 * c[j]:.2f} %"
                            for c in cols])
    return [f"Precision floor at the truth ({res}², {renders} Jacobians and {renders} "
            f"residuals at {spp} spp, {cpu:.0f} CPU s; `python benchmarks/bench_fit.py "
            f"--floor`): relative SE per unknown that the target's noise alone leaves, "
            "and the render part of a fit whose last pair of sides is at S spp each "
            "(fit.objective.floor_covariance; –: the renders' noise hides the "
            "curvature); R₁: ΣVar(J)/ΣJ̄² at one spp.", "",
            common.markdown_table(header, table), ""]


def row_ratio_lines(rows):
    """Per number of unknowns of a fur/fire section: LM's and Adam's CPU s to 2 % and
    their ratio (a lower bound where Adam never got there)."""
    lines = []
    by = {(r["unknowns"], r["optimizer"]): r for r in rows}
    for n in sorted({r["unknowns"] for r in rows}):
        lm, ad = by.get((n, "lm")), by.get((n, "adam"))
        if not (lm and ad):
            continue
        t_lm, t_ad = lm["t2_cpu"], ad["t2_cpu"]
        if t_lm != t_lm:
            ratio = "– (LM never reached 2 %)"
        elif t_ad != t_ad:
            ratio = f"> {ad['cpu'] / t_lm:.3g} (Adam never reached 2 %)"
        else:
            ratio = f"{t_ad / t_lm:.3g}"
        lines.append(f"* {lm['scene']}, {n} unknown(s): CPU s to 2 %: LM {_f(t_lm)}, "
                     f"Adam {_f(t_ad)}; Adam / LM **{ratio}**.")
    return lines + ([""] if lines else [])


def row_section_markdown(cfg, rows, info, total, label):
    f = lambda x: "–" if x != x else f"{x:.3g}"  # noqa: E731
    header = ["scene", "film", "unknowns (truth ← start)", "optimizer", "wall s", "CPU s",
              "to 2 %: wall s (CPU s)", "worst error", "image RMSE", "fitted ± SE",
              "budget", "stop"]
    table = []
    for r in rows:
        unk, fitted = _unknowns_and_fitted(r)
        table.append([r["scene"], r.get("film", ""), unk, r["optimizer"], r["seconds"],
                      r.get("cpu", float("nan")),
                      f"{f(r['t2'])} ({f(r.get('t2_cpu', float('nan')))})",
                      f"{100 * r['worst']:.2f} %", rmse_cell(r), fitted,
                      f"{r.get('budget', float('nan')):g} s",
                      (f"{r['iterations']} steps taken; " if r["optimizer"] == "adam"
                       else "") + r["message"][:120]])
    weak = [f"* {r['scene']}, {r['unknowns']} unknowns, {r['optimizer']} — "
            f"identifiability [{at}]: {w}" for r in rows
            for w, at in zip(r.get("weak", []), r.get("weak_at", []))]
    return "\n".join([
        f"### The {label} row (`bench_fit.py --parts "
        f"{'fur' if label == 'fur ball' else 'fire'}`)", "",
        common.machine_markdown(info), "",
        f"Command: `{common.command_line()}` (total {total:.0f} s; load average "
        f"{os.getloadavg()[0]:.1f} on 2 cores at the end: five sessions share the machine, "
        "so *CPU s*, this process's CPU time, is the better guide to a quiet machine). "
        f"Targets at {rows[0].get('target_spp', cfg['target_spp'])} spp, fits from 4 spp, "
        "the same method and columns "
        f"as the table above; *budget*: each fit's time budget on the {CLOCK[0]} clock "
        "(the error bars included).  LM: fit()'s defaults; Adam: lr 0.05, 400 steps, "
        "cosine decay to 0.1·lr over the budget, the mean of the last quarter's "
        "iterates (as the fuzzy part).", "",
        common.markdown_table(header, table), ""] + row_ratio_lines(rows)
        + weak + ([""] if weak else []))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--variance", action="store_true",
                    help="only the derivative-variance table (null_margin 0 / 0.2 / 0.2 + "
                         "derivative_nee), "
                         "printed")
    ap.add_argument("--floor", default=None, metavar="fur,fire",
                    help="only the precision floors of the fur/fire rows at the truth "
                    "(printed)")
    ap.add_argument("--headline", action="store_true",
                    help="only the goal row: fuzzy ball 48², 4 unknowns, LM (printed)")
    ap.add_argument("--adam", action="store_true", help="with --headline: Adam too")
    ap.add_argument("--adam-only", action="store_true",
                    help="the adam part without its LM rows (LM's from other parts)")
    ap.add_argument("--seed", type=int, default=1, help="with --headline: the fit's seed")
    ap.add_argument("--seeds", default=None, metavar="a,b,...",
                    help="with --headline: several seeds, one row each (default: --seed); "
                    "with --parts versus: its seeds (default 1,2,3)")
    ap.add_argument("--budget", type=float, default=None,
                    help="with --headline: LM's time budget on --clock (default 60 s "
                    "wall, or 60 × 1.75 = 105 s of process CPU; Adam: 3×)")
    ap.add_argument("--clock", choices=("process", "wall"), default="process",
                    help="the clock of the fits' time budgets (default: process CPU "
                    "time, reproducible on a shared machine)")
    ap.add_argument("--parts", default="costs,fuzzy,fur,fire,cover",
                    help="comma-separated parts to run: costs, compile, profile, fuzzy, "
                    "adam, versus (LM against Adam at --adam-steps, per --seeds, "
                    "--versus), "
                    "views, cover "
                    "(α + albedo), cover4 (4 unknowns), coverfur (the fur ball's α, density), fur, fire, "
                    "basin, grid, jaccost; "
                    "each replaces its part of the RESULTS.md section")
    ap.add_argument("--versus", default="4,2",
                    help="with --parts versus: the numbers of unknowns (2, 4) whose LM "
                    "runs against Adam at each --adam-steps, per --seeds")
    ap.add_argument("--adam-steps", default=",".join(map(str, VERSUS_STEPS)),
                    help="with --parts versus: Adam's step counts (default 200,400)")
    ap.add_argument("--adam-lr", type=float, default=VERSUS_LR,
                    help=f"with --parts versus: Adam's step size (default {VERSUS_LR:g})")
    ap.add_argument("--fur-budget", type=float, default=None,
                    help="with --parts fur: the fur ball's budget per fit (s, on --clock)")
    ap.add_argument("--fire-budget", type=float, default=None,
                    help="with --parts fire: the fireball's budget per fit (s, on --clock)")
    ap.add_argument("--fur-unknowns", default=None,
                    help="with --parts fur: which rows (numbers of unknowns, e.g. 2,4)")
    ap.add_argument("--fire-unknowns", default=None,
                    help="with --parts fire: which rows (numbers of unknowns, e.g. 1,2,3)")
    ap.add_argument("--optimizers", default="lm,adam",
                    help="with --parts fur/fire: the optimisers of their rows")
    ap.add_argument("--views", default="1,3",
                    help="with --parts views: the numbers of views (of 1, 2, 3)")
    ap.add_argument("--views-budget", type=float, default=None,
                    help="with --parts views: the budget per fit (s, on --clock)")
    ap.add_argument("--jacobian-spp", type=int, default=None,
                    help="with --parts views/fur/fire: LM's Jacobians at no more than "
                    "this spp, residuals on the spp schedule (fit(jacobian_spp=…))")
    ap.add_argument("--max-spp", type=int, default=None,
                    help="with --parts views/fur/fire: LM's largest spp (fit's default "
                    "16 × 4 = 64)")
    ap.add_argument("--compile-probe", type=int, default=None, metavar="RES",
                    help=argparse.SUPPRESS)    # the compile part's child process
    args = ap.parse_args()
    if args.compile_probe is not None:
        import json
        print(json.dumps(compile_probe(args.compile_probe)))
        return
    CLOCK[0] = args.clock
    for name in ("fur_budget", "fire_budget"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            ap.error(f"--{name.replace('_', '-')} must be a positive number of seconds")
    if args.headline:
        cfg = FULL
        budget = args.budget if args.budget is not None else \
            60.0 * (CPU_PER_WALL if args.clock == "process" else 1.0)
        print(f"headline: fuzzy ball 48², 4 unknowns, budget {budget:g} s on the "
              f"{args.clock} clock", flush=True)
        info, load0, t0 = common.machine_info(), os.getloadavg()[0], time.perf_counter()
        seeds = [int(x) for x in args.seeds.split(",")] if args.seeds else [args.seed]
        hrows = [run(FUZZY, cfg["res"], UNKNOWNS[4], opt,
                     budget * (3 if opt == "adam" else 1), cfg, seed=sd, label="fuzzy")
                 for sd in seeds for opt in ["lm"] + (["adam"] if args.adam else [])]
        if not args.quick:
            write_parts({"headline": headline_markdown(hrows, budget, args.clock, info,
                                                       load0, time.perf_counter() - t0)})
            print(f"wrote {common.RESULTS}")
        return
    if args.floor:
        cfg = dict(QUICK if args.quick else FULL)
        for part in args.floor.split(","):
            spec, res = (FUR, cfg["fur_res"]) if part == "fur" else (FIRE, cfg["fire_res"])
            print("\n".join([f"### {part}", ""] + floor_table(
                spec, res, cfg, renders=4 if args.quick else 16,
                spp=4 if args.quick else 32)), flush=True)
        return
    if args.variance:
        print(variance_markdown(derivative_variance(seeds=3 if args.quick else 12,
                                                    res=12 if args.quick else 48),
                                3 if args.quick else 12, 12 if args.quick else 48))
        return
    parts = set(args.parts.split(","))
    unknown = sorted(parts - PARTS)
    if unknown:
        gone = {p: REMOVED[p] for p in unknown if p in REMOVED}
        ap.error(f"--parts: unknown part(s) {', '.join(unknown)} (the parts: "
                 f"{', '.join(sorted(PARTS))})"
                 + "".join(f"; {p} was removed: {why}" for p, why in gone.items()))
    cfg = dict(QUICK if args.quick else FULL)
    cfg.update({k: getattr(args, k) for k in ("fur_budget", "fire_budget")
                if getattr(args, k) is not None})
    info = common.machine_info()
    t0 = time.perf_counter()
    out, rows = {}, []
    if "profile" in parts:
        t1 = time.perf_counter()
        text, _ = profile(cfg)
        out["profile"] = text + "\n" + run_note(info, time.perf_counter() - t1, "Run")
    if "costs" in parts:
        cost = costs(cfg)
        out["costs"] = costs_markdown(cfg, cost)
    if "compile" in parts:
        t1 = time.perf_counter()
        crows = compile_costs(cfg)
        out["compile"] = compile_markdown(cfg, crows, info, time.perf_counter() - t1)
    if "fuzzy" in parts:
        fuzzy = []
        for n in (1, 2, 4, 6):
            for opt, b in zip(("lm", "adam"), cfg["budget"][n]):
                if b is None:
                    continue
                fuzzy.append(run(FUZZY, cfg["res"], UNKNOWNS[n], opt, b, cfg,
                                 label="fuzzy"))
                fuzzy[-1]["film"] = f"{cfg['res']}²"
        rows += fuzzy
        out["fuzzy"] = "\n".join(rows_markdown(fuzzy, "### Fuzzy noisy ball, 1–6 unknowns")
                                 + ratio_lines(fuzzy)
                                 + [run_note(info, time.perf_counter() - t0, "Run")])
    if "adam" in parts:
        arows, lrs = [], (0.05, 0.1)
        best_lr = lrs[0]
        for n in (1, 2, 4):
            b_lm, b_adam = cfg["budget"][n]
            b_adam = cfg.get("adam_budget", {}).get(n, b_adam)
            if not args.adam_only:
                arows.append(run(FUZZY, cfg["res"], UNKNOWNS[n], "lm", b_lm, cfg,
                                 label="fuzzy"))
            # Adam's step size: all of lrs on one unknown, the best (earliest under
            # 2 %, else the smallest final error) for the others
            for lr in (lrs if n == 1 else (best_lr,)):
                arows.append(run(FUZZY, cfg["res"], UNKNOWNS[n], "adam", b_adam, cfg,
                                 label="fuzzy", lr=lr,
                                 iterations=cfg.get("adam_iterations", {}).get(n, 400)))
                arows[-1]["optimizer"] = "adam"
                arows[-1]["lr"] = lr
            if n == 1:
                tried = [r for r in arows if r["optimizer"] == "adam"]
                best = min(tried, key=lambda r: (r["t2_cpu"] != r["t2_cpu"],
                                                 r["t2_cpu"] if r["t2_cpu"] == r["t2_cpu"]
                                                 else r["worst"]))
                best_lr = best["lr"]
        for r in arows:
            r["film"] = f"{cfg['res']}²"
            if r["optimizer"] == "adam":
                r["message"] = f"lr {r['lr']:g}; " + r["message"]
        chosen = [r for r in arows if r["optimizer"] == "lm" or r["lr"] == best_lr]
        out["adam"] = "\n".join(rows_markdown(
            arows, "### LM against Adam: time to 2 % in process CPU seconds")
            + [f"Adam: Dr.Jit's Adam at 4 spp, a new seed every step, the same L2 loss, "
               f"cosine step size from lr down to 0.1·lr over its budget (the budget's "
               f"fraction drives the schedule) and the mean of the last quarter's "
               f"iterates; lr tried {', '.join(map(str, lrs))} on one unknown, the best "
               f"({best_lr:g}) used for 2 and 4.  LM: `fit({lm_options()})`, "
               "otherwise the defaults (error bars included in its time)"
               + (" — not in this run (`--adam-only`): LM's rows are in the other "
                  "parts" if args.adam_only else "") + ".", ""]
            + ratio_lines(chosen) + [run_note(info, time.perf_counter() - t0, "Run")])
    for nv in ((2, 4) if "versus" in parts else ()):
        if str(nv) not in args.versus.split(","):
            continue
        seeds = [int(x) for x in (args.seeds or "1,2,3").split(",")]
        steps = [int(x) for x in args.adam_steps.split(",")]
        out[f"versus{nv}"] = versus_markdown(cfg, nv, seeds, steps, args.adam_lr, info,
                                             t0)
    lm_kw = {k: v for k, v in (("jacobian_spp", args.jacobian_spp),
                               ("max_spp", args.max_spp)) if v is not None}
    if "views" in parts:
        vrows = []
        for nv in (int(v) for v in args.views.split(",")):
            spec = dict(FUZZY, file=views_file(nv)) if nv > 1 else FUZZY
            b = args.views_budget or cfg["views_budget"].get(nv, 240)
            vrows.append(run(spec, cfg["res"], UNKNOWNS[6], "lm", b, cfg, label="fuzzy",
                             **lm_kw))
            vrows[-1]["film"] = f"{cfg['res']}²"
            vrows[-1]["budget"] = b
            vrows[-1]["message"] = _kw_note(lm_kw) + vrows[-1]["message"]
        rows += vrows
        out["views"] = "\n".join(rows_markdown(
            vrows, "### Six unknowns: one view against three (one target per sensor)")
            + [f"Views: camera origins {'; '.join(VIEWS)} looking at the ball's centre "
               "(`views_file()`), same lights.",
               "", run_note(info, time.perf_counter() - t0, "Run")])
    for spec, res, budget, label, part in (
            (FUR, cfg["fur_res"], cfg["fur_budget"], "fur ball", "fur"),
            (FIRE, cfg["fire_res"], cfg["fire_budget"], "fireball", "fire")):
        if part not in parts:
            continue
        prow = []
        counts = getattr(args, f"{part}_unknowns")
        counts = sorted(spec["rows"]) if counts is None else \
            [int(c) for c in counts.split(",")]
        for n in counts:
            if n not in spec["rows"]:
                ap.error(f"--{part}-unknowns: {n} is not one of {sorted(spec['rows'])}")
            b = budget[n] if isinstance(budget, dict) else budget
            for opt in args.optimizers.split(","):
                prow.append(run(spec, res, spec["rows"][n], opt, b, cfg, label=label,
                                **(lm_kw if opt != "adam" else {})))
                if opt != "adam":
                    prow[-1]["message"] = _kw_note(lm_kw) + prow[-1]["message"]
                prow[-1]["film"] = f"{res}²"
                prow[-1]["budget"] = b
                prow[-1]["target_spp"] = target_spp(spec, cfg)
        rows += prow
        out[part] = "\n".join(rows_markdown(prow, f"### {label}")
                               + [run_note(info, time.perf_counter() - t0, "Run")])
    for part in COVER_PARTS:
        if part in parts:
            t1 = time.perf_counter()
            out[part] = cover_markdown(cfg, coverage(cfg, part), part) + "\n" + run_note(
                info, time.perf_counter() - t1, "Run")
    total = time.perf_counter() - t0
    if parts == {"basin"}:
        brows = basin(cfg)
        text = basin_markdown(cfg, brows, info, time.perf_counter() - t0)
        if args.quick:
            print(text)
            return
        _dump(brows, "basin")
        common.write_section(BASIN_SECTION, text)
        print(f"wrote {common.RESULTS}")
        return
    if parts <= {"grid", "jaccost"}:     # the grid policies: their own section
        its = 2 if args.quick else 6
        grows = grid_fits(cfg, iterations=its) if "grid" in parts else []
        jac = jacobian_costs(cfg, reps=1 if args.quick else 2) if "jaccost" in parts \
            else None
        text = grid_markdown(cfg, grows, jac, info, time.perf_counter() - t0, its)
        if args.quick:
            print(text)
            return
        _dump(dict(rows=grows, jac=jac), "grid")
        common.write_section(GRID_SECTION, text)
        print(f"wrote {common.RESULTS}")
        return
    if parts <= ROW_PARTS:       # the fur/fire rows only: a section per scene
        for part, label in (("fur", "fur ball"), ("fire", "fireball")):
            mine = [r for r in rows if r["scene"] == label]
            if not mine:
                continue
            text = row_section_markdown(cfg, mine, info, total, label)
            if args.quick:
                print(text)
                continue
            _dump(mine, f"rows_{part}")
            common.write_section(f"{ROWS_SECTION}_{part}", text)
            print(f"wrote {common.RESULTS} ({total:.0f} s)")
        return
    if args.quick:
        print("\n\n".join(out.values()))
        return
    if rows and "fuzzy" in parts:
        plot(rows, os.path.join(common.HERE, "fit.png"))
    write_parts(out)
    print(f"wrote {common.RESULTS} ({total:.0f} s)")


if __name__ == "__main__":
    main()
