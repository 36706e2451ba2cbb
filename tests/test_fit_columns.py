"""The cost cuts of a fit's Jacobian columns (issue 12 item 3) change no estimate.

hypertexture_volpath's forward replay takes one shadow ray per next-event vertex for the
transmittance and its tangent (contrib · Σ ∂m/m), where the adjoint replay traces the
ray twice (the transmittance first, then its derivative against the known
contribution), and keeps a real vertex's score ∂σs/σs as a value from the collision
(the adjoint evaluates σs there again for each direct-light drop); and the Jacobian's
columns (mi_hypertex.fit.objective._replay_columns)
share their derivative-NEE estimates (plugins/_in_scatter.py, DirectCache).

Oracles: the adjoint replay (render_backward, still the two-ray code and no cache) of
the same function at the same seed — the same paths and random numbers, so
⟨z, ∂image/∂θⱼ⟩ by forward mode equals its ∂⟨z, image⟩/∂θⱼ up to rounding — and the
columns computed without the cache.
"""

from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

import mi_hypertex
from mi_hypertex.fit import Objective, l2, resolve
from mi_hypertex.fit import objective as O
from mi_hypertex.plugins import _in_scatter

FUZZY = str(Path(__file__).resolve().parents[1] / "scenes" / "fuzzy_ball.xml")
NAMES = ["alpha", "density", "albedo", "radiance"]
RES, SPP = 10, 8


def _objective(res=RES, spp=SPP):
    scene = mi_hypertex.load_file(FUZZY, {"resx": str(res), "resy": str(res)})
    scene.integrator().null_margin = 0.2           # what fit() sets
    return Objective(scene, resolve(mi.traverse(scene), NAMES),
                     [(scene.sensors()[0], np.zeros((res, res, 3)))], scene.integrator(),
                     spp, l2())


def _columns(obj, seed):
    obj.set(obj.start)
    _, tangents = O._replay_columns(obj, obj.start, obj.targets[0][0], seed)
    return np.array([d[..., :3] for d in tangents])


def _adjoint(obj, z, seed):
    """∂⟨z, image⟩/∂θⱼ per unknown by render_backward at ``seed``."""
    variables = obj.set(obj.start, grad=True)
    sensor = obj.targets[0][0]
    obj.integrator.render_backward(obj.scene, obj.params, O._tensor(z, O._film_channels(sensor)),
                                   sensor, seed=seed, spp=obj.spp)
    g = np.array([float(dr.grad(v)[0]) for v in variables])
    obj._release(variables)
    return g


def test_forward_columns_equal_the_adjoint_replay_of_the_same_paths():
    obj = _objective()
    z = np.random.default_rng(3).normal(size=(RES, RES, 3))
    for seed in (5, 6):
        cols = _columns(obj, seed)
        fwd = np.einsum("jhwc,hwc->j", cols, z)
        scale = np.einsum("jhwc,hwc->j", np.abs(cols), np.abs(z))
        bwd = _adjoint(obj, z, seed)
        print("STATS", seed, fwd, bwd)
        assert np.all(scale > 0), scale
        assert np.all(np.abs(fwd - bwd) <= 1e-4 * scale + 1e-9), (fwd, bwd, scale)


def test_shared_derivative_nee_changes_no_column(monkeypatch):
    """The columns with the DirectCache (and with one slot per lane, so that lanes'
    later collisions are computed again from the stored generator state) are the
    columns without it; the cache was filled and read."""
    obj = _objective()
    integ = obj.integrator
    kept = []
    keep = integ.keep_direct_light

    def spy(width):
        kept.append(keep(width))
        return kept[-1]
    monkeypatch.setattr(integ, "keep_direct_light", spy, raising=False)
    shared = _columns(obj, 9)
    assert kept and kept[-1].filled and integ._direct_cache is None
    monkeypatch.setattr(_in_scatter.DirectCache, "SLOTS", 1)
    one_slot = _columns(obj, 9)
    assert kept[-1].slots == 1 and kept[-1].filled
    monkeypatch.setattr(integ, "keep_direct_light", lambda width: None, raising=False)
    alone = _columns(obj, 9)
    for got in (shared, one_slot):
        for j in range(len(NAMES)):
            tol = 1e-6 * np.abs(alone[j]).max() + 1e-12
            assert np.abs(got[j] - alone[j]).max() <= tol, (NAMES[j],
                                                             np.abs(got[j] - alone[j]).max())
    assert np.abs(alone[0]).max() > 0 and np.abs(alone[2]).max() > 0
