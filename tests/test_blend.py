"""Blending (paper §2.3): :class:`mi_hypertex.field.blend.BlendField` and the
``hypertexture_blend`` medium."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import ortho_scene, render


def _obj(c=(0, 0, 0), radius=1.0, noise=False, alpha=0.0):
    d = {"type": "hypertexture",
         "boundary": {"type": "sphere", "center": list(c), "radius": radius},
         "skeleton": "point %g %g %g" % tuple(c), "alpha": alpha}
    if noise:
        d["perturbation"] = {"type": "noise", "frequency": 3.0}
    return d


def _blend(pw=0.5, members=None, **kw):
    members = members or [_obj((0, 0, 0)), _obj((1.2, 0, 0), radius=0.8)]
    return {"type": "hypertexture_blend", "pw": pw,
            **{f"m{i}": m for i, m in enumerate(members)}, **kw}


def _points(n=4000, lo=(-1.6, -1.6, -1.6), hi=(2.6, 1.6, 1.6), seed=1):
    x = np.random.default_rng(seed).uniform(lo, hi, size=(n, 3))
    return mi.Point3f(*(x[:, i] for i in range(3))), x


def _np(v):
    return np.array(v, dtype=np.float64)


def test_two_identical_objects_equal_one():
    one = mi.load_dict(_obj(noise=True, alpha=0.5)).field
    blend = mi.load_dict(_blend(0.5, [_obj(noise=True, alpha=0.5)] * 2)).field
    p, _ = _points(lo=(-1.6,) * 3, hi=(1.6,) * 3)
    assert np.abs(_np(blend.w(p)) - _np(one.w(p))).max() < 1e-5


def test_small_pw_tends_to_the_union():
    blend = mi.load_dict(_blend(1e-3)).field
    p, _ = _points()
    w1, w2 = (_np(f.w(p)) for f in blend.members)
    w = _np(blend.w(p))
    assert np.isfinite(w).all()
    # weights ∝ (1/(1 − Wᵢ))^(1/pw): all on the largest Wᵢ, up to a gap of O(pw)
    assert np.abs(w - np.maximum(w1, w2)).max() < 5e-3
    assert np.array_equal(w > 0, np.maximum(w1, w2) > 0) or \
        np.mean((w > 0) != (np.maximum(w1, w2) > 0)) < 1e-3


def test_sizes_shrink_as_pw_grows():
    # the paper: "the sizes of the objects decrease as pw increases"; in fact W decreases
    # pointwise (weighted mean of W with weights ∝ r^(1/pw), r increasing in W)
    medium = mi.load_dict(_blend(0.2))
    field = medium.field
    p, x = _points(20000)
    box = np.prod(np.ptp(x, axis=0))
    ws, volumes = [], []
    for pw in (0.2, 0.5, 1.0):
        field.params["pw"] = dr.opaque(mi.Float, pw)
        w = _np(field.w(p))
        ws.append(w)
        volumes.append(box * np.mean(w > 0))
    assert volumes[0] > volumes[1] > volumes[2], volumes
    assert np.all(ws[0] >= ws[1] - 1e-5) and np.all(ws[1] >= ws[2] - 1e-5)
    # and every blend lies inside the union
    union = box * np.mean(np.maximum(*(_np(f.w(p)) for f in field.members)) > 0)
    assert volumes[0] <= union


def test_no_nan_on_skeletons_and_far_away():
    field = mi.load_dict(_blend(0.3, [_obj(noise=True, alpha=0.4),
                                      _obj((1.2, 0, 0), 0.8)])).field
    p = mi.Point3f([0, 1.2, 1e-9, 50, -30, 0.6], [0, 0, 0, 0, 20, 0], [0, 0, 0, 0, 0, 0])
    w, g = field.grad(p)
    w, g = _np(w), _np(g)
    assert np.isfinite(w).all() and np.isfinite(g).all()
    assert w[0] == pytest.approx(1, abs=1e-5) and w[1] == pytest.approx(1, abs=1e-5)
    assert np.all(w[3:5] < 0)            # far away: outside
    lo, hi = field.bbox()
    assert np.allclose(lo, [-1.4, -1.4, -1.4], atol=1e-5) and np.allclose(hi, [2.0, 1.4, 1.4],
                                                                            atol=1e-5)


def test_gradient_in_pw_matches_finite_differences():
    field = mi.load_dict(_blend(0.5, [_obj(noise=True, alpha=0.3),
                                      _obj((1.2, 0, 0), 0.8)])).field
    p, _ = _points(256, lo=(-0.5, -0.8, -0.5), hi=(1.7, 0.8, 0.5))
    pw = dr.opaque(mi.Float, 0.5)
    dr.enable_grad(pw)
    field.params["pw"] = pw
    w = field.w(p)
    dr.forward(pw)
    ad = _np(dr.grad(w))
    h = 1e-3

    def at(v):
        field.params["pw"] = dr.opaque(mi.Float, v)
        return _np(field.w(p))

    fd = (at(0.5 + h) - at(0.5 - h)) / (2 * h)
    assert np.isfinite(ad).all()
    assert np.abs(ad - fd).max() < 2e-2 * max(1.0, np.abs(fd).max()), (ad, fd)
    assert np.abs(fd).max() > 1e-2        # pw matters here


def test_medium_renders_in_volpath():
    medium = _blend(0.5, density=5.0, albedo=0.5)
    scene = ortho_scene(medium, res=16, spp=16, half_width=2.2,
                        container={"type": "cube",
                                   "to_world": mi.ScalarTransform4f().scale(2.2)})
    img = render(scene)
    assert np.isfinite(img).all()
    assert img.min() < 0.9 * img.max()      # the blend is visible
    params = mi.traverse(scene)
    keys = [k for k in params.keys() if "pw" in k or k.endswith("m0.alpha")]
    assert any(k.endswith(".pw") for k in keys) and any(k.endswith("m0.alpha") for k in keys)


def test_surface_over_a_blend_is_watertight():
    trimesh = pytest.importorskip("trimesh")
    pytest.importorskip("skimage")
    shape = mi.load_dict({"type": "hypertexture_surface", "resolution": 40,
                          "field": _blend(0.5), "bsdf": {"type": "diffuse"}})
    assert shape.extraction["watertight"]
    params = mi.traverse(shape)
    v = _np(params["vertex_positions"]).reshape(-1, 3)
    f = np.array(params["faces"]).reshape(-1, 3)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.volume > 0
    assert np.abs(_np(shape.field.w(mi.Point3f(v[:, 0], v[:, 1], v[:, 2])))).max() < 1e-3
    # a new pw re-extracts: a larger pw shrinks the mesh
    params["field.pw"] = 1.0
    params.update()
    v2 = _np(mi.traverse(shape)["vertex_positions"]).reshape(-1, 3)
    f2 = np.array(mi.traverse(shape)["faces"]).reshape(-1, 3)
    assert trimesh.Trimesh(v2, f2, process=False).volume < mesh.volume


@pytest.mark.parametrize("d, message", [
    (_blend(members=[_obj()]), "at least 2 nested 'hypertexture'"),
    (_blend(pw=0.0), "'pw' must be a positive"),
    (_blend(pw=-1.0), "'pw' must be a positive"),
    (_blend(density=-1.0), "'density' must be"),
    ({**_blend(), "m2": {"type": "homogeneous"}}, "must be of type 'hypertexture'"),
])
def test_errors_name_the_parameter(d, message):
    with pytest.raises(Exception, match=message):
        mi.load_dict(d)


def test_pw_set_negative_is_an_error():
    medium = mi.load_dict(_blend())
    params = mi.traverse(medium)
    params["pw"] = -0.5
    with pytest.raises(Exception, match="'pw' must be a positive finite number.*got -0.5"):
        params.update()


def test_raymarch_safe_refuses_a_blend():
    with pytest.raises(Exception, match="'safe' is not available for a blend"):
        mi.load_dict({"type": "hypertexture_raymarch", "field": _blend(), "safe": True})


def test_xml_nests_the_objects():
    medium = mi.load_string('''<medium version="3.0.0" type="hypertexture_blend">
        <float name="pw" value="0.4"/>
        <medium type="hypertexture" name="a">
            <shape type="sphere" name="boundary"/>
            <string name="skeleton" value="point 0 0 0"/>
        </medium>
        <medium type="hypertexture" name="b">
            <shape type="sphere" name="boundary">
                <point name="center" x="1" y="0" z="0"/>
            </shape>
            <string name="skeleton" value="point 1 0 0"/>
        </medium>
    </medium>''')
    assert list(medium.members) == ["a", "b"]
    bb = medium.bbox()
    assert np.allclose(_np(bb.min), [-1, -1, -1]) and np.allclose(_np(bb.max), [2, 1, 1])
    assert float(medium.field.params["pw"][0]) == pytest.approx(0.4)


def _mei(p):
    mei = dr.zeros(mi.MediumInteraction3f, dr.width(p))
    mei.p = p
    return mei


def test_members_emission_is_weighted_by_the_blend():
    # member m0 emits a constant 2, m1 nothing: Le = 2·(m0's normalised weight), which
    # the blend's own evaluation gives; σt is the blend's, unchanged by the emission
    fire = dict(_obj(noise=True, alpha=0.3), emission=2.0)
    smoke = _obj((1.2, 0, 0), radius=0.8)
    medium = mi.load_dict(_blend(0.5, [fire, smoke], density=4.0, albedo=0.5))
    plain = mi.load_dict(_blend(0.5, [_obj(noise=True, alpha=0.3), smoke], density=4.0,
                                albedo=0.5))
    assert medium.has_emission and not plain.has_emission
    p, _ = _points()
    sample = medium.field.eval(p)
    s, n, t, le = medium.collision_coefficients(_mei(p))
    _, _, t0, _ = plain.collision_coefficients(_mei(p))
    expected = 2.0 * _np(sample.weights[0])
    assert np.abs(_np(le)[0] - expected).max() < 1e-5
    assert np.abs(_np(medium.emission(_mei(p)))[0] - expected).max() < 1e-5
    assert np.array_equal(_np(t), _np(t0))
    assert expected.max() > 1.9 and expected.min() < 0.1        # both sides are sampled
    assert medium.emission_bound() == pytest.approx(2.0)


def test_members_emitting_alike_equal_the_blend_emitting():
    # Σ weights = 1: members with the same Le render as the blend with that Le itself
    members = [dict(_obj(), emission=1.5), dict(_obj((1.2, 0, 0), radius=0.8), emission=1.5)]
    per_member = _blend(0.5, members, density=3.0, albedo=0.0)
    own = _blend(0.5, [_obj(), _obj((1.2, 0, 0), radius=0.8)], density=3.0, albedo=0.0,
                 emission=1.5)
    imgs = []
    for medium in (per_member, own):
        scene = ortho_scene(medium, res=12, spp=8, half_width=2.2,
                            integrator="hypertexture_volpath", emitter=0.0,
                            container={"type": "cube",
                                       "to_world": mi.ScalarTransform4f().scale(2.2)})
        imgs.append(render(scene, seed=3))
    assert np.isfinite(imgs[0]).all() and imgs[1].max() > 0.3
    assert np.abs(imgs[0] - imgs[1]).max() < 1e-4 * max(1.0, imgs[1].max())


def test_a_members_emission_scale_is_traversed():
    members = [dict(_obj(), emission=1.0), _obj((1.2, 0, 0), radius=0.8)]
    scene = ortho_scene(_blend(0.5, members, density=3.0, albedo=0.0), res=8, spp=8,
                        half_width=2.2, integrator="hypertexture_volpath", emitter=0.0,
                        container={"type": "cube",
                                   "to_world": mi.ScalarTransform4f().scale(2.2)})
    before = render(scene, seed=1)
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("m0.emission_scale"))
    params[key] = 3.0
    params.update()
    after = render(scene, seed=1)
    assert before.max() > 0.1
    assert np.abs(after - 3.0 * before).max() < 1e-4 * after.max()
    params[key] = -1.0
    with pytest.raises(ValueError, match="emission_scale"):
        params.update()


def test_emission_on_the_blend_and_a_member_is_refused():
    members = [dict(_obj(), emission=1.0), _obj((1.2, 0, 0), radius=0.8)]
    with pytest.raises(Exception, match="either on the blend or on its members"):
        mi.load_dict(_blend(0.5, members, emission=1.0))
