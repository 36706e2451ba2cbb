"""A contact sheet of what the parameters do: one small render per value, the rest of the
hypertexture fixed (a unit sphere H around a point skeleton, Perlin fBm, α = 0.8, linear
profile, Φ at the point), lit by an environment and a sun.

    python examples/contact_sheet.py [--res 96] [--spp 32] [-o docs/contact_sheet.png]

Rows: noise basis × fractal (Perlin, Worley); α; profile; phi_at; projection (closest and
smooth on an L-shaped two-segment skeleton in a box, unperturbed, σt concentrated near
the skeleton; a texel skin over a torus).  About a
minute on two cores at the defaults; needs matplotlib (the `bench` extra) for the labels.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def medium(**kw):
    noise = {"type": "noise", "basis": kw.pop("basis", "perlin"),
             "fractal": kw.pop("fractal", "fbm"), "frequency": kw.pop("frequency", 2.0),
             "octaves": 4, "seed": 3}
    d = {"type": "hypertexture", "boundary": {"type": "sphere"}, "skeleton": "point 0 0 0",
         "perturbation": noise, "alpha": 0.8, "density": 15.0,
         "albedo": {"type": "rgb", "value": [0.85, 0.75, 0.6]}}
    d.update(kw)
    return d


def scene(med, res, spp, half=1.9):
    import mitsuba as mi
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "volpath", "max_depth": 8},
        "sensor": {"type": "orthographic",
                   "to_world": mi.ScalarTransform4f().look_at(origin=[2.5, 2.0, 5.0],
                                                              target=[0, 0, 0], up=[0, 1, 0])
                   @ mi.ScalarTransform4f().scale([half, half, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.35}},
        "sun": {"type": "directional", "direction": [-1.0, -1.5, -0.7],
                "irradiance": {"type": "rgb", "value": 2.5}},
        "box": {"type": "cube", "to_world": mi.ScalarTransform4f().scale(2.4),
                "bsdf": {"type": "null"}, "interior": med}})


L_SKELETON = "segment -0.5 -0.5 0 0.5 -0.5 0; segment -0.5 -0.5 0 -0.5 0.5 0"


def tiles():
    rows = []
    for basis in ("perlin", "worley"):
        rows.append([(f"{basis} · {f}", medium(basis=basis, fractal=f, alpha=1.0,
                                                frequency=2.0 if basis == "perlin" else 3.0))
                     for f in ("none", "fbm", "turbulence", "squared_turbulence")])
    rows.append([(f"α = {a}", medium(alpha=a)) for a in (0.0, 0.3, 0.6, 1.0)])
    rows.append([("profile hard", medium(profile="hard")),
                 ("profile linear", medium(profile="linear")),
                 ("power, exponent 3", medium(profile="power", exponent=3.0)),
                 ("phi_at boundary", medium(basis="worley", fractal="none", frequency=10.0,
                                            phi_at="boundary", alpha=0.9))])
    # projection: no perturbation, a power profile concentrating σt near the skeleton, so
    # the W level sets (sharp at the L's corner with closest, rounded with smooth) show
    cube = {"type": "cube", "to_world": _scale(0.9)}
    inner = dict(boundary=cube, skeleton=L_SKELETON, profile="power", exponent=4.0,
                 density=60.0, alpha=0.0)
    rows.append([("closest (L skeleton)", _unperturbed(medium(**inner))),
                 ("smooth (L skeleton)", _unperturbed(medium(projection="smooth",
                                                             smoothing=0.6, **inner))),
                 ("skin (torus, span 0.25)",
                  {k: v for k, v in medium(projection="skin", span=0.25, alpha=1.0,
                                           fractal="turbulence", frequency=5.0,
                                           density=15.0,
                                           boundary={"type": "ply", "filename": str(
                                               ROOT / "scenes" / "meshes" / "torus.ply")}
                                           ).items() if k != "skeleton"}),
                 ("phi_at point", medium(basis="worley", fractal="none", frequency=10.0,
                                         alpha=0.9))])
    return rows


def _unperturbed(d):
    return {k: v for k, v in d.items() if k != "perturbation"}


def _scale(s):
    import mitsuba as mi
    return mi.ScalarTransform4f().scale(s)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=96)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("-o", "--output", default=str(ROOT / "docs" / "contact_sheet.png"))
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    import mitsuba as mi
    import mi_hypertex
    mi_hypertex.ensure_started()
    from mi_hypertex.images import to_srgb8
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = time.perf_counter()
    grid = tiles()
    fig, axes = plt.subplots(len(grid), 4, figsize=(8, 2.1 * len(grid)), dpi=100)
    for r, row in enumerate(grid):
        for c, (label, med) in enumerate(row):
            img = np.array(mi.render(scene(med, args.res, args.spp), seed=r * 4 + c))[..., :3]
            ax = axes[r, c]
            ax.imshow(to_srgb8(img), interpolation="nearest")
            ax.set_title(label, fontsize=8)
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(args.output)
    print(f"wrote {args.output} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
