"""The hypertexture medium's ``to_world`` (mi_hypertex.field.transform): the whole
hypertexture (H, S, Φ) moved by a similarity, W_T(P) = W(T⁻¹P), traversed and keyframed
without recompilation."""

from __future__ import annotations

import numpy as np
import pytest

import drjit as dr
import mitsuba as mi

import mi_hypertex  # noqa: F401
from mi_hypertex.anim import KernelCounter, Timeline
from mi_hypertex.anim.keys import transform_matrix

from helpers import fresh_rng, ortho_scene

MOVE = {"scale": 0.8, "rotate": [1, 2, 0.5, 40], "translate": [0.3, -0.2, 0.1]}


def medium(to_world=None, center=(0, 0, 0), radius=1.0, point=(0.2, 0, 0), noise=True):
    d = {"type": "hypertexture",
         "boundary": {"type": "sphere", "center": list(center), "radius": radius},
         "skeleton": "point {} {} {}".format(*point), "alpha": 0.6, "density": 8.0}
    if noise:
        d["perturbation"] = {"type": "noise", "frequency": 3.0, "seed": 4}
    if to_world is not None:
        d["to_world"] = mi.ScalarTransform4f(transform_matrix(to_world).tolist())
    return mi.load_dict(d)


def points(n=4096, seed=0):
    return np.random.default_rng(seed).uniform(-1.6, 1.6, size=(n, 3))


def w_at(m, pts):
    return np.array(m.field.eval(mi.Point3f(*pts.T)).w)


def test_moved_field_is_the_field_at_the_inverse_point():
    t = transform_matrix(MOVE)
    pts = points()
    local = (np.c_[pts, np.ones(len(pts))] @ np.linalg.inv(t).T)[:, :3]
    np.testing.assert_allclose(w_at(medium(MOVE), pts), w_at(medium(), local), atol=2e-5)


def test_moved_field_equals_the_moved_geometry():
    # without Φ, moving the transform or moving H and S themselves is the same object
    t = transform_matrix(MOVE)
    c = t[:3, 3]
    g = (t @ [0.2, 0, 0, 1])[:3]
    explicit = medium(center=c, radius=0.8, point=g, noise=False)
    pts = points(seed=1)
    np.testing.assert_allclose(w_at(medium(MOVE, noise=False), pts), w_at(explicit, pts),
                               atol=2e-5)
    lo, hi = medium(MOVE, noise=False).field.bbox()       # and its bounds contain W > 0
    inside = w_at(explicit, pts) > 0
    assert np.all((pts[inside] >= lo - 1e-6) & (pts[inside] <= hi + 1e-6))


def test_non_similarities_are_refused():
    with pytest.raises((ValueError, RuntimeError), match="to_world.*similarity"):
        medium({"scale": [1, 2, 1]})


def test_keyframed_motion_moves_the_medium_without_recompiling():
    med_dict = {"type": "hypertexture", "boundary": {"type": "sphere", "radius": 0.5},
                "skeleton": "point 0 0 0", "alpha": 0.3, "density": 6.0,
                "albedo": 0.0, "perturbation": {"type": "noise", "frequency": 3.0},
                "to_world": mi.ScalarTransform4f().translate([-0.5, 0, 0])}
    scene = ortho_scene(med_dict, res=16, spp=8)
    params = mi.traverse(scene)
    key = "container.interior_medium.to_world"
    jitter = float(fresh_rng().uniform(0, 0.05))   # values never seen before
    left = transform_matrix({"translate": [-0.5, 0, 0]})
    right = transform_matrix({"translate": [0.5, jitter, 0], "rotate": [0, 0, 1, 30]})
    bound = Timeline(interpolation="linear").add("interior_medium.to_world",
                                                 [(0, left), (2, right)]).bind(params)
    assert key in bound.tracks
    xs, compiled = [], []
    for frame in range(3):
        with KernelCounter() as k:
            bound.apply(frame)
            img = np.array(mi.render(scene, seed=frame))[..., 0]
        compiled.append(k.compiled)
        absorbed = np.clip(1.0 - img, 0, None)           # the medium's shadow on the sky
        x = np.linspace(-1, 1, img.shape[1])
        xs.append(float((absorbed.sum(axis=0) * x).sum() / absorbed.sum()))
    assert compiled[1:] == [0, 0], compiled
    assert xs[0] < -0.2 and abs(xs[1]) < 0.1 and xs[2] > 0.2, xs


def test_raymarch_safe_stepping_refuses_a_moved_field():
    from mi_hypertex.plugins.raymarch import lipschitz_bound
    with pytest.raises(ValueError, match="'safe' is not available.*to_world"):
        lipschitz_bound(medium({"translate": [0.1, 0, 0]}))
    assert lipschitz_bound(medium()) > 0
