"""Seeded fuzzing of valid parameter sets (issue 15): shared by ``tests/test_fuzz.py``
(a few hundred sets, tiny renders) and ``benchmarks/bench_fuzz.py`` (≥ 1000 sets, counts
into RESULTS.md).

A *structure* fixes the discrete options (projection, profile, noise basis and fractal,
``phi_at``, blend or not, skin or skeleton, deformation, emission kind, majorant grid):
it is loaded once.  Its continuous parameters are then redrawn per *set* and written
through ``mi.traverse`` + ``update()`` (the path timelines and fits take, validated like
the load path), so hundreds of sets cost a handful of compilations.  Each set renders a
4×4 image and evaluates W at random points; :func:`run` counts sets, non-finite images,
W out of range and exceptions by type.  A set may be *refused* only by a named
``ValueError`` of the skin's fold check (a span and alpha whose skin folds): counted
apart, not as a failure.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

NOISES = [None, ("perlin", "fbm"), ("perlin", "turbulence"), ("worley", "none"),
          ("worley", "squared_turbulence")]
EMISSIONS = [None, "constant", "ramp", "blackbody"]


def _noise(rng, kind):
    basis, fractal = kind
    d = {"type": "noise", "basis": basis, "fractal": fractal,
         "octaves": int(rng.integers(1, 5))}
    if basis == "worley":
        d["worley_feature"] = str(rng.choice(["f1", "f2_minus_f1"]))
    return d


def _object(rng, projection, noise, centre=(0.0, 0.0, 0.0), deformation=False):
    c = [float(x) for x in centre]
    if projection == "skin":
        d = {"type": "hypertexture", "projection": "skin", "span": 0.2,
             "boundary": {"type": "cube", "to_world":
                          mi.ScalarTransform4f().translate(c).scale(0.6)}}
    else:
        skeleton = str(rng.choice(["point", "segment", "two points"]))
        if skeleton == "point":
            spec = "point %g %g %g" % tuple(c)
        elif skeleton == "segment":
            spec = "segment %g %g %g %g %g %g" % (c[0] - 0.3, c[1], c[2], c[0] + 0.3, c[1], c[2])
        else:
            spec = "point %g %g %g; point %g %g %g" % (c[0] - 0.3, c[1], c[2],
                                                       c[0] + 0.3, c[1], c[2])
        d = {"type": "hypertexture", "projection": projection, "skeleton": spec,
             "boundary": {"type": "sphere", "center": c, "radius": 0.8}}
    if noise is not None:
        d["perturbation"] = _noise(rng, noise)
        d["phi_at"] = str(rng.choice(["point", "boundary"]))
    if deformation:
        d["deformation"] = {"type": "particle_deformation", "spacing": 0.35,
                            "stiffness": 30.0, "wind_strength": 1.0,
                            "modulation": str(rng.choice(["none", "exponential"]))}
    return d


def random_structure(rng, grids=(0, 8, 16)) -> dict:
    """A medium dict with random discrete options (continuous ones at defaults);
    ``grids``: the majorant resolutions to draw from (0: the global majorant)."""
    blend = rng.random() < 0.2
    projection = str(rng.choice(["closest", "smooth", "skin"], p=[0.45, 0.3, 0.25]))
    noise = NOISES[int(rng.integers(len(NOISES)))]
    deformation = not blend and rng.random() < 0.2
    emission = EMISSIONS[int(rng.integers(len(EMISSIONS)))]
    if blend:
        medium = {"type": "hypertexture_blend", "pw": 0.5,
                  "m0": _object(rng, projection, noise, (-0.3, 0.0, 0.0)),
                  "m1": _object(rng, "closest", noise, (0.4, 0.1, 0.0))}
    else:
        medium = _object(rng, projection, noise, deformation=deformation)
    medium["profile"] = str(rng.choice(["hard", "linear", "power"]))
    medium["majorant_resolution"] = 0 if blend else int(rng.choice(list(grids)))
    if emission == "constant":
        medium["emission"] = 1.0
    elif emission == "ramp":
        medium["emission_skeleton"], medium["emission_boundary"] = 2.0, 0.5
    elif emission == "blackbody":
        medium["temperature_skeleton"], medium["temperature_boundary"] = 1800.0, 900.0
    return medium


def _loguniform(rng, lo, hi):
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


#: Leaf name of a traverse key → a sampler of valid values.
SAMPLERS = {
    "alpha": lambda r: float(r.uniform(0, 1)),
    "smoothing": lambda r: _loguniform(r, 0.01, 1.0),
    "span": lambda r: float(r.uniform(0.05, 0.3)),
    "density": lambda r: _loguniform(r, 1e-3, 300.0),
    "exponent": lambda r: _loguniform(r, 0.1, 10.0),
    "pw": lambda r: _loguniform(r, 0.05, 5.0),
    "frequency": lambda r: [_loguniform(r, 0.1, 30.0) for _ in range(3)],
    "offset": lambda r: [float(r.uniform(-100, 100)) for _ in range(3)],
    "amplitude": lambda r: float(r.uniform(-3, 3)),
    "lacunarity": lambda r: float(r.uniform(1, 4)),
    "gain": lambda r: float(r.uniform(0.05, 1.0)),
    "emission_scale": lambda r: _loguniform(r, 1e-3, 10.0),
    "temperature_skeleton": lambda r: float(r.uniform(500, 1e4)),
    "temperature_boundary": lambda r: float(r.uniform(500, 1e4)),
    "time": lambda r: float(r.uniform(0, 1.5)),
    "wind_strength": lambda r: float(r.uniform(0, 5)),
}
#: Constant textures: their ``.value`` leaves.
TEXTURES = {"albedo": (0.0, 1.0), "emission": (0.0, 5.0), "emission_skeleton": (0.0, 5.0),
            "emission_boundary": (0.0, 5.0)}


def draw(rng, params, max_density: float = 300.0) -> dict:
    """Random valid values for every continuous parameter of the scene (key → value);
    densities log-uniform in [1e-3, ``max_density``]."""
    out = {}
    for key in params.keys():
        parts = key.split(".")
        leaf = parts[-1]
        if leaf == "value" and len(parts) >= 2 and parts[-2] in TEXTURES:
            lo, hi = TEXTURES[parts[-2]]
            n = dr.width(params[key]) if not dr.is_array_v(params[key]) else \
                len(np.array(params[key]).ravel())
            out[key] = [float(rng.uniform(lo, hi)) for _ in range(max(1, n))]
        elif leaf == "density" and "interior_medium" in key:
            out[key] = _loguniform(rng, 1e-3, max_density)
        elif leaf in SAMPLERS and "interior_medium" in key:
            out[key] = SAMPLERS[leaf](rng)
    return out


def scene_of(medium: dict, res: int = 4, spp: int = 2):
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "hypertexture_volpath", "max_depth": 3},
        "sensor": {"type": "perspective", "fov": 50,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0.4, 4.5],
                                                              target=[0, 0, 0],
                                                              up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "emitter": {"type": "constant", "radiance": 1.0},
        "container": {"type": "sphere", "radius": 3.5, "bsdf": {"type": "null"},
                      "interior": medium},
    })


def _set_value(params, key, value):
    current = params[key]
    if isinstance(value, list) and len(value) > 1:
        params[key] = type(current)(*value) if isinstance(current, mi.Vector3f) else \
            type(current)(value)
    else:
        v = value[0] if isinstance(value, list) else value
        params[key] = type(current)(v)


@dataclass
class Counts:
    structures: int = 0
    sets: int = 0
    non_finite_images: int = 0
    w_out_of_range: int = 0
    kinds: Counter = field(default_factory=Counter)        # structures by projection
    refused: Counter = field(default_factory=Counter)      # named, expected refusals
    exceptions: Counter = field(default_factory=Counter)    # type name → count
    failures: list = field(default_factory=list)            # (structure, values, what)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not (self.non_finite_images or self.w_out_of_range or self.exceptions)


def kind_of(medium: dict) -> str:
    """A structure's projection (or 'blend'), '+ deformation' where it has one."""
    if medium["type"] == "hypertexture_blend":
        return "blend"
    return medium["projection"] + (" + deformation" if "deformation" in medium else "")


def _w_in_range(medium, rng, skin: bool, n: int = 256) -> bool:
    lo, hi = medium.bbox_arrays
    pts = rng.uniform(lo, hi, size=(n, 3)).astype(np.float32)
    p = mi.Point3f(*(np.ascontiguousarray(pts[:, k]) for k in range(3)))
    w = np.array(medium.field.eval(p).w, dtype=np.float64)
    lower = -1.0 - 1e-4 if skin else -np.inf
    return bool(np.all(np.isfinite(w)) and np.all(w <= 1.0 + 1e-4) and np.all(w >= lower))


def run(seed: int, structures: int, sets_per_structure: int, res: int = 4,
        spp: int = 2, grids=(0, 8, 16), w_every: int = 1,
        max_density: float = 300.0) -> Counts:
    """Fuzz ``structures`` random structures × ``sets_per_structure`` parameter sets
    (blends track with the global majorant: their W⁺ grid costs seconds per set); W is
    checked at random points on every ``w_every``-th set."""
    rng = np.random.default_rng(seed)
    counts = Counts()
    t0 = time.perf_counter()
    for _ in range(structures):
        medium_dict = random_structure(rng, grids)
        counts.structures += 1
        counts.kinds[kind_of(medium_dict)] += 1
        try:
            scene = scene_of(medium_dict, res, spp)
        except Exception as e:                       # noqa: BLE001 - counted
            counts.exceptions[type(e).__name__] += 1
            counts.failures.append((medium_dict, None, f"load: {e}"[:400]))
            continue
        medium = scene.shapes()[0].interior_medium()
        skin = medium_dict.get("projection") == "skin"
        params = mi.traverse(scene)
        for k in range(sets_per_structure):
            values = draw(rng, params, max_density)
            counts.sets += 1
            try:
                for key, value in values.items():
                    _set_value(params, key, value)
                params.update()
                img = np.array(mi.render(scene, seed=int(rng.integers(1 << 31))))
                if not np.all(np.isfinite(img)):
                    counts.non_finite_images += 1
                    counts.failures.append((medium_dict, values, "non-finite image"))
                if k % w_every == 0 and not _w_in_range(medium, rng, skin):
                    counts.w_out_of_range += 1
                    counts.failures.append((medium_dict, values, "W out of range"))
            except ValueError as e:
                if skin and ("span" in str(e) or "fold" in str(e) or "overlap" in str(e)):
                    counts.refused["skin fold check"] += 1
                else:
                    counts.exceptions[type(e).__name__] += 1
                    counts.failures.append((medium_dict, values, str(e)[:400]))
                params = mi.traverse(scene)          # leave the failed state behind
                scene = scene_of(medium_dict, res, spp)
                medium = scene.shapes()[0].interior_medium()
                params = mi.traverse(scene)
            except Exception as e:                   # noqa: BLE001 - counted
                counts.exceptions[type(e).__name__] += 1
                counts.failures.append((medium_dict, values, f"{type(e).__name__}: {e}"[:400]))
    counts.seconds = time.perf_counter() - t0
    return counts
