"""``mi-hypertex fit``: fit scene parameters to target images (see :mod:`mi_hypertex.fit`).

    mi-hypertex fit SCENE.xml [SCENE2.xml ...] --target IMG.exr [--target ...] --params alpha,density
        [--optimizer lm|gauss-newton|adam|bfgs|optx-lm|optx-gauss-newton] [--iterations N]
        [--spp N] [--max-spp N] [--jacobian-spp N] [--time-budget SECONDS] [--starts K [--ray]]
        [--error-pairs K] [--error-spp N] [--pairs-step] [--no-end-polish]
        [--film-levels K] [--loss l2|l1|multiscale] [-D name=value ...] -o FITTED.xml
        --report fit.json

Target k belongs to sensor k of the scenes taken in order (scene 1's sensors, then
scene 2's …).  The report (JSON) holds the fitted values with their standard errors,
the loss, iterations, wall time and the curve; a plot of the curve is written beside it
(``fit.png``).  FITTED.xml is the scene with the fitted values written in
(:mod:`mi_hypertex.fit.xml` states the rule).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub, common):
    from ._args import add_define, positive
    p = sub.add_parser("fit", parents=[common], help="fit parameters to target images",
                       description="Fit continuous scene parameters (alpha, noise "
                       "frequency/offset/amplitude, density, albedo, ...) to target "
                       "images, with standard errors: Levenberg-Marquardt or Gauss-Newton "
                       "on unbiased normal equations (lm, gauss-newton), Dr.Jit's Adam, "
                       "or optimistix (bfgs, optx-lm, optx-gauss-newton).")
    p.add_argument("scene", metavar="SCENE.xml", nargs="+",
                   help="scene file(s); several are fitted together (shared parameters)")
    p.add_argument("--target", action="append", required=True, metavar="IMG.exr",
                   help="target image (.exr or .png) for each sensor, in order (scene "
                   "1's sensors, then scene 2's, ...)")
    p.add_argument("--params", required=True, metavar="a,b,...",
                   help="parameters to fit: a mi.traverse key or a unique dot-aligned "
                   "suffix, '.value' optional (alpha, albedo, perturbation.frequency; "
                   "name[i] for one component)")
    p.add_argument("--optimizer", default="lm",
                   choices=("lm", "gauss-newton", "adam", "bfgs", "optx-lm",
                            "optx-gauss-newton"),
                   help="lm (default) / gauss-newton: unbiased normal equations from "
                   "independent renders, spp schedule, error bars; adam; optimistix's "
                   "bfgs and fixed-seed optx-lm / optx-gauss-newton")
    p.add_argument("--iterations", type=positive, default=None,
                   help="most iterations (default 30 for lm/gn, 100 for adam, 20 for "
                   "optimistix)")
    p.add_argument("--spp", type=positive, default=4, help="samples per pixel per "
                   "render at the start (default 4)")
    p.add_argument("--max-spp", type=positive, default=None, help="lm/gn raise the spp "
                   "up to this as they reach the noise floor (default: chosen from one "
                   "pair's measured noise at the start, 16, 64 or 256 x --spp, so that "
                   "the predicted standard errors fall below 1 %% of the values)")
    p.add_argument("--jacobian-spp", type=positive, default=None, metavar="N",
                   help="lm/gn render the Jacobians at no more than N spp while the "
                   "residuals follow the spp schedule up to --max-spp (default: chosen "
                   "from the Jacobians' measured noise R = sum Var(J) / sum mean(J)^2 at the "
                   "start, a cap where R is small; N >= --max-spp: both alike)")
    p.add_argument("--time-budget", type=float, default=None, metavar="SECONDS",
                   help="wall-time budget: lm/gn start no iteration (or error bars) "
                   "predicted to end past it and spend what is left on the end polish; "
                   "the other optimisers stop after the step that passes it")
    p.add_argument("--error-pairs", type=_pairs, default=4, metavar="K",
                   help="error bars from K independent pairs of Jacobians at the result "
                   "(default 4; 0: none, lm/gn then report their last step's estimate); "
                   "their cost is printed")
    p.add_argument("--error-spp", type=positive, default=None, metavar="N",
                   help="spp of each of those renders (default: the final spp / K, at "
                   "least 4: the cost of one more iteration)")
    p.add_argument("--pairs-step", "--polish", dest="pairs_step", action="store_true",
                   help="let the result take the error-bar pairs' mean Gauss-Newton step "
                   "(off by default; --polish is its old name)")
    p.add_argument("--no-end-polish", dest="end_polish", action="store_false",
                   help="lm/gn: do not spend the time a budget stop (or an imprecise "
                   "noise floor) leaves on residual renders and chord steps with the "
                   "last Jacobian held (on by default)")
    p.add_argument("--starts", type=positive, default=1, metavar="K",
                   help="K starting points (the given one and K-1 spread about it); "
                   "the best is kept, all are reported")
    p.add_argument("--spread", type=float, default=0.3, help="relative spread of the "
                   "extra starts (default 0.3)")
    p.add_argument("--ray", action="store_true", help="run the starts in parallel on Ray")
    p.add_argument("--film-levels", type=positive, default=1, metavar="K",
                   help="coarse-to-fine over film resolution: K stages, each at twice "
                   "the previous resolution, the last at the film's")
    p.add_argument("--loss", default="l2", choices=("l2", "l1", "multiscale"))
    p.add_argument("--lr", type=float, default=0.05, help="Adam step size in the "
                   "unconstrained coordinates (default 0.05)")
    p.add_argument("--coarse-to-fine", type=positive, default=1, metavar="K",
                   help="K stages from the coarsest multiscale level to full resolution")
    p.add_argument("--integrator", help="integrator plugin to fit with (default: the "
                   "scene's when differentiable, else hypertexture_volpath/prbvolpath for "
                   "media, prb for surfaces)")
    p.add_argument("--seed", type=int, default=1, help="seed (fixed for lm/gn/bfgs)")
    add_define(p)
    p.add_argument("-o", "--output", metavar="FITTED.xml",
                   help="write the scene with the fitted values")
    p.add_argument("--report", metavar="fit.json", help="write the report (and a plot "
                   "beside it)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def _pairs(text: str) -> int:
    """0 (no error bars) or a number of pairs >= 2."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value != 0 and not 2 <= value <= 64:
        raise argparse.ArgumentTypeError(f"--error-pairs: expected 0 or 2..64, got '{text}'")
    return value


def run(args: argparse.Namespace) -> int:
    from ._args import CLIError
    from ..fit.xml import write_fitted
    from ..resources import find_scene
    from ..scene import load_file

    from ..atomic import check_output_path
    from ..fit.strategies import fit_strategies
    if not args.end_polish and args.optimizer not in ("lm", "gauss-newton"):
        raise CLIError(f"--no-end-polish applies to lm and gauss-newton only (the end "
                       f"polish is theirs), not to --optimizer {args.optimizer}")
    try:
        args.scene = [str(find_scene(s)) for s in args.scene]   # bundled scenes by name
    except FileNotFoundError as e:
        raise CLIError(f"scene file {e}") from None
    if args.output and any(Path(args.output).resolve() == Path(s).resolve()
                           for s in args.scene):
        raise CLIError("-o must not overwrite the input scene")
    # every output path checked before the fit, not after it (issue 15 §7)
    outputs = [args.output] if args.output else []
    if args.report:
        outputs += [args.report, Path(args.report).with_suffix(".png")]
    for path in outputs:
        check_output_path(path, make_parents=True)
    defaults = dict(args.define)
    scenes = [load_file(path, defaults) for path in args.scene]
    if args.output:      # a placement (to_world.translate …) has no XML value to rewrite
        import mitsuba as mi
        from ..fit.params import resolve
        moved = [u.name for u in resolve(mi.traverse(scenes[0]), args.params)
                 if u.placement is not None]
        if moved:
            raise CLIError(f"-o cannot write the placement unknowns {', '.join(moved)} "
                           "into the XML (a to_world may be built from several elements); "
                           "drop -o and read them from the printed table or --report")
    if len(scenes) == 1:
        scene, targets = scenes[0], args.target
    else:
        counts = [len(s.sensors()) for s in scenes]
        if sum(counts) != len(args.target):
            raise CLIError(f"{sum(counts)} sensors in the scenes but {len(args.target)} "
                           "--target images; give one per sensor, in order")
        scene, targets, at = scenes, [], 0
        for c in counts:
            targets.append(args.target[at:at + c])
            at += c
    result = fit_strategies(
        scene, targets, args.params, starts=args.starts, spread=args.spread,
        ray=args.ray, film_levels=args.film_levels,
        reload=(lambda: [load_file(p, defaults) for p in args.scene]),
        loss=args.loss, optimizer=args.optimizer, iterations=args.iterations,
        spp=args.spp, max_spp=args.max_spp, time_budget=args.time_budget,
        jacobian_spp=args.jacobian_spp, integrator=args.integrator, lr=args.lr, seed=args.seed,
        coarse_to_fine=args.coarse_to_fine, progress=not args.quiet,
        error_bars=args.error_pairs if args.error_pairs else False,
        error_spp=args.error_spp, pairs_step=args.pairs_step, end_polish=args.end_polish)
    print(f"mi-hypertex fit: {result.optimizer} with {result.integrator}, "
          f"{result.iterations} iterations in {result.seconds:.2f} s, loss "
          f"{result.loss:.4g} ({result.message})")
    for line in result.table():
        print(f"  {line}")
    cost = result.error_cost
    if cost.get("own"):
        print(f"  error bars: the last iteration's own {cost['pairs']} independent "
              f"sub-pairs of Jacobians at {cost['spp']} spp (no renders after the fit)")
    elif cost:
        print(f"  error bars: {cost['pairs']} independent pairs of Jacobians at "
              f"{cost['spp']} spp at the result ({cost['jacobians']} Jacobians, "
              f"{cost['seconds']:.1f} s wall, {cost['cpu_seconds']:.1f} s CPU"
              + ("; the result takes their mean step)" if cost.get("polished") else ")"))
    for item in result.identifiability:
        print(f"  identifiability [{item.get('stage', '')}]: {item['message']}")
    for k, other in enumerate(result.starts):
        print(f"  start {k}: loss {other['loss']:.4g} " + ", ".join(
            f"{result.short_names.get(n, n)}={v:.4g}" for n, v in other["values"].items())
            + (" (kept)" if other.get("kept") else ""))
    if args.report:
        report = Path(args.report)
        report.parent.mkdir(parents=True, exist_ok=True)
        result.to_json(report)
        try:
            result.plot(report.with_suffix(".png"))
            print(f"  wrote {report} and {report.with_suffix('.png')}")
        except ImportError:
            print(f"  wrote {report} (no plot: matplotlib is not installed)")
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        if len(args.scene) > 1:
            print("  note: -o writes the fitted values into the first scene file only")
        for line in write_fitted(args.scene[0], args.output, result.values, defaults):
            print(f"  {line}")
        print(f"  wrote {args.output}")
    return 0
