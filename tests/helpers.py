"""Shared scene builders, meshes, statistics and oracles for the tests: test modules
import from here, never from each other."""

from __future__ import annotations

import itertools
import os

import drjit as dr
import mitsuba as mi
import numpy as np
import trimesh

#: Our path tracer.
VOLPATH = "hypertexture_volpath"

_FRESH = itertools.count()


def fresh_rng() -> np.random.Generator:
    """A generator of values no earlier run used (seeded by the run's fresh seed, see
    conftest.py, and a per-call counter: reproducible with MI_HYPERTEX_FRESH_SEED)."""
    seed = int(os.environ.get("MI_HYPERTEX_FRESH_SEED", "0"))
    return np.random.default_rng([seed, next(_FRESH)])


def ortho_scene(medium: dict, *, res=32, spp=64, half_width=1.6, integrator="volpath",
                container=None, max_depth=64, emitter=1.0, seed_sampler="independent"):
    """An orthographic camera looking down -z at a medium in a cube container, lit by a
    constant environment: each pixel sees exp(-τ) of its straight line when albedo = 0."""
    container = container or {"type": "cube",
                              "to_world": mi.ScalarTransform4f().scale(half_width)}
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": integrator, "max_depth": max_depth},
        "sensor": {
            "type": "orthographic",
            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0],
                                                       up=[0, 1, 0])
            @ mi.ScalarTransform4f().scale([half_width, half_width, 1]),
            "film": {"type": "hdrfilm", "width": res, "height": res,
                     "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            "sampler": {"type": seed_sampler, "sample_count": spp},
        },
        "emitter": {"type": "constant", "radiance": {"type": "rgb", "value": emitter}},
        "container": {**container, "bsdf": {"type": "null"}, "interior": medium},
    })


def pixel_impact(res: int, half_width: float, sub: int = 4) -> np.ndarray:
    """Impact parameters b = sqrt(x² + y²) of sub×sub sub-pixel rays per pixel,
    shape (res, res, sub*sub), matching ``ortho_scene``'s film."""
    edges = (np.arange(res * sub) + 0.5) / (res * sub)
    x = (edges * 2 - 1) * half_width
    xx, yy = np.meshgrid(x, x[::-1])
    b = np.sqrt(xx ** 2 + yy ** 2)
    return b.reshape(res, sub, res, sub).transpose(0, 2, 1, 3).reshape(res, res, sub * sub)


def render(scene, spp=None, seed=0, params=None):
    img = mi.render(scene, params, spp=spp or 0, seed=seed)
    return np.array(img)[..., :3]


def renders(scene, n: int, spp=None):
    """n independent renders (different seeds), shape (n, H, W, 3)."""
    return np.stack([render(scene, spp, seed=i) for i in range(n)])


#: Seed offset between the two sides of a two-sample test: side k renders with seeds
#: k·SIDE + i, so the samples compared are independent (the z-tests assume it).
SIDE = 1 << 20


def seeds(scene, n: int, spp=None, side: int = 0) -> np.ndarray:
    """n renders (n, H, W, 3) with the seeds side·SIDE + 0 … n − 1: give the two sides of
    a comparison different ``side`` values, so their noise is independent."""
    return np.stack([np.array(mi.render(scene, spp=spp or 0, seed=side * SIDE + i))[..., :3]
                     for i in range(n)])


def block_z(a, b_mean=None, block=4, b=None) -> np.ndarray:
    """z-scores of block means of the renders ``a`` (n, H, W, 3) against a reference (a
    closed form ``b_mean`` or independent renders ``b``), standard errors from the
    seeds.  Blocks with no information (zero spread on both sides and equal means, e.g.
    empty background) are NaN, not 0: they would dilute the mean z²; a difference with
    zero spread is ±inf (a deterministic disagreement fails)."""
    def stats(x):
        m = np.stack([block_means(i, block) for i in x])
        return m.mean(0), m.std(0, ddof=1) / np.sqrt(len(x))
    ma, sa = stats(a)
    if b is not None:
        mb, sb = stats(b)
    else:
        mb, sb = block_means(np.asarray(b_mean, dtype=np.float64), block), 0.0
    se = np.sqrt(sa ** 2 + sb ** 2) + np.zeros_like(ma)
    diff = ma - mb
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(se > 0, diff / np.where(se > 0, se, 1.0),
                     np.where(np.abs(diff) <= 1e-7 * (np.abs(mb) + 1e-30), np.nan,
                              np.sign(diff) * np.inf))
    return z


def check_z(z, max_z=7.0, mean_sq=None, min_blocks=8, dof=5):
    """Block z-scores with standard errors from n = dof + 1 ≥ 6 seeds per side (t with
    ≥ dof degrees of freedom; |t₅| > 7 has probability < 0.1 % per block).  Uninformative
    blocks (NaN) are left out and at least ``min_blocks`` must remain (a power guard: a
    comparison of empty images proves nothing).  The mean z² must stay below
    E[t²] + 4·sd of its mean over the blocks (E[t²] = ν/(ν−2), E[t⁴] = 3ν²/((ν−2)(ν−4));
    the 3 channels of a block count as one, they share their paths) unless ``mean_sq``
    is given."""
    z = np.asarray(z, dtype=np.float64).ravel()
    z = z[~np.isnan(z)]
    assert z.size >= min_blocks, f"only {z.size} informative blocks (need {min_blocks})"
    assert np.max(np.abs(z)) < max_z, f"max |z| = {np.max(np.abs(z)):.2f}"
    if mean_sq is None:
        nu = float(dof)
        assert nu > 4, "check_z needs dof > 4 (at least 6 seeds per side)"
        e2 = nu / (nu - 2)
        var = 3 * nu * nu / ((nu - 2) * (nu - 4)) - e2 * e2
        mean_sq = e2 + 4 * np.sqrt(var / max(1.0, z.size / 3))
    assert np.mean(z ** 2) < mean_sq, f"mean z² = {np.mean(z ** 2):.2f} (limit {mean_sq:.2f})"


def assert_mean_agrees(a, expected=None, b=None, z=4.0, rel=0.02, power=0.3):
    """Mean of the estimates ``a`` against ``expected`` (exact) or independent
    estimates ``b``: |Δ| < z·se + rel·|scale|, with the power guard se ≤ power·|scale|
    (the test must be able to see an error of 1/power times its noise, e.g. a wrong
    sign or a factor of 2).  Returns (Δ, se)."""
    a = np.asarray(a, dtype=np.float64)
    ma, va = a.mean(), a.var(ddof=1) / a.size
    if b is not None:
        b = np.asarray(b, dtype=np.float64)
        mb, vb = b.mean(), b.var(ddof=1) / b.size
        scale = max(abs(ma), abs(mb))
    else:
        mb, vb, scale = float(expected), 0.0, abs(float(expected))
    se = float(np.sqrt(va + vb))
    assert se <= power * scale, (f"power guard: se {se:.3g} is not small against the "
                                 f"expected value {scale:.3g}; take more samples")
    assert abs(ma - mb) < z * se + rel * scale, (ma, mb, se)
    return ma - mb, se


def z_score(a: np.ndarray, b_mean: float, a_std_err: float) -> float:
    return float((np.mean(a) - b_mean) / max(a_std_err, 1e-12))


def block_means(img: np.ndarray, block: int) -> np.ndarray:
    """Mean over block×block tiles (H, W, ...) → (H/block, W/block, ...)."""
    h, w = img.shape[:2]
    t = img[: h - h % block, : w - w % block]
    return t.reshape(h // block, block, w // block, block, *img.shape[2:]).mean(axis=(1, 3))


def sphere_medium(**kw) -> dict:
    """A hypertexture on the unit sphere with a point skeleton at its centre."""
    d = {"type": "hypertexture", "boundary": {"type": "sphere"}, "skeleton": "point 0 0 0"}
    d.update(kw)
    return d


def points(a) -> "mi.Point3f":
    a = np.asarray(a, dtype=np.float32).reshape(-1, 3)
    return mi.Point3f(*(np.ascontiguousarray(a[:, k]) for k in range(3)))


def linear_ball_depth(b, rho, density):
    """Optical depth of the linear-profile ball σt = density·(1 − r/ρ), r < ρ, along a line
    at impact parameter b:  τ = density·[h − (b²/ρ)·ln((h + ρ)/b)],  h = sqrt(ρ² − b²)."""
    b = np.asarray(b, dtype=np.float64)
    h = np.sqrt(np.maximum(rho * rho - b * b, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        log = np.where(b > 1e-12, np.log((h + rho) / np.maximum(b, 1e-300)), 0.0)
    return np.where(b < rho, density * (h - b * b / rho * log), 0.0)


def brute_force_displacement(p: np.ndarray, positions: np.ndarray,
                             displacements: np.ndarray, radius: float) -> np.ndarray:
    """Ω⁻¹(p) − p of :mod:`mi_hypertex.deform.inverse` (the kernel-weighted mean
    displacement of the particles within ``radius``) over *all* particles in numpy,
    float64: the oracle of the grid query."""
    from mi_hypertex.deform.inverse import R_FLOOR
    p = np.asarray(p, np.float64)[:, None, :]
    r = np.linalg.norm(p - np.asarray(positions, np.float64)[None], axis=-1)
    rr = np.maximum(r, R_FLOOR * radius)
    k = (np.maximum(radius - r, 0.0) / (radius * rr)) ** 2
    sw = k.sum(axis=1)
    mean = (k @ np.asarray(displacements, np.float64)) / np.where(sw > 0, sw, 1.0)[:, None]
    t = np.clip(sw * radius * radius, 0.0, 1.0)
    return mean * (t * t * (3 - 2 * t))[:, None]


# -------------------------------------- statistics over seeds and derivatives of renders
def grad_backward(scene, key, seed, spp):
    """d mean(image)/d key by render_backward with a uniform adjoint image."""
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    film = scene.sensors()[0].film()
    size = film.crop_size()
    grad_in = dr.full(mi.TensorXf, 1.0 / (size[0] * size[1] * 3), (size[1], size[0], 3))
    scene.integrator().render_backward(scene, params, grad_in, seed=seed, spp=spp)
    g = float(np.array(dr.grad(params[key])).ravel()[0])
    dr.disable_grad(params[key])
    params.update()
    return g


def forward_image(scene, key, seed, spp) -> np.ndarray:
    """∂image/∂key by render_forward (Mitsuba's own test pattern: the parameter is
    value + θ and θ's unit tangent is pushed into it before rendering)."""
    params = mi.traverse(scene)
    value = type(params[key])(params[key])
    theta = mi.Float(0.0)
    dr.enable_grad(theta)
    params[key] = value + theta
    params.update()
    dr.forward(theta, dr.ADFlag.ClearEdges)
    g = np.array(scene.integrator().render_forward(scene, params, seed=seed, spp=spp))
    params[key] = dr.detach(value)
    params.update()
    return g


def grad_forward(scene, key, seed, spp):
    """d mean(image)/d key by render_forward (:func:`forward_image`)."""
    return float(np.mean(forward_image(scene, key, seed, spp)))


# --------------------------------------------------------------- JIT kernels of a render
def jit_kernels(scene, seed=0):
    """(image, {hash: operation_count}) of the JIT kernels one render launches."""
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        img = render(scene, seed=seed)
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    return img, {k["hash"]: k["operation_count"] for k in history
                 if k["type"] == dr.KernelType.JIT}


# ----------------------------------------------------- field media of the majorant tests
MESHES = os.path.join(os.path.dirname(__file__), "..", "scenes", "meshes")


def fur_ball(**kw):
    d = sphere_medium(perturbation={"type": "noise", "basis": "worley", "fractal": "none",
                                    "frequency": 14.0, "amplitude": 2.5, "seed": 3},
                      alpha=0.9, phi_at="boundary", profile="linear", density=30.0)
    d.update(kw)
    return d


def teapot(**kw):
    d = {"type": "hypertexture",
         "boundary": {"type": "ply", "filename": os.path.join(MESHES, "teapot.ply")},
         "skeleton": os.path.join(MESHES, "teapot_skeleton.obj"),
         "perturbation": {"type": "noise", "basis": "worley", "fractal": "squared_turbulence",
                          "octaves": 1, "frequency": 5.0, "amplitude": 1.5, "seed": 5},
         "alpha": 0.25, "density": 10.0}
    d.update(kw)
    return d


def turbulent(**kw):
    return sphere_medium(perturbation={"type": "noise", "fractal": "turbulence", "octaves": 3,
                                       "frequency": 3.0}, alpha=1.0, density=8.0, **kw)


def blend():
    def member(x):
        return {"type": "hypertexture", "skeleton": f"point {x} 0 0",
                "boundary": {"type": "sphere", "center": [x, 0, 0], "radius": 0.8},
                "perturbation": {"type": "noise", "frequency": 4.0}, "alpha": 0.5}
    return {"type": "hypertexture_blend", "pw": 0.5, "density": 5.0,
            "a": member(-0.5), "b": member(0.6)}


def grid_of(medium, res):
    """The majorant grid of a loaded ``medium`` at resolution ``res``."""
    medium.majorant_resolution = res
    return medium.majorant_grid()


# --------------------- scenes for hypertexture_volpath with or without the majorant grid
def grid_scene(medium, grid=True, res=16, spp=8):
    """``ortho_scene`` (environment 0.5) with the integrator's ``majorant_grid``."""
    scene = ortho_scene(medium, res=res, spp=spp, integrator=VOLPATH, emitter=0.5)
    return mi.load_dict({"type": "scene", "sensor": scene.sensors()[0],
                         "integrator": {"type": VOLPATH, "max_depth": 6,
                                        "majorant_grid": grid},
                         "env": scene.emitters()[0], "container": scene.shapes()[0]})


def medium_of(scene):
    """The interior medium of the scene's first shape."""
    return scene.shapes()[0].interior_medium()


# -------------------------------------------------------------------------------- meshes
def make_mesh(v, f, name="h"):
    """A mitsuba Mesh with vertices ``v`` (N, 3) and faces ``f`` (M, 3)."""
    v, f = np.asarray(v, np.float32), np.asarray(f, np.uint32)
    mesh = mi.Mesh(name, len(v), len(f))
    params = mi.traverse(mesh)
    params["vertex_positions"] = v.ravel()
    params["faces"] = f.ravel()
    params.update()
    return mesh


def grid_plane(n=8, size=1.0):
    """An open square [-size, size]² in z = 0, n×n quads split in two, normals +z."""
    x = np.linspace(-size, size, n + 1)
    xx, yy = np.meshgrid(x, x)
    v = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], 1)
    i = np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]
    i = i.ravel()
    f = np.concatenate([np.stack([i, i + 1, i + n + 2], 1),
                        np.stack([i, i + n + 2, i + n + 1], 1)])
    return v, f


def torus(major=1.0, minor=0.3):
    """A trimesh torus around the z axis, 48 × 16 sections."""
    return trimesh.creation.torus(major_radius=major, minor_radius=minor,
                                  major_sections=48, minor_sections=16)


# --------------------------------------------------------------------------- texel skins
PERLIN = {"type": "noise", "basis": "perlin", "fractal": "turbulence", "octaves": 3,
          "frequency": 4.0, "seed": 5}


def skin_medium(mesh, span=0.15, **kw):
    """A texel-skin hypertexture dict on ``mesh`` = (vertices, faces)."""
    return {"type": "hypertexture", "boundary": make_mesh(*mesh), "projection": "skin",
            "span": span, "profile": "linear", "density": 10.0, **kw}


def sphere_mesh():
    s = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    return s.vertices, s.faces


def torus_mesh():
    t = torus(1.0, 0.35)
    return t.vertices, t.faces


# ------------------------------------------------------------------------ fitted media
def fit_medium(alpha=0.6, **kw):
    """The absorbing noisy ball the fits recover ``alpha`` of."""
    return sphere_medium(profile="linear", density=4.0, albedo=0.0, alpha=alpha,
                         perturbation={"type": "noise", "frequency": 1.5, "fractal": "fbm",
                                       "octaves": 2, "seed": 5}, **kw)


def medium_scene(alpha=0.6, spp=4, res=16):
    """:func:`fit_medium` in :func:`ortho_scene` rendered by prbvolpath (res × res)."""
    return ortho_scene(fit_medium(alpha), res=res, spp=spp, integrator="prbvolpath",
                       max_depth=4)


# ---------------------------------------------------------------- CLI and fit scenes
#: A tiny scene for the CLI tests (spp, resolution and the sky's radiance as defaults).
CLI_SCENE = """\
<scene version="3.0.0">
  <default name="spp" value="4"/>
  <default name="resx" value="16"/>
  <default name="resy" value="16"/>
  <default name="radiance" value="1"/>
  <integrator type="path"><integer name="max_depth" value="3"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm">
      <integer name="width" value="$resx"/>
      <integer name="height" value="$resy"/>
    </film>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
  </sensor>
  <shape type="sphere" id="ball"><bsdf type="diffuse"/></shape>
  <emitter type="constant"><rgb name="radiance" value="$radiance"/></emitter>
</scene>
"""


AOV_SCENE = CLI_SCENE.replace('<integrator type="path"><integer name="max_depth" value="3"/></integrator>',
                          '<integrator type="aov"><string name="aovs" value="dd.y:depth,nn:sh_normal"/>'
                          '<integrator type="path" name="img"><boolean name="hide_emitters" value="true"/>'
                          '</integrator></integrator>').replace(
    '<film type="hdrfilm">', '<film type="hdrfilm"><string name="pixel_format" value="rgba"/>')


def exr_channels(path) -> dict:
    """Every channel of an EXR, read by OpenEXR (not by the writer, mi.Bitmap)."""
    import OpenEXR
    with OpenEXR.File(str(path), separate_channels=True) as f:
        channels = {name: np.asarray(c.pixels) for name, c in f.channels().items()}
    for c in channels.values():
        assert c.dtype == np.float32
    return channels


#: The fit tests' scene file (alpha as a default, a comment that FITTED.xml keeps).
FIT_SCENE_XML = """<?xml version="1.0"?>
<!-- a comment that must survive -->
<scene version="3.0.0">
  <default name="alpha" value="0.3"/>
  <default name="res" value="16"/>
  <integrator type="prbvolpath"><integer name="max_depth" value="4"/></integrator>
  <sensor type="orthographic">
    <transform name="to_world"><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/>
      <scale x="1.6" y="1.6"/></transform>
    <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>
      <rfilter type="box"/></film>
    <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
  </sensor>
  <emitter type="constant"/>
  <shape type="cube">
    <transform name="to_world"><scale value="1.6"/></transform>
    <bsdf type="null"/>
    <medium type="hypertexture" name="interior">
      <shape type="sphere" name="boundary"/>
      <string name="skeleton" value="point 0 0 0"/>
      <texture type="noise" name="perturbation">
        <float name="frequency" value="1.5"/>
        <vector name="offset" x="0" y="0" z="0"/>
      </texture>
      <float name="alpha" value="$alpha"/>
      <float name="density" value="4"/>
      <float name="albedo" value="0"/>
    </medium>
  </shape>
</scene>
"""


def jacobian_pairs(objective, theta, seed: int, reps: int):
    """``reps`` independent pairs of renders of a fit objective at ``theta`` (seeds as
    the Gauss–Newton iterations draw them): per pair (ra, Ja, Jb, normal equations)."""
    from mi_hypertex.fit.gauss_newton import normal_equations, tea
    out = []
    for k in range(reps):
        ra, Ja = objective.residual_jacobian(theta, tea(seed, 2 * k))
        rb, Jb = objective.residual_jacobian(theta, tea(seed, 2 * k + 1))
        out.append((ra, Ja, Jb, normal_equations(ra, Ja, rb, Jb)))
    return out


def axis_rays(n, b):
    """n rays along −z at impact parameter b from the centre of the unit sphere."""
    o = mi.Point3f(dr.full(mi.Float, b, n), dr.zeros(mi.Float, n), dr.full(mi.Float, 3.0, n))
    return mi.Ray3f(o, mi.Vector3f(0.0, 0.0, -1.0))


def seeded_sampler(n):
    """An independent sampler seeded from fresh_rng() for a wavefront of n."""
    s = mi.load_dict({"type": "independent"})
    s.seed(int(fresh_rng().integers(1 << 30)), n)
    return s


def counted_clock(names=("a", "b"), iterations=30):
    """A fit Recorder whose clock only moves when a test advances its ``now`` (a fit's
    time budget on a counted cost instead of the machine's clock)."""
    from mi_hypertex.fit.result import Recorder

    class CountedClock(Recorder):
        now = 0.0

        @property
        def elapsed(self):
            return self.now

    return CountedClock(list(names), iterations)
