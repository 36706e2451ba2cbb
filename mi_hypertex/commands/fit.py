"""``mi-hypertex fit``: fit scene parameters to target images (see :mod:`mi_hypertex.fit`).

    mi-hypertex fit SCENE.xml --target IMG.exr [--target ...] --params alpha,perturbation.frequency
        [--optimizer adam|lm|gauss-newton|bfgs] [--iterations N] [--spp N] [--loss l2|l1|multiscale]
        [-D name=value ...] -o FITTED.xml --report fit.json

Target k belongs to the scene's sensor k.  The report (JSON) holds the fitted values,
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
                       "images, with Adam or optimistix (lm, gauss-newton, bfgs).")
    p.add_argument("scene", metavar="SCENE.xml")
    p.add_argument("--target", action="append", required=True, metavar="IMG.exr",
                   help="target image (.exr or .png) for sensor 0, 1, ... in order")
    p.add_argument("--params", required=True, metavar="a,b,...",
                   help="parameters to fit: unambiguous suffixes of mi.traverse keys "
                   "(e.g. alpha,perturbation.frequency; name[i] for one component)")
    p.add_argument("--optimizer", default="adam",
                   choices=("adam", "lm", "gauss-newton", "bfgs"))
    p.add_argument("--iterations", type=positive, default=100,
                   help="Adam steps / the solver's maximum steps (default 100)")
    p.add_argument("--spp", type=positive, default=4, help="samples per pixel per "
                   "render (default 4)")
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


def run(args: argparse.Namespace) -> int:
    from ._args import CLIError
    from ..fit import fit
    from ..fit.xml import write_fitted
    from ..resources import find_scene
    from ..scene import load_file

    from ..atomic import check_output_path
    try:
        args.scene = str(find_scene(args.scene))     # a bundled scene by name, too
    except FileNotFoundError as e:
        raise CLIError(f"scene file {e}") from None
    if args.output and Path(args.output).resolve() == Path(args.scene).resolve():
        raise CLIError("-o must not overwrite the input scene")
    # every output path checked before the fit, not after it (issue 15 §7)
    outputs = [args.output] if args.output else []
    if args.report:
        outputs += [args.report, Path(args.report).with_suffix(".png")]
    for path in outputs:
        check_output_path(path, make_parents=True)
    defaults = dict(args.define)
    scene = load_file(args.scene, defaults)
    result = fit(scene, args.target, args.params, loss=args.loss,
                 optimizer=args.optimizer, iterations=args.iterations, spp=args.spp,
                 integrator=args.integrator, lr=args.lr, seed=args.seed,
                 coarse_to_fine=args.coarse_to_fine, progress=not args.quiet)
    print(f"mi-hypertex fit: {result.optimizer} with {result.integrator}, "
          f"{result.iterations} iterations in {result.seconds:.2f} s, loss "
          f"{result.loss:.4g} ({result.message})")
    for name in result.names:
        print(f"  {name}: {result.start[name]:.6g} -> {result.values[name]:.6g}")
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
        for line in write_fitted(args.scene, args.output, result.values, defaults):
            print(f"  {line}")
        print(f"  wrote {args.output}")
    return 0
