"""Fitting a hypertexture's placement through its medium's ``to_world`` (issue 12 §2):
translation, uniform scale and rotation angles relative to the scene's placement
(mi_hypertex.fit.params.Placement), their derivatives through
``TransformedField.refresh`` and a recovery on a small image.

Oracles: W_T(P) = W(T⁻¹P), so at the start (T = T₀ = a translation by c) the
derivative of σt(P) along a placement unknown is −∇σt·v(P) with v = e_i (translate[i]),
P − c (scale) and ω × (P − c)·π/180 (rotate about ω), ∇σt by central differences of the
medium's own σt (float32, h = 2·10⁻³); and the image of a known placement."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import ortho_scene, sphere_medium

from mi_hypertex.fit import FitError, Objective, fit, l2, render_reference, resolve

C = (0.1, -0.05, 0.0)                         # the start's placement: a translation
KEY = "interior_medium.to_world"


def _medium(to_world):
    return sphere_medium(profile="linear", density=6.0, albedo=0.0, alpha=0.5,
                         perturbation={"type": "noise", "frequency": 1.5, "fractal": "fbm",
                                       "octaves": 2, "seed": 5},
                         to_world=mi.ScalarTransform4f(np.asarray(to_world).tolist()))


def _placement(t=(0.0, 0.0, 0.0), s=1.0, rz=0.0):
    return (mi.ScalarTransform4f().translate(list(np.add(C, t)))
            @ mi.ScalarTransform4f().rotate([0, 0, 1], rz)
            @ mi.ScalarTransform4f().scale(s)).matrix


def _scene(res=12, **kw):
    return ortho_scene(_medium(np.array(_placement(**kw))), res=res, spp=4,
                       integrator="hypertexture_volpath", max_depth=1)


def _sigma_t(medium, p):
    mei = dr.zeros(mi.MediumInteraction3f, dr.width(p))
    mei.p = p
    return medium.get_scattering_coefficients(mei, True)[2][0]


def test_placement_derivatives_match_the_spatial_gradient():
    scene = _scene()
    params = mi.traverse(scene)
    names = [f"{KEY}.translate[0]", f"{KEY}.translate[1]", f"{KEY}.scale",
             f"{KEY}.rotate_z"]
    obj = Objective(scene, resolve(params, names), [(scene.sensors()[0],
                                                    np.zeros((12, 12, 3)))],
                    scene.integrator(), 1, l2())
    medium = scene.shapes()[0].interior_medium()
    rng = np.random.default_rng(3)
    p = rng.uniform(-1.2, 1.2, (4000, 3)) + np.array(C)
    pt = mi.Point3f(*[mi.Float(p[:, i]) for i in range(3)])
    with dr.suspend_grad():
        obj.set(obj.start)
        base = np.array(_sigma_t(medium, pt))
        h = 2e-3
        steps = [mi.Vector3f(*[float(x) for x in h * e]) for e in np.eye(3)]
        grad = np.stack([(np.array(_sigma_t(medium, pt + d))
                          - np.array(_sigma_t(medium, pt - d))) / (2 * h) for d in steps],
                        axis=1)
    rel = p - np.array(C)
    expected = [-grad[:, 0], -grad[:, 1], -(grad * rel).sum(1),
                -(grad * np.cross([0.0, 0.0, 1.0], rel)).sum(1) * np.pi / 180]
    inside = (base > 0.05) & (base < 5.9)     # away from σt's kinks (0 and the core cap)
    assert inside.sum() > 500
    for j, want in enumerate(expected):
        variables = obj.set(obj.start, grad=True)
        dr.set_grad(variables[j], 1.0)
        dr.enqueue(dr.ADMode.Forward, *variables)
        dr.traverse(dr.ADMode.Forward, dr.ADFlag.ClearEdges)
        with dr.resume_grad():
            s = _sigma_t(medium, pt)
            dr.forward_to(s)
            got = np.array(dr.grad(s))
        obj._release(variables)
        scale = np.abs(want[inside]).mean()
        assert scale > (0.05 if j < 3 else 0.05 * np.pi / 180), names[j]   # power
        err = np.abs(got[inside] - want[inside])
        assert np.median(err) < 0.02 * scale and np.mean(err) < 0.06 * scale, \
            (names[j], np.median(err) / scale, np.mean(err) / scale)


def test_placement_start_reproduces_the_scene_and_validates():
    scene = _scene()
    params = mi.traverse(scene)
    key = resolve(params, f"{KEY}.scale")[0].key
    before = np.array(params[key].matrix)
    names = f"{KEY}.translate,{KEY}.scale,{KEY}.rotate_x,{KEY}.rotate_y,{KEY}.rotate_z"
    obj = Objective(scene, resolve(params, names), [], scene.integrator(), 1, l2())
    assert obj.start.tolist() == [0.0, 1.0, 0.0, 0.0, 0.0]
    obj.set(obj.start)
    assert np.allclose(np.array(params[key].matrix), before, atol=1e-6)
    obj.set([0.0, 2.0, 90.0, 0.0, 0.0])           # scale 2, a quarter turn about x
    m = np.array(params[key].matrix)[..., 0] if np.array(params[key].matrix).ndim == 3 \
        else np.array(params[key].matrix)
    assert np.allclose(m[:3, :3], [[2, 0, 0], [0, 0, -2], [0, 2, 0]], atol=1e-5)
    assert np.allclose(m[:3, 3], C, atol=1e-6)     # turned and scaled about its origin
    with pytest.raises(FitError, match="scale.*positive finite"):
        obj.set([0.0, -1.0, 0.0, 0.0, 0.0])
    with pytest.raises(FitError, match="only 'translate' has components"):
        resolve(params, f"{KEY}.scale[0]")
    with pytest.raises(FitError, match="given twice"):
        resolve(params, f"{KEY}.translate[0],{KEY}.translate")
    bare = ortho_scene(sphere_medium(profile="linear", density=2.0), res=8, spp=1,
                       integrator="hypertexture_volpath")
    with pytest.raises(FitError, match="to_world"):
        resolve(mi.traverse(bare), f"{KEY}.translate[0]")


def test_placement_recovery_on_a_small_image():
    truth = _scene(t=(0.15, 0.0, 0.0), s=1.1)
    target = render_reference(truth, 256, seed=7, sensor=0)[..., :3]
    scene = _scene()
    names = [f"{KEY}.translate[0]", f"{KEY}.scale"]
    r = fit(scene, target, names, iterations=8, spp=4, seed=2)
    got = list(r.values.values())
    se = [r.errors[n] for n in r.names]
    assert all(0 < e < 0.05 for e in se), se            # power: the data pin them down
    assert abs(got[0] - 0.15) < max(4 * se[0], 0.01), (got, se)
    assert abs(got[1] - 1.1) < max(4 * se[1], 0.02), (got, se)


def test_cli_refuses_to_write_a_placement_into_the_xml(tmp_path, capsys):
    from mi_hypertex.cli import main
    scene = tmp_path / "moved.xml"
    scene.write_text("""<scene version="3.0.0">
  <integrator type="hypertexture_volpath"/>
  <sensor type="perspective">
    <transform name="to_world"><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
  </sensor>
  <shape type="sphere"><float name="radius" value="3"/><bsdf type="null"/>
    <medium type="hypertexture" name="interior">
      <shape type="sphere" name="boundary"/>
      <string name="skeleton" value="point 0 0 0"/>
      <transform name="to_world"><translate x="0.1"/></transform>
    </medium>
  </shape>
</scene>""")
    target = tmp_path / "t.exr"
    mi.Bitmap(np.zeros((8, 8, 3), np.float32)).write(str(target))
    code = main(["fit", str(scene), "--target", str(target), "--params",
                 "interior_medium.to_world.translate[0]", "-o", str(tmp_path / "out.xml")])
    assert code == 2
    assert "-o cannot write the placement unknowns" in capsys.readouterr().err
    assert not (tmp_path / "out.xml").exists()
