"""Solid noise Φ (mi_hypertex.noise) and the `noise` texture plugin.

Oracles: the proven range and Lipschitz bounds, Dr.Jit AD against the analytic gradient,
central finite differences, a brute-force Worley search over 125 cells, and Dr.Jit's
kernel history for "new parameter values never recompile".
"""

import gc
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_hypertex.noise import (PERLIN_LIPSCHITZ, WORLEY_JITTER, SolidNoise)
from mi_hypertex.noise._lattice import cube_point, lattice_hashes, octave_key, split_cell
from mi_hypertex.noise._perlin import perlin
from mi_hypertex.noise._worley import worley

CONFIGS = [("perlin", f, "f1") for f in ("none", "fbm", "turbulence", "squared_turbulence")] \
    + [("worley", f, w) for f in ("none", "fbm", "turbulence", "squared_turbulence")
       for w in ("f1", "f2_minus_f1")]

# Non-trivial continuous values, so that every factor of the bounds is exercised.
PARAMS = dict(octaves=2, lacunarity=2.1, gain=0.6, frequency=(1.7, 0.9, 2.3),
              offset=(0.3, -4.1, 7.7), amplitude=1.2, seed=11)


def pts(a):
    """(N, 3) NumPy as mi.Point3f, copied into Dr.Jit's own (aligned) memory: kernels that
    read NumPy buffers directly are compiled once per buffer alignment."""
    a = np.asarray(a, dtype=np.float32)
    p = mi.Point3f(a[:, 0], a[:, 1], a[:, 2]) * dr.opaque(mi.Float, 1.0)   # not folded
    dr.eval(p)
    return p


def vec(a):
    """A Dr.Jit vector array as (N, dim) NumPy."""
    return np.array(a).T


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(1234)


# ------------------------------------------------------------------ range, bounds, gradient

@pytest.mark.parametrize("basis,fractal,feature", CONFIGS)
def test_range_lipschitz_and_finite_differences(basis, fractal, feature, rng):
    """One kernel per mode: points p, p + δ and p ± h·e_i evaluated together."""
    n = SolidNoise(basis=basis, fractal=fractal, worley_feature=feature, **PARAMS)
    L = n.lipschitz_bound()
    N, h = 2048, 5e-4
    p = rng.uniform(-2, 2, (N, 3))      # small |p|: float32 resolves p ± h well
    delta = rng.normal(size=(N, 3)) * rng.uniform(0, 0.05, (N, 1))
    shifted = [p + delta] + [p + s * h * np.eye(3)[i] for i in range(3) for s in (1, -1)]
    value, grad = n.eval_grad(pts(np.concatenate([p] + shifted)))
    value, grad = np.array(value).reshape(8, N), vec(grad).reshape(8, N, 3)

    assert np.all(np.isfinite(value)) and np.all(np.isfinite(grad))
    assert value.min() >= -1.0 and value.max() <= 1.0
    assert value.std() > 0.02                           # not a constant
    # Sampled |∇Φ| and difference quotients never exceed the proven bound.
    assert np.linalg.norm(grad, axis=-1).max() <= L * (1 + 1e-5) + 1e-5
    jump = np.abs(value[1] - value[0])
    assert np.all(jump <= L * np.linalg.norm(delta, axis=1) * (1 + 1e-4) + 2e-6)
    # Central differences match the analytic gradient except where the stencil straddles
    # a kink (|n| = 0, Voronoi faces, clamps): a few % of the points for turbulence and
    # Worley, more with several octaves (the AD test below compares those exactly).
    fd = np.stack([(value[2 + 2 * i] - value[3 + 2 * i]) / (2 * h) for i in range(3)], -1)
    ok = np.linalg.norm(fd - grad[0], axis=-1) <= 0.03 + 0.01 * np.linalg.norm(grad[0], axis=-1)
    smooth = basis == "perlin" and fractal in ("none", "fbm")
    assert ok.mean() >= (1.0 if smooth else 0.9)


@pytest.mark.parametrize("basis,fractal,feature,mode", [
    ("perlin", "fbm", "f1", "backward"), ("perlin", "squared_turbulence", "f1", "forward"),
    ("worley", "fbm", "f2_minus_f1", "backward"), ("worley", "turbulence", "f1", "forward")])
def test_analytic_gradient_matches_ad(basis, fractal, feature, mode, rng):
    n = SolidNoise(basis=basis, fractal=fractal, worley_feature=feature, **PARAMS)
    p = pts(rng.uniform(-10, 10, (4096, 3)))
    _, grad = n.eval_grad(p)
    dr.enable_grad(p)
    value = n.eval(p)
    if mode == "backward":
        dr.backward(value)
        ad = vec(dr.grad(p))
        expected = vec(grad)
    else:
        direction = mi.Vector3f(0.3, -0.8, 0.52)
        dr.set_grad(p, direction)
        ad = np.array(dr.forward_to(value))
        expected = np.array(dr.dot(grad, direction))
    assert np.allclose(ad, expected, atol=2e-4, rtol=1e-4)


def test_ad_wrt_parameters_matches_finite_differences(rng):
    n = SolidNoise(basis="perlin", fractal="fbm", **PARAMS)
    p = pts(rng.uniform(-3, 3, (8192, 3)))
    weights = pts(rng.uniform(-1, 1, (8192, 3))).x

    def loss():
        return dr.mean(n.eval(p) * weights)

    def loss64():   # the finite differences sum in float64: no rounding noise
        return float(np.mean(np.array(n.eval(p), dtype=np.float64) * np.array(weights)))

    names = ("offset", "frequency", "amplitude", "lacunarity", "gain")
    for name in names:
        dr.enable_grad(n.params[name])
    dr.backward(loss())
    ad = {name: np.array(dr.grad(n.params[name])).ravel() for name in names}
    base = {name: np.array(n.params[name]).ravel() for name in names}

    # Steps small against the top octave's cell (a lacunarity step moves it by ~|q|·o·λᵒ⁻¹·h).
    for name, axis, h in (("offset", 0, 1e-3), ("frequency", 1, 1e-3), ("amplitude", 0, 1e-2),
                          ("lacunarity", 0, 2e-4), ("gain", 0, 1e-2)):
        def at(step):
            v = base[name].copy()
            v[axis] += step
            n.params[name] = tuple(v) if v.size == 3 else float(v[0])
            return loss64()
        fd = (at(h) - at(-h)) / (2 * h)
        n.params[name] = tuple(base[name]) if base[name].size == 3 else float(base[name][0])
        assert abs(ad[name][axis] - fd) <= 2e-3 + 0.02 * abs(fd), name


# ------------------------------------------------------------------ the bases themselves

def test_perlin_normalisation_and_constants(rng):
    # Near cell centres, where the proven maximum √3/2 of the raw noise is reached.
    q = np.floor(rng.uniform(-50, 50, (50000, 3))) + 0.5 + rng.normal(0, 0.1, (50000, 3))
    value, _ = perlin(mi.Vector3f(pts(q)), octave_key(mi.UInt32(3), 0), False)
    assert np.abs(np.array(value)).max() <= 1.0 + 1e-6
    # The two lemmas of the derivation, on a fine grid: h(t) ≤ 1/4 and B(t) ≤ 15√3/8.
    t = np.linspace(0, 1, 100001)
    s = t ** 3 * (t * (6 * t - 15) + 10)
    ds = 30 * t ** 2 * (1 - t) ** 2
    assert np.max((1 - s) * t ** 2 + s * (1 - t) ** 2) <= 0.25 + 1e-12
    b = ds * (np.sqrt(t ** 2 + 0.5) + np.sqrt((1 - t) ** 2 + 0.5))
    assert np.max(b) <= 15 * math.sqrt(3) / 8 + 1e-12
    assert PERLIN_LIPSCHITZ == pytest.approx((1 + math.sqrt(3) * 15 * math.sqrt(3) / 8)
                                             * 2 / math.sqrt(3))


def test_gradient_directions_to_float_rounding(rng):
    # The azimuth of every one of the 2¹⁶ bins (quadrant/octant symmetry and two short
    # polynomials, not dr.sincos) against float64 cos/sin, and whole directions from
    # random hash words against Archimedes' formula in float64.
    from mi_hypertex.noise._lattice import _bin_sincos, unit_vector
    j = np.arange(1 << 16)
    c, s = (np.array(x, dtype=np.float64) for x in _bin_sincos(mi.UInt32(j)))
    phi = 2 * np.pi * (j + 0.5) / 65536
    assert np.abs(c - np.cos(phi)).max() < 2e-7 and np.abs(s - np.sin(phi)).max() < 2e-7
    h = rng.integers(0, 1 << 32, 20000, dtype=np.uint64).astype(np.uint32)
    g = vec(unit_vector(mi.UInt32(h)))
    z = 2 * ((h >> 16) + 0.5) / 65536 - 1
    a = 2 * np.pi * ((h & 0xFFFF) + 0.5) / 65536
    r = np.sqrt(1 - z * z)
    # (r = √(1 − z²) in float32 carries a few ulps near the poles, as it always did)
    assert np.abs(g - np.stack([r * np.cos(a), r * np.sin(a), z], -1)).max() < 1e-6


def test_perlin_value_path_is_the_weighted_sum(rng):
    # The value-only path (nested lerps) against the gradient path's Σ w_c g_c·(t − c).
    q = mi.Vector3f(pts(rng.uniform(-40, 40, (50000, 3))))
    key = octave_key(mi.UInt32(7), 0)
    fast, _ = perlin(q, key, False)
    summed, _ = perlin(q, key, True)
    assert np.abs(np.array(fast) - np.array(summed)).max() < 1e-6


def test_worley_27_cells_are_exact(rng):
    """The 27-cell search equals a 125-cell brute force, also next to cell corners."""
    q = np.concatenate([rng.uniform(-30, 30, (6000, 3)),
                        np.round(rng.uniform(-30, 30, (6000, 3))) + rng.normal(0, 1e-3, (6000, 3))])
    q = mi.Vector3f(pts(q))
    key = octave_key(mi.UInt32(5), 0)
    cell, t = split_cell(q)
    d1, d2 = mi.Float(1e4), mi.Float(1e4)
    for off, hsh in lattice_hashes(cell, range(-2, 3), key).items():
        x = mi.Vector3f(*[o + 0.5 for o in off]) + 2 * WORLEY_JITTER * (cube_point(hsh) - 0.5)
        d = dr.norm(t - x)
        d2 = dr.select(d < d1, d1, dr.minimum(d, d2))
        d1 = dr.minimum(d, d1)
    f1, _ = worley(q, key, False, "f1")
    f21, _ = worley(q, key, False, "f2_minus_f1")
    assert np.allclose(np.array(f1), np.clip(2 * np.array(d1) - 1, -1, 1), atol=2e-6)
    assert np.allclose(np.array(f21), np.clip(2 * np.array(d2 - d1) - 1, -1, 1), atol=4e-6)


def test_worley_jitter_bound_inequality():
    """Numerical check of the module's proof: U ≤ L_i for c = 1/4 on a grid of a ∈ [0, ½]³."""
    c = WORLEY_JITTER
    g = np.linspace(0, 0.5, 41)
    a = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    m = a.argmax(1)
    am = a[np.arange(len(a)), m]
    U = (1 - am + c) ** 2 + ((a + c) ** 2).sum(1) - (am + c) ** 2
    L = np.min([(2 - c - a[:, i]) ** 2 + (np.maximum(0, a - c) ** 2).sum(1)
                - np.maximum(0, a[:, i] - c) ** 2 for i in range(3)], axis=0)
    assert np.all(U <= L + 1e-12)
    assert U.max() <= 27 / 16 + 1e-12


# ------------------------------------------------------------------ statistics, seeds

def test_fbm_perlin_mean_is_zero(rng):
    n = SolidNoise(basis="perlin", fractal="fbm", octaves=4)
    v = np.array(n.eval(pts(rng.uniform(-500, 500, (100000, 3)))))
    assert abs(v.mean()) < 5 * v.std() / math.sqrt(v.size)
    assert abs(n.sample_mean()) < 0.02


def test_seed_determinism(rng):
    p = pts(rng.uniform(-5, 5, (4096, 3)))
    a = np.array(SolidNoise(seed=7).eval(p))
    n = SolidNoise(seed=7)
    assert np.array_equal(a, np.array(n.eval(p)))
    n.seed = 8
    assert np.mean(np.abs(a - np.array(n.eval(p)))) > 0.05
    n.seed = 7
    assert np.array_equal(a, np.array(n.eval(p)))


def test_new_parameter_values_do_not_recompile(rng):
    p = pts(rng.uniform(-5, 5, (1000, 3)))
    n = SolidNoise(basis="worley", fractal="fbm", octaves=2)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        first = n.eval(p)
        dr.eval(first)
        before = [k["hash"] for k in dr.kernel_history() if "hash" in k]
        n.params["offset"] = mi.Vector3f(1, 2, 3)
        n.params["frequency"] = 2.5
        n.params["amplitude"] = 0.7
        n.params["lacunarity"] = 3.0
        n.params["gain"] = 0.4
        n.seed = 99
        dr.kernel_history()
        second = n.eval(p)
        dr.eval(second)
        after = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert before and [k["hash"] for k in after if "hash" in k] == before
    assert all(k["cache_hit"] for k in after if "hash" in k)
    assert not np.allclose(np.array(first), np.array(second))


def test_extreme_inputs_stay_finite():
    n = SolidNoise(basis="perlin", fractal="fbm", octaves=6, lacunarity=16.0,
                   frequency=1e4, offset=1e6, amplitude=1e3)
    p = pts([[0, 0, 0], [1e8, -1e8, 3e7], [1e-30, 0, 0], [1, 2, 3], [-0.5, 0.5, 1e-4]])
    value, grad = n.eval_grad(p)
    assert np.all(np.isfinite(np.array(value))) and np.all(np.isfinite(vec(grad)))
    w = SolidNoise(basis="worley", fractal="none", worley_feature="f2_minus_f1")
    value, grad = w.eval_grad(p)
    assert np.all(np.isfinite(np.array(value))) and np.all(np.isfinite(vec(grad)))


# ------------------------------------------------------------------ validation

@pytest.mark.parametrize("kwargs,message", [
    (dict(octaves=0), "'octaves' must be an integer in [1, 16], got 0"),
    (dict(octaves=2.5), "'octaves' must be an integer"),
    (dict(basis="simplex"), "'basis' must be one of 'perlin', 'worley'"),
    (dict(fractal="ridged"), "'fractal' must be one of 'none', 'fbm'"),
    (dict(worley_feature="f2"), "'worley_feature' must be one of 'f1', 'f2_minus_f1'"),
    (dict(frequency=0.0), "'frequency' must be in (0, 10000] on every axis"),
    (dict(frequency=(1, -1, 1)), "'frequency' must be in (0, 10000]"),
    (dict(frequency="1, 2"), "'frequency' must be a number or 3 numbers"),
    (dict(frequency="a,b,c"), "'frequency' must be a number or 3 numbers"),
    (dict(offset=float("nan")), "'offset' must be in [-1e+06, 1e+06]"),
    (dict(amplitude=1e9), "'amplitude' must be in [-1000, 1000]"),
    (dict(lacunarity=0.5), "'lacunarity' must be in [1, 16]"),
    (dict(gain=0.0), "'gain' must be in (0, 1]"),
    (dict(gain=1.5), "'gain' must be in (0, 1]"),
    (dict(seed=-1), "'seed' must be an integer in [0, 4294967295]"),
    (dict(seed=2 ** 32), "'seed' must be an integer in [0, 4294967295]"),
])
def test_invalid_values_name_the_parameter(kwargs, message):
    with pytest.raises(ValueError, match="^noise: " + _re(message)):
        SolidNoise(**kwargs)


def test_params_assignment_is_checked():
    n = SolidNoise()
    with pytest.raises(ValueError, match="'gain'"):
        n.params["gain"] = 2.0
    with pytest.raises(KeyError, match="unknown parameter 'speed'"):
        n.params["speed"] = 1.0
    n.params["frequency"] = "1 2 3"
    assert np.allclose(np.array(n.params["frequency"]).ravel(), [1, 2, 3])


def _re(text):
    import re
    return re.escape(text)


# ------------------------------------------------------------------ the texture plugin

def _interaction(p):
    si = dr.zeros(mi.SurfaceInteraction3f, dr.width(p))
    si.p = p
    return si


def test_texture_loads_evaluates_and_remaps(rng):
    spec = {"type": "noise", "basis": "perlin", "fractal": "turbulence", "octaves": 2,
            "frequency": "1, 2, 3", "offset": [0.5, 0, 0], "seed": 3}
    tex = mi.load_dict(spec)
    grey = mi.load_dict({**spec, "remap": True})
    p = pts(rng.uniform(-4, 4, (2048, 3)))
    si = _interaction(p)
    phi = np.array(tex.noise.eval(p))
    assert np.allclose(np.array(tex.eval_1(si)), phi)
    assert np.allclose(vec(tex.eval_3(si)), phi[:, None])
    assert np.allclose(np.array(grey.eval_1(si)), 0.5 * phi + 0.5)
    assert grey.max() == 1.0 and tex.max() == 1.0 and tex.is_spatially_varying()
    assert -1.0 <= tex.mean() <= 1.0 and 0.0 <= grey.mean() <= 1.0
    # UV gradient: the chain rule through dp/du, dp/dv.
    si.dp_du, si.dp_dv = mi.Vector3f(1, 0, 0), mi.Vector3f(0, 0, 2)
    _, g = tex.noise.eval_grad(p)
    uv = vec(tex.eval_1_grad(si))
    assert np.allclose(uv, np.stack([np.array(g.x), 2 * np.array(g.z)], -1), atol=1e-6)
    assert "NoiseTexture" in str(tex) and "turbulence" in str(tex)


def test_texture_xml_and_errors():
    tex = mi.load_string("""<texture version="3.0.0" type="noise">
        <vector name="frequency" x="4" y="4" z="1"/> <integer name="octaves" value="5"/>
        <string name="fractal" value="turbulence"/> <boolean name="remap" value="true"/>
    </texture>""")
    assert tex.noise.octaves == 5 and tex.remap
    assert np.allclose(np.array(tex.noise.params["frequency"]).ravel(), [4, 4, 1])
    with pytest.raises(Exception, match="'octaves' must be an integer in \\[1, 16\\]"):
        mi.load_dict({"type": "noise", "octaves": 0})
    with pytest.raises(Exception, match="frequncy"):
        mi.load_dict({"type": "noise", "frequncy": 2.0})


def test_texture_traverse_update_and_ad(rng):
    tex = mi.load_dict({"type": "noise"})
    params = mi.traverse(tex)
    non_diff = int(mi.ParamFlags.NonDifferentiable)
    for name in ("frequency", "offset", "amplitude", "lacunarity", "gain"):
        assert params.flags(name) & non_diff == 0
    assert params.flags("seed") & non_diff
    si = _interaction(pts(rng.uniform(-4, 4, (1024, 3))))
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        dr.eval(tex.eval_1(si))
        before = [k["hash"] for k in dr.kernel_history() if "hash" in k]
        params["offset"] = mi.Vector3f(1, 2, 3)
        params["frequency"] = mi.Vector3f(2, 2, 2)
        params["seed"] = mi.UInt32(4)
        params.update()
        dr.kernel_history()
        value = tex.eval_1(si)
        dr.eval(value)
        after = [k["hash"] for k in dr.kernel_history() if "hash" in k]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert after == before                      # the update recompiled nothing
    expected = SolidNoise(offset=(1, 2, 3), frequency=2.0, seed=4).eval(si.p)
    assert np.allclose(np.array(value), np.array(expected))
    assert np.allclose(np.array(tex.noise.params["offset"]).ravel(), [1, 2, 3])
    # Gradients reach the traversed parameters.
    dr.enable_grad(params["amplitude"])
    params.update()
    dr.backward(dr.sum(tex.eval_1(si)))
    assert dr.grad(params["amplitude"])[0] == pytest.approx(float(dr.sum(expected)[0]), rel=1e-4)


def test_nested_noise_renders_and_keeps_python_attributes():
    seen = {}

    class Probe(mi.Texture):
        """Throwaway Python plugin that fetches a nested texture through props.get."""

        def __init__(self, props):
            super().__init__(props)
            self.inner = props.get("inner")
            seen["type"] = type(self.inner).__name__
            seen["has_noise"] = hasattr(self.inner, "noise")

        def eval(self, si, active=True):
            return mi.UnpolarizedSpectrum(self.inner.noise.eval(si.p))

    mi.register_texture("noise_test_probe", lambda props: Probe(props))
    probe = mi.load_dict({"type": "noise_test_probe", "inner": {"type": "noise"}})
    assert seen == {"type": "NoiseTexture", "has_noise": True}
    assert hasattr(probe.inner.noise, "eval_grad")

    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "path", "max_depth": 3},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 4],
                                                              target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16},
                   "sampler": {"type": "independent", "sample_count": 4}},
        "ball": {"type": "sphere", "bsdf": {"type": "diffuse", "reflectance": {
            "type": "noise", "remap": True, "frequency": 3.0}}},
        "light": {"type": "constant"}})
    gc.collect()   # only C++ now holds the texture: its Python side must survive
    image = np.array(mi.render(scene))
    assert np.all(np.isfinite(image)) and image.min() >= 0 and image.mean() > 0.05
    params = mi.traverse(scene)
    textures = [node for node in params.hierarchy if isinstance(node, mi.Texture)]
    assert any(hasattr(t, "noise") for t in textures)
    assert "ball.bsdf.reflectance.offset" in params
