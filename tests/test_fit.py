"""Inverse tuning (issue 7): parameter names, bounds, targets, losses, the field's
derivatives in every continuous parameter, Adam recovering α, FITTED.xml and the CLI.

Renders are 16×16 with a few spp; the optimistix bridge is tested in test_fit_bridge.py.
"""

from __future__ import annotations

import json
import os

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import FIT_SCENE_XML as SCENE_XML, fit_medium, medium_scene, ortho_scene, sphere_medium
from mi_hypertex.fit import FitError, ForwardModeError, fit, l1, l2, multiscale, resolve
from mi_hypertex.fit.losses import Loss
from mi_hypertex.fit.params import Bound, bound_for, read_target

RES = 16                # the film of medium_scene


@pytest.fixture(scope="module")
def scene():
    return medium_scene()


# -- names ----------------------------------------------------------------------------
def test_names_resolve_as_suffixes(scene):
    params = mi.traverse(scene)
    (a, f, o) = resolve(params, "alpha, perturbation.frequency, offset[2]")
    assert a.key == "container.interior_medium.alpha" and a.index is None
    assert f.key.endswith("perturbation.frequency") and f.width == 3 and f.index is None
    assert f.start == pytest.approx(1.5)
    assert o.key.endswith("perturbation.offset") and o.index == 2
    assert a.bound.kind == "logistic" and f.bound.kind == "log" and o.bound.kind == "identity"


@pytest.mark.parametrize("names, match", [
    ("alfa", "unknown parameter 'alfa'"),
    ("albedo.valu", "unknown parameter"),
    ("value", "ambiguous.*sensor|ambiguous"),
    ("interior_medium.skeleton", "unknown"),
    ("offset[3]", "out of range"),
    ("alpha,alpha", "given twice"),
    ("", "no parameter"),
])
def test_bad_names_are_clear_errors(scene, names, match):
    with pytest.raises(FitError, match=match):
        resolve(mi.traverse(scene), names)


def test_value_suffix_is_optional(scene):
    (al,) = resolve(mi.traverse(scene), "albedo")
    assert al.key == "container.interior_medium.albedo.value"
    from mi_hypertex.scene_params import ParameterNameError, resolve_key, short_name
    keys = ["a.albedo.value", "b.albedo", "c.sigma_t.value.value", "d.alpha"]
    assert resolve_key(keys, "sigma_t") == "c.sigma_t.value.value"
    assert resolve_key(keys, "d.alpha") == "d.alpha" and resolve_key(keys, "alpha") == "d.alpha"
    with pytest.raises(ParameterNameError, match="a.albedo.value, b.albedo"):
        resolve_key(keys, "albedo")
    with pytest.raises(ParameterNameError, match="Did you mean"):
        resolve_key(keys, "alpah")
    assert short_name("c.sigma_t.value.value", keys) == "sigma_t"
    assert short_name("a.albedo.value", keys) == "a.albedo"


def test_ambiguous_name_lists_candidates():
    def ball(x, rho):
        return {"type": "sphere", "center": [x, 0, 0], "bsdf": {
            "type": "diffuse", "reflectance": {"type": "rgb", "value": rho}}}
    s = mi.load_dict({"type": "scene", "a": ball(0, 0.3), "b": ball(2, 0.6)})
    with pytest.raises(FitError) as e:
        resolve(mi.traverse(s), "reflectance.value")
    assert "a.bsdf.reflectance.value" in str(e.value) and "b.bsdf.reflectance.value" in str(e.value)


def test_unequal_vector_components_need_an_index():
    m = fit_medium()
    m["perturbation"]["frequency"] = [1.0, 2.0, 3.0]
    s = ortho_scene(m, res=RES, spp=1, integrator="prbvolpath")
    with pytest.raises(FitError, match=r"frequency\[0\]"):
        resolve(mi.traverse(s), "frequency")


# -- bounds ---------------------------------------------------------------------------
@pytest.mark.parametrize("bound", [Bound(0.0, 1.0), Bound(0.0), Bound(1.0, 16.0), Bound()])
def test_bounds_are_smooth_bijections(bound):
    u = np.linspace(-6, 6, 25)
    theta = bound.to_theta(u)
    assert np.all(theta > bound.lo) and np.all(theta < bound.hi)
    back = np.array([bound.to_u(t) for t in theta])
    assert np.allclose(back, u, atol=1e-6)
    h = 1e-6
    fd = (bound.to_theta(u + h) - bound.to_theta(u - h)) / (2 * h)
    assert np.allclose(bound.dtheta_du(u), fd, rtol=1e-5)
    assert np.all(bound.dtheta_du(u) > 0)          # never a dead gradient


def test_bound_table():
    assert bound_for("x.interior_medium.alpha").kind == "logistic"
    assert bound_for("x.albedo.value").kind == "logistic"
    assert bound_for("x.perturbation.frequency").kind == "log"
    assert bound_for("x.perturbation.offset").kind == "identity"
    with pytest.raises(FitError, match="outside"):
        Bound(0.0, 1.0).to_u(1.5, "alpha")


# -- targets ----------------------------------------------------------------------------
def test_bad_targets_are_clear_errors(scene, tmp_path):
    from mi_hypertex.images import write_exr
    good = np.full((RES, RES, 3), 0.5, np.float32)
    with pytest.raises(FitError, match="not found"):
        fit(scene, str(tmp_path / "missing.exr"), "alpha")
    small = tmp_path / "small.exr"
    write_exr(small, good[:8])
    with pytest.raises(FitError, match=r"16x8 pixels but its sensor's film is 16x16"):
        fit(scene, str(small), "alpha")
    nan = good.copy()
    nan[3, 4, 1] = np.nan
    bad = tmp_path / "nan.exr"
    write_exr(bad, nan)
    with pytest.raises(FitError, match="1 pixel.*NaN"):
        fit(scene, str(bad), "alpha")
    with pytest.raises(FitError, match="NaN"):
        fit(scene, nan, "alpha")
    txt = tmp_path / "t.txt"
    txt.write_text("x")
    with pytest.raises(FitError, match="unsupported format"):
        fit(scene, str(txt), "alpha")
    with pytest.raises(FitError, match="sensor 3"):
        fit(scene, [(3, good)], "alpha")
    with pytest.raises(FitError, match="unknown parameter"):
        fit(scene, good, "nope")
    with pytest.raises(FitError, match="unknown optimizer"):
        fit(scene, good, "alpha", optimizer="sgd")


def test_exr_and_png_targets_round_trip(tmp_path):
    from mi_hypertex.images import write_exr, write_png
    img = np.random.default_rng(1).uniform(0, 1, (RES, RES + 2, 3)).astype(np.float32)
    write_exr(tmp_path / "a.exr", img)
    write_png(tmp_path / "a.png", img)
    assert np.array_equal(read_target(tmp_path / "a.exr", (RES + 2, RES)), img)
    png = read_target(tmp_path / "a.png", (RES + 2, RES))
    assert np.abs(png - img).max() < 0.01          # 8-bit sRGB quantisation


def test_least_squares_needs_forward_mode_and_squares(scene):
    target = np.zeros((RES, RES, 3))
    with pytest.raises(ForwardModeError, match="bfgs"):
        fit(scene, target, "alpha", optimizer="lm")       # prbvolpath: reverse only
    with pytest.raises(FitError, match="not a sum of squares"):
        fit(scene, target, "alpha", optimizer="gauss-newton", loss="l1",
            integrator="prb")


def test_integrator_choice_and_forward_support(scene):
    from mi_hypertex.fit import choose_integrator, supports_forward
    prb, pvp, path = (mi.load_dict({"type": t}) for t in ("prb", "prbvolpath", "path"))
    assert supports_forward(prb) and not supports_forward(pvp) and not supports_forward(path)

    class Custom(mi.SamplingIntegrator):          # a Python integrator with forward mode
        def render_forward(self, *a, **kw):
            raise NotImplementedError
    assert supports_forward(Custom(mi.Properties()))
    assert choose_integrator(scene) is scene.integrator()          # prbvolpath: kept
    volpath_scene = ortho_scene(fit_medium(), res=RES, spp=1, integrator="volpath")
    chosen = type(choose_integrator(volpath_scene)).__name__
    assert "PRBVolpath" in chosen or "olpath" in chosen            # AD, for media
    assert "PRB" in type(choose_integrator(volpath_scene, "prb")).__name__


# -- losses -----------------------------------------------------------------------------
@pytest.mark.parametrize("loss", [l2(), l1(), multiscale(3), Loss("l2", 3, first=1)])
def test_loss_gradient_and_adjoint(loss):
    rng = np.random.default_rng(2)
    img, target = rng.uniform(0, 1, (2, 12, 10, 3))
    value, grad = loss.value_and_grad(img, target)
    d = rng.normal(size=img.shape)
    h = 1e-6
    fd = (loss.value(img + h * d, target) - loss.value(img - h * d, target)) / (2 * h)
    assert np.sum(grad * d) == pytest.approx(fd, rel=1e-5)
    r = rng.normal(size=loss.residual(img).shape)
    assert np.dot(loss.residual(d), r) == pytest.approx(np.sum(d * loss.adjoint(r, d.shape)))
    if loss.least_squares:
        res = loss.residual(img - target)
        assert value == pytest.approx(res @ res)
    assert loss.value(img, img) == 0.0


def test_multiscale_blurs():
    # a one-pixel shift of a fine checkerboard is large at full resolution, 0 after a 2×2 box
    x = (np.indices((8, 8)).sum(0) % 2).astype(float)[..., None].repeat(3, -1)
    y = np.roll(x, 1, axis=1)
    assert l2().value(x, y) == pytest.approx(1.0)
    assert Loss("l2", 2, first=1).value(x, y) == pytest.approx(0.0)
    assert multiscale(2).stage(0, 2).first == 1 and multiscale(2).stage(1, 2).first == 0


# -- derivatives in every continuous parameter, on the field ------------------------------
def _field_params(m):
    """Every continuous float key of the medium's traversal (the ones a fit sees)."""
    params = mi.traverse(m)
    return [k for k in params.keys() if dr.type_v(params[k]) == dr.VarType.Float32]


def test_every_continuous_parameter_gradient_matches_finite_differences():
    m = mi.load_dict(sphere_medium(
        profile="power", exponent=1.7, density=4.0, albedo={"type": "rgb", "value": [0.3, 0.5, 0.7]}, alpha=0.6,
        projection="smooth", smoothing=0.4,
        skeleton="segment -0.3 0 0 0.3 0 0; point 0 0.3 0",
        perturbation={"type": "noise", "frequency": 1.3, "fractal": "fbm", "octaves": 2,
                      "amplitude": 0.8, "gain": 0.6, "lacunarity": 2.2, "seed": 5}))
    params = mi.traverse(m)
    keys = _field_params(m)
    expected = {"alpha", "density", "exponent", "smoothing", "albedo.value",
                "perturbation.frequency", "perturbation.offset", "perturbation.amplitude",
                "perturbation.lacunarity", "perturbation.gain"}
    assert expected <= set(keys), keys
    rng = np.random.default_rng(4)
    p = rng.normal(size=(4000, 3)) * 0.35
    pts = mi.Point3f(*(p[:, i].astype(np.float32) for i in range(3)))
    weights = mi.Float(rng.uniform(0.5, 1.5, len(p)).astype(np.float32))
    mei = dr.zeros(mi.MediumInteraction3f, len(p))
    mei.p = pts

    def objective():
        sigma_s, _, sigma_t = m.get_scattering_coefficients(mei)
        return dr.mean(weights * (sigma_t[0] + 2.0 * sigma_s[0] + sigma_s[2]))

    for key in sorted(expected):
        value = params[key]
        base = np.array(value.numpy(), np.float64).ravel()
        tangent = np.array([0.6, -0.3, 0.75][:len(base)])
        dr.enable_grad(value)
        params.update()
        dr.backward(objective())
        ad = float(np.dot(np.array(dr.grad(params[key]).numpy()).ravel(), tangent))
        dr.disable_grad(params[key])
        h = 1e-2 * max(1.0, np.abs(base).max())
        vals = []
        for s in (1, -1):
            new = base + s * h * tangent
            params[key] = type(value)(*map(float, new)) if len(new) > 1 else float(new[0])
            params.update()
            vals.append(float(objective()[0]))
        params[key] = type(value)(*map(float, base)) if len(base) > 1 else float(base[0])
        params.update()
        fd = (vals[0] - vals[1]) / (2 * h)
        assert abs(fd) > 1e-3, (key, fd)                      # a visible derivative
        assert ad == pytest.approx(fd, rel=0.03, abs=1e-4), (key, ad, fd)


# -- Adam recovers α --------------------------------------------------------------------
def test_adam_recovers_alpha_from_50_percent_off():
    truth = 0.6
    target_scene = medium_scene(truth, spp=1024)
    target = np.array(mi.render(target_scene, seed=99))[..., :3]
    scene = medium_scene(0.5 * truth)
    result = fit(scene, target, "alpha", optimizer="adam", iterations=60, spp=4, lr=0.1)
    alpha = result.values["container.interior_medium.alpha"]
    assert abs(alpha - truth) < 0.02 * truth, result.values
    assert result.integrator.lower().startswith("prbvolpath") or "volpath" in result.integrator.lower()
    assert result.curve[0]["loss"] > result.loss    # the rest is the 4-spp noise floor
    assert len(result.curve) == result.iterations + 1


# -- FITTED.xml and the CLI ---------------------------------------------------------------


def test_write_fitted_xml(tmp_path):
    from mi_hypertex import load_file
    from mi_hypertex.fit.xml import write_fitted
    src = tmp_path / "s.xml"
    src.write_text(SCENE_XML)
    scene = load_file(src)
    keys = {u.name: u.label for u in resolve(mi.traverse(scene),
                                             "alpha,frequency,offset[1]")}
    out = tmp_path / "fitted.xml"
    lines = write_fitted(src, out, {keys["alpha"]: 0.55, keys["frequency"]: 2.25,
                                    keys["offset[1]"]: -0.5}, {"res": "12"})
    assert any("<default name=\"alpha\">" in line for line in lines), lines
    text = out.read_text()
    assert "a comment that must survive" in text
    fitted = mi.traverse(load_file(out))
    alpha = [k for k in fitted.keys() if k.endswith("alpha")][0]
    assert float(fitted[alpha][0]) == pytest.approx(0.55)
    freq = [k for k in fitted.keys() if k.endswith("frequency")][0]
    assert np.allclose(np.array(fitted[freq]).ravel(), 2.25)
    off = [k for k in fitted.keys() if k.endswith("perturbation.offset")][0]
    assert np.allclose(np.array(fitted[off]).ravel(), [0, -0.5, 0])
    assert tuple(load_file(out).sensors()[0].film().size()) == (12, 12)


def test_cli_fit_adam(tmp_path, capsys):
    from mi_hypertex.cli import main
    from mi_hypertex.images import write_exr
    src = tmp_path / "s.xml"
    src.write_text(SCENE_XML)
    target = np.array(mi.render(medium_scene(0.6, spp=64), seed=5))[..., :3]
    write_exr(tmp_path / "t.exr", target)
    report = tmp_path / "fit.json"
    rc = main(["fit", str(src), "--target", str(tmp_path / "t.exr"), "--params", "alpha",
               "--optimizer", "adam", "--iterations", "6", "-q", "-o", str(tmp_path / "f.xml"),
               "--report", str(report)])
    assert rc == 0
    data = json.loads(report.read_text())
    assert data["optimizer"] == "adam" and data["iterations"] == 6
    assert set(data["values"]) == set(data["start"]) and len(data["curve"]) == 7
    assert {"iteration", "seconds", "loss", "params"} <= set(data["curve"][0])
    assert os.path.exists(tmp_path / "fit.png")
    assert (tmp_path / "f.xml").exists()
    # a bad parameter, or LM with prbvolpath, is a one-line error, status 2
    capsys.readouterr()
    assert main(["fit", str(src), "--target", str(tmp_path / "t.exr"), "--params",
                 "alfa", "-q"]) == 2
    assert "unknown parameter 'alfa'" in capsys.readouterr().err
    assert main(["fit", str(src), "--target", str(tmp_path / "t.exr"), "--params",
                 "alpha", "--optimizer", "lm", "-q"]) == 2
    err = capsys.readouterr().err
    assert "no forward-mode derivatives" in err and "bfgs" in err


def test_write_fitted_changes_only_the_fitted_values(tmp_path):
    # Every byte but the fitted values survives: odd spacing, single quotes, "/>"
    # without a space, entities, CRLF line ends, comments before and inside the root.
    from mi_hypertex import load_file
    from mi_hypertex.fit.xml import write_fitted
    text = SCENE_XML.replace('<float name="density" value="4"/>',
                             "<float  name='density'   value='4'/><!-- &amp; kept -->")
    text = text.replace("\n", "\r\n")
    src = tmp_path / "s.xml"
    src.write_bytes(text.encode())
    keys = {u.name: u.label for u in resolve(mi.traverse(load_file(src)),
                                             "alpha,density,offset[1]")}
    out = tmp_path / "fitted.xml"
    write_fitted(src, out, {keys["alpha"]: 0.55, keys["density"]: 2.5,
                            keys["offset[1]"]: -0.5}, {"res": "12"})
    expected = (text.replace('<default name="alpha" value="0.3"/>',
                             '<default name="alpha" value="0.55"/>')
                .replace('<default name="res" value="16"/>', '<default name="res" value="12"/>')
                .replace("value='4'/>", "value='2.5'/>")
                .replace('y="0" z="0"/>', 'y="-0.5" z="0"/>'))
    assert expected != text
    assert out.read_bytes() == expected.encode()
    # nothing fitted, nothing changed
    write_fitted(src, out, {})
    assert out.read_bytes() == text.encode()
