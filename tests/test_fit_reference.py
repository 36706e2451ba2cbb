"""mi_hypertex.fit.render_reference: a fit target's image, bitwise the same in any process
for the same seed (Mitsuba's film adds samples with float atomics), with the mean of
``mi.render``, independent across seeds and over its passes."""

import os
import subprocess
import sys
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest

from helpers import block_z, check_z, ortho_scene, sphere_medium
from mi_hypertex.fit import FitError, render_reference
from mi_hypertex.fit.gauss_newton import tea

ROOT = Path(__file__).resolve().parents[1]
FUR = str(ROOT / "scenes" / "fur_ball.xml")

#: one process's reference and integrator.render of the fur ball at 16², 64 spp (the
#: Gaussian filter: every pixel gathers from its neighbours' samples), in 4 passes,
#: under a given Dr.Jit thread count
WORKER = """
import sys
import drjit as dr, mitsuba as mi, numpy as np
mi.set_variant(sys.argv[1])
dr.set_thread_count(int(sys.argv[2]))
import mi_hypertex
from mi_hypertex.fit import render_reference
scene = mi_hypertex.load_file(sys.argv[3], {"resx": "16", "resy": "16"})
ref = render_reference(scene, 64, seed=12345, sensor=0, chunk=16)
old = np.array(scene.integrator().render(scene, 0, seed=12345, spp=64))
np.save(sys.argv[4], np.stack([ref, old]))
"""


def _gaussian_scene(integrator="hypertexture_volpath", res=8, sensors=1):
    """ortho_scene's noisy sphere medium seen through a Gaussian filter (every pixel
    gathers its neighbours' samples), by ``sensors`` cameras, each turned 10° more."""
    medium = sphere_medium(profile="linear", density=4.0, albedo=0.7, alpha=0.6,
                           perturbation={"type": "noise", "frequency": 1.5,
                                         "fractal": "fbm", "octaves": 2, "seed": 5})
    d = {"type": "scene", "integrator": {"type": integrator, "max_depth": 3},
         "emitter": {"type": "constant", "radiance": {"type": "rgb", "value": 0.8}},
         "container": {"type": "cube", "to_world": mi.ScalarTransform4f().scale(1.6),
                       "bsdf": {"type": "null"}, "interior": medium}}
    for k in range(sensors):
        d[f"sensor{k}"] = {
            "type": "orthographic",
            "to_world": mi.ScalarTransform4f().rotate([0, 1, 0], 10.0 * k)
            @ mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0],
                                             up=[0, 1, 0])
            @ mi.ScalarTransform4f().scale([1.6, 1.6, 1]),
            "film": {"type": "hdrfilm", "width": res, "height": res,
                     "rfilter": {"type": "gaussian"}, "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": 4}}
    return mi.load_dict(d)


@pytest.fixture(scope="module")
def scene():
    return _gaussian_scene()


def test_bitwise_the_same_in_two_processes_where_integrator_render_is_not(tmp_path):
    """Two processes at 1 and 4 Dr.Jit threads: the reference is the same bits; Mitsuba's
    film (ImageBlock.put's atomics) is not guaranteed to be — with other work blocks it
    differed in most values (not asserted: a statement about Mitsuba)."""
    variant = mi.variant()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")]))
    got = []
    for threads in (1, 4):
        out = tmp_path / f"t{threads}.npy"
        subprocess.run([sys.executable, "-c", WORKER, variant, str(threads), FUR,
                        str(out)], check=True, env=env, cwd=str(ROOT), timeout=600)
        got.append(np.load(out))
    (ref1, old1), (ref4, old4) = got
    assert ref1.shape == (16, 16, 3) and np.all(np.isfinite(ref1)) and ref1.mean() > 0.05
    assert np.array_equal(ref1, ref4)
    print("integrator.render values differing between the two processes:",
          int(np.sum(old1 != old4)), "of", old1.size)
    # the same estimator as integrator.render (its mean, at this one seed: loose)
    assert abs(ref1.mean() - old1.mean()) < 0.05 * old1.mean()


def _stats_pair(scene, integrator=None, chunk=None, n=8, spp=64):
    ref = np.stack([render_reference(scene, spp, seed=1000 + i, sensor=0,
                                     integrator=integrator, chunk=chunk)[..., :3]
                    for i in range(n)])
    mit = np.stack([np.array(mi.render(scene, spp=spp, seed=(1 << 20) + i,
                                       integrator=integrator))[..., :3]
                    for i in range(n)])
    return ref, mit


@pytest.mark.parametrize("integrator,chunk", [(None, None), (None, 16),
                                              ("volpath", 16)])
def test_mean_agrees_with_mi_render(scene, integrator, chunk):
    """Block z-test against mi.render at independent seeds: the path-replay integrator in
    one pass and in four, and a plain C++ integrator (volpath: its own ``sample``)."""
    integ = mi.load_dict({"type": integrator, "max_depth": 3}) if integrator else None
    ref, mit = _stats_pair(scene, integ, chunk)
    check_z(block_z(ref, b=mit, block=2), dof=7)
    # the image mean too: within 4 SE of the difference
    d = ref.mean((1, 2, 3)) - mit.mean((1, 2, 3))
    assert abs(d.mean()) < 4 * d.std(ddof=1) / np.sqrt(len(d)) + 1e-7


def test_a_wrong_estimator_fails_the_mean_test(scene):
    """Power: the same z-test sees a 3 % brighter image."""
    ref, mit = _stats_pair(scene, chunk=16)
    with pytest.raises(AssertionError):
        check_z(block_z(ref * 1.03, b=mit, block=2), dof=7)


def test_seeds_and_passes_are_independent(scene):
    """Seeds s and s + 1 in four passes each (a pass's seed derived as seed + i would make
    pass 1 of s pass 0 of s + 1): their noise, about a 1024-spp mean, is uncorrelated,
    and the images differ."""
    spp = 64
    mean = render_reference(scene, 1024, seed=777, sensor=0)[..., :3]
    noise = [render_reference(scene, spp, seed=s, sensor=0, chunk=16)[..., :3] - mean
             for s in (50, 51)]
    a, b = (x.ravel() for x in noise)
    assert not np.array_equal(a, b)
    rho = np.corrcoef(a, b)[0, 1]
    # 192 values (64 pixels × 3 channels, the channels share paths: ≥ 64 independent)
    assert abs(rho) < 4 / np.sqrt(64), rho
    # power: images sharing 3 of their 4 passes (seeds s + i: 50 … 53 against 51 … 54)
    # correlate (ρ ≈ 0.75)
    one = [render_reference(scene, 16, seed=s, sensor=0)[..., :3] - mean
           for s in range(50, 55)]
    rho = np.corrcoef(np.mean(one[:4], 0).ravel(), np.mean(one[1:], 0).ravel())[0, 1]
    assert rho > 4 / np.sqrt(64), rho


def test_passes_sum_as_one_render(scene):
    """The definition: with a box filter (every sample weighs 1 in its pixel), the image
    in passes of 16 spp is the mean of the passes' own one-pass images at seeds seed,
    tea(seed, 1), …; with the last pass the rest (64 = 16 + 16 + 16 + 16; 40 = 16 + 16
    + 8)."""
    box = ortho_scene(sphere_medium(profile="linear", density=4.0, albedo=0.7, alpha=0.6),
                      res=8, spp=4, integrator="hypertexture_volpath", max_depth=3,
                      emitter=0.8)
    for spp, parts in ((64, (16, 16, 16, 16)), (40, (16, 16, 8))):
        got = render_reference(box, spp, seed=9, sensor=0, chunk=16)
        seeds = [9] + [tea(9, i) for i in range(1, len(parts))]
        want = sum(n * render_reference(box, n, seed=s, sensor=0)
                   for n, s in zip(parts, seeds)) / spp
        np.testing.assert_allclose(got, want, rtol=2e-6, atol=1e-7)
    # chunk ≥ spp is one pass at the seed itself
    assert np.array_equal(render_reference(box, 16, 9, 0, chunk=64),
                          render_reference(box, 16, 9, 0, chunk=16))


def test_every_sensor_and_arguments():
    """sensor=None: every sensor's image, sensor k at seed + k (each as asked alone)."""
    two = _gaussian_scene(sensors=2)
    imgs = render_reference(two, 16, seed=3)
    assert len(imgs) == 2
    assert np.array_equal(imgs[0], render_reference(two, 16, seed=3, sensor=0))
    assert np.array_equal(imgs[1], render_reference(two, 16, seed=4,
                                                    sensor=two.sensors()[1]))
    assert not np.array_equal(imgs[0], imgs[1])
    with pytest.raises(FitError, match="spp"):
        render_reference(two, 0, seed=3, sensor=0)
    with pytest.raises(FitError, match="chunk"):
        render_reference(two, 16, seed=3, sensor=0, chunk=0)
