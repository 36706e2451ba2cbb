"""The fields' proved balls of {W > 0} (``support_sphere``) and the media's tracking
interval cut by them (``intersect_aabb``): every point with W > 0 is inside, and the ball
is tight where it can be (a point skeleton at the centre of a round H)."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import blend, points, sphere_medium, teapot
from mi_hypertex.field.pseudo_implicit import Field
from mi_hypertex.geometry.boundary import Boundary
from mi_hypertex.geometry.skeleton import parse_skeleton
from mi_hypertex.anim.keys import transform_matrix


def _phi(value):
    return lambda p: dr.full(mi.Float, value, dr.width(p))


def _sphere(radius, centre):
    return Boundary(mi.load_dict({"type": "sphere", "radius": radius, "center": list(centre)}))


def _moved(d):
    move = {"scale": 0.7, "rotate": [1, 2, 0.5, 37], "translate": [0.3, -0.2, 0.1]}
    return {**d, "to_world": mi.ScalarTransform4f(transform_matrix(move).tolist())}


MEDIA = {
    "sphere_noise": sphere_medium(perturbation={"type": "noise", "frequency": 3.0},
                                  alpha=0.8, skeleton="segment -0.3 0 0 0.4 0.2 0"),
    "teapot": teapot(),
    "blend": blend(),
    "moved": _moved(sphere_medium(perturbation={"type": "noise", "frequency": 4.0},
                                  alpha=0.5)),
}


@pytest.mark.parametrize("skel", ["point 0.3 -0.1 0.2", "segment -0.5 0 0 0.4 0.3 0"])
def test_ball_holds_the_support_at_sigma_max(skel):
    # Φ = −1 everywhere: σ = σ_max, the largest support the ball must hold
    rng = np.random.default_rng(3)
    field = Field(_sphere(1.0, (0.1, 0.2, -0.1)), parse_skeleton(skel),
                  perturbation=_phi(-1.0), alpha=0.8)
    centre, radius = field.support_sphere()
    p = rng.uniform(-3, 3, (200_000, 3))
    inside = p[np.array(field.w(points(p))) > 0]
    assert len(inside) > 2000
    assert np.max(np.linalg.norm(inside - centre, axis=1)) <= radius
    lo, hi = field.bbox()                     # the box and the ball both hold it
    assert np.all(inside >= lo - 1e-5) and np.all(inside <= hi + 1e-5)


def test_ball_is_tight_for_a_centred_point_skeleton():
    field = Field(_sphere(0.7, (0.0, 0.5, 0.0)), parse_skeleton("point 0 0.5 0"))
    centre, radius = field.support_sphere()
    np.testing.assert_allclose(centre, [0, 0.5, 0], atol=1e-6)
    assert 0.7 <= radius <= 0.7 * (1 + 1e-4)
    noisy = Field(_sphere(0.7, (0.0, 0.5, 0.0)), parse_skeleton("point 0 0.5 0"),
                  perturbation=_phi(-1.0), alpha=0.5)
    assert noisy.support_sphere()[1] == pytest.approx(1.5 * 0.7, rel=1e-4)


@pytest.mark.parametrize("name", list(MEDIA))
def test_tracking_interval_holds_every_positive_w(name):
    """Along random rays, every point with W > 0 lies in intersect_aabb's interval
    (box ∩ ball), and the ball cuts something off the box's rays."""
    medium = mi.load_dict(MEDIA[name])
    assert medium.support_arrays is not None
    rng = np.random.default_rng(11)
    lo, hi = (np.asarray(a) for a in medium.bbox_arrays)
    mid, size = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))
    n, k = 4000, 64
    o = mid + rng.normal(size=(n, 3)) * size
    target = rng.uniform(lo, hi, (n, 3))
    d = (target - o) / np.linalg.norm(target - o, axis=1, keepdims=True)
    ray = mi.Ray3f(points(o), mi.Vector3f(points(d)))
    hit, mint, maxt = (np.array(x) for x in medium.intersect_aabb(ray))
    t = np.linspace(0, 3 * size, k)
    pts = o[:, None, :] + t[None, :, None] * d[:, None, :]
    w = np.array(medium.field.w(points(pts.reshape(-1, 3)))).reshape(n, k)
    positive = w > 0
    assert positive.sum() > 500
    ok = hit[:, None] & (t[None, :] >= mint[:, None] - 1e-4) & (t[None, :] <= maxt[:, None] + 1e-4)
    assert np.all(ok[positive])
    box_hit, box_min, box_max = ray_box_np(o, d, lo, hi)
    # the cut: on some rays the interval is shorter than the box's
    assert np.mean(np.where(hit, maxt - mint, 0.0) < np.where(box_hit, box_max - box_min, 0) - 1e-3) > 0.05


def ray_box_np(o, d, lo, hi):
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - o) / d, (hi - o) / d
    mint = np.max(np.minimum(t0, t1), axis=1)
    maxt = np.min(np.maximum(t0, t1), axis=1)
    return (maxt >= mint) & (maxt >= 0), mint, maxt
