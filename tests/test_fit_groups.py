"""One wavefront as several independent renders (mi_hypertex.splat ``groups``,
Objective.residual_groups / residual_jacobian_groups, the Gauss–Newton sides' sub-pairs).

* a sample group's block is bitwise the block of a wavefront holding that group's samples
  alone (box and Gaussian filters): the same samples summed in the same order;
* the groups' blocks add up to the whole wavefront's (up to the order of the additions);
* an objective's groups: one group is ``residual_jacobian`` itself (bitwise), K groups'
  mean is the render at K·spp (box filter), and the groups are independent renders at
  spp/K: their noises are uncorrelated and each has K times the whole render's variance;
* a fit at K sub-pairs renders both sides' Jacobians as one render (counted), not 2K.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

from helpers import ortho_scene
from mi_hypertex import splat
from mi_hypertex.fit import Objective, l2, resolve
from mi_hypertex.fit.gauss_newton import tea

RES, HW, SIGMA, LE = 12, 1.6, 0.6, 1.0


def _film(rfilter, w=7, h=5):
    return mi.load_dict({"type": "hdrfilm", "width": w, "height": h,
                         "rfilter": {"type": rfilter}, "pixel_format": "rgb"})


def _wavefront(film, spp, rng):
    """Positions and values laid out as sample_rays lays them out (spp consecutive
    samples per pixel of the sampled grid)."""
    origin, (gw, gh) = splat._sample_grid(film)
    idx = np.arange(gw * gh * spp) // spp
    x = origin[0] + idx % gw + rng.random(idx.size)
    y = origin[1] + idx // gw + rng.random(idx.size)
    vals = rng.normal(size=(4, idx.size))
    vals[3] = 1.0
    return x, y, vals


def _block(film, x, y, vals, spp, group=0, groups=1):
    film.prepare([])
    pos = mi.Point2f(mi.Float(x), mi.Float(y))
    block = splat.deterministic_block(film.create_block(), film, pos,
                                      [mi.Float(v) for v in vals], spp, group, groups)
    return np.array(block.tensor())


@pytest.mark.parametrize("rfilter", ["box", "gaussian"])
def test_a_group_is_the_block_of_its_samples_alone(rfilter):
    film, spp, K = _film(rfilter), 6, 3
    s = spp // K
    x, y, vals = _wavefront(film, spp, np.random.default_rng(5))
    whole = _block(film, x, y, vals, spp)
    total = 0.0
    for k in range(K):
        mine = (np.arange(x.size) % spp) // s == k          # the group's samples
        alone = _block(film, x[mine], y[mine], vals[:, mine], s)
        got = _block(film, x, y, vals, spp, k, K)
        assert np.array_equal(got, alone), k
        total = total + got
    assert np.allclose(total, whole, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="group"):
        _block(film, x, y, vals, spp, 0, 4)                  # 6 spp in 4 groups


def _objective(spp):
    medium = {"type": "homogeneous", "sigma_t": SIGMA, "albedo": 0.6}
    scene = ortho_scene(medium, res=RES, spp=1, half_width=HW,
                        integrator="hypertexture_volpath", max_depth=6, emitter=LE)
    target = np.full((RES, RES, 3), 0.3)
    return Objective(scene, resolve(mi.traverse(scene), "sigma_t,albedo"),
                     [(scene.sensors()[0], target)], scene.integrator(), spp, l2())


def test_groups_of_an_objective():
    obj = _objective(4)
    assert obj.groupable()
    seed = tea(9, 1)
    r, J = obj.residual_jacobian(obj.start, seed)
    (r1, J1), = obj.residual_jacobian_groups(obj.start, seed, 1)
    assert np.array_equal(r, r1) and np.array_equal(J, J1)
    obj.spp = 16
    r16, J16 = obj.residual_jacobian(obj.start, seed)
    groups = obj.residual_jacobian_groups(obj.start, seed, 4)
    assert len(groups) == 4
    assert np.allclose(np.mean([g[0] for g in groups], axis=0), r16, atol=1e-6)
    assert np.allclose(np.mean([g[1] for g in groups], axis=0), J16, atol=1e-6)
    # the groups' residuals alone are the same samples' as their Jacobians'
    rg = obj.residual_groups(obj.start, seed, 4)
    for (a, _), b in zip(groups, rg):
        assert np.allclose(a, b, atol=1e-6)
    assert not np.allclose(groups[0][0], groups[1][0])      # different samples


def test_groups_are_independent_renders():
    """Pixel noise e_k = r_k − r̄ (r̄: the mean of many renders): uncorrelated between
    two groups of one wavefront, each with K times the whole render's variance."""
    obj = _objective(16)
    K, reps = 4, 6
    rs = [obj.residual_groups(obj.start, tea(3, k), K) for k in range(reps)]
    mean = np.mean([np.mean(g, axis=0) for g in rs], axis=0)
    e = np.array([[g - mean for g in grp] for grp in rs])      # reps × K × m
    whole = np.array([np.mean(grp, axis=0) for grp in rs]) - mean
    var_group = np.mean(e ** 2)
    assert var_group > 0
    # correlation of groups 0 and 1 across pixels and seeds (reps·m samples)
    prod = (e[:, 0] * e[:, 1]).ravel()
    corr = prod.mean() / var_group
    se = prod.std() / np.sqrt(prod.size) / var_group
    assert abs(corr) < 4 * se + 0.05, (corr, se)
    # each group has K times the variance of the whole (the reps' mean removed: both
    # scaled by (reps − 1)/reps alike)
    ratio = var_group / np.mean(whole ** 2)
    assert 0.75 * K < ratio < 1.33 * K, ratio


def test_a_fit_renders_each_side_once():
    from mi_hypertex.fit import fit
    obj = _objective(4)
    scene, target = obj.scene, obj.targets[0][1]
    calls = []
    orig = Objective.residual_jacobian_groups

    def counting(self, theta, seed, groups):
        calls.append((self.spp, groups))
        return orig(self, theta, seed, groups)

    Objective.residual_jacobian_groups = counting
    try:
        r = fit(scene, target, "sigma_t", optimizer="lm", spp=16, max_spp=16,
                iterations=1, seed=2, error_bars=True, check_dependence=False)
    finally:
        Objective.residual_jacobian_groups = orig
    # 16 spp as 4 sub-pairs of 4: both sides one render at 32 spp in 8 groups, and no
    # other Jacobian render at that iteration
    assert calls.count((32, 8)) == 1 and r.error_cost.get("pairs") == 4


def test_split_spp_groups_cap_the_jacobian():
    from mi_hypertex.fit.split_spp import _SALT, SplitSpp
    obj = _objective(16)
    seed = tea(4, 2)
    split = SplitSpp(obj, 2)                     # groups of 4 spp, Jacobians at 2
    got = split.residual_jacobian_groups(obj.start, seed, 4)
    rs = obj.residual_groups(obj.start, seed, 4)
    obj.spp = 8
    Js = obj.residual_jacobian_groups(obj.start, tea(seed, _SALT), 4)
    for (r, J), r0, (_, J0) in zip(got, rs, Js):
        assert np.array_equal(r, r0) and np.array_equal(J, J0)
    obj.spp = 16
    split = SplitSpp(obj, 4)                     # at the cap: one render for both
    got = split.residual_jacobian_groups(obj.start, seed, 4)
    for (r, J), (r0, J0) in zip(got, obj.residual_jacobian_groups(obj.start, seed, 4)):
        assert np.array_equal(r, r0) and np.array_equal(J, J0)
