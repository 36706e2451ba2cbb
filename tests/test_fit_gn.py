"""Fitting with the unbiased Gauss–Newton / Levenberg–Marquardt (issue 12): names users
type, the "does not depend on" report before the fit, error bars, parameters at the edge
of their range, a several-parameter recovery, several scenes, starts and film levels.

Scenes are small (12×12) ortho views of a fuzzy noisy ball rendered by
``hypertexture_volpath`` (forward mode).  Targets are rendered at high spp from known
values; tolerances are several of the fit's own reported standard errors or the stated
percentage, whichever the test is about.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

from helpers import ortho_scene, sphere_medium
from mi_hypertex.fit import FitError, fit, render_reference
from mi_hypertex.fit.fit import NotDependingError

RES = 12


def medium(alpha=0.6, density=6.0, albedo=0.7, profile="linear"):
    return sphere_medium(profile=profile, density=density, albedo=albedo, alpha=alpha,
                         perturbation={"type": "noise", "frequency": 1.5,
                                       "fractal": "fbm", "octaves": 2, "seed": 5})


def scene(res=RES, emitter=0.8, **kw):
    return ortho_scene(medium(**kw), res=res, spp=4, integrator="hypertexture_volpath",
                       max_depth=3, emitter=emitter)


def target(spp=1024, **kw):
    s = scene(**kw)
    return render_reference(s, spp, seed=4242, sensor=0)[..., :3]


@pytest.fixture(scope="module")
def truth_image():
    return target()


def test_albedo_by_its_short_name(truth_image):
    r = fit(scene(albedo=0.5), truth_image, "albedo", spp=4, max_spp=8, iterations=5)
    key = "container.interior_medium.albedo.value"
    assert r.names == [key] and r.short_names[key] == "albedo"
    # within 3 of its own standard errors (≈ 0.017 at 8 spp: a fixed 0.03 was ≈ 1.8 SE,
    # crossed by 1 of 8 seeds at the merged defaults), and the SE a sane size
    se = r.errors[key]
    assert 0 < se < 0.04 and abs(r.values[key] - 0.7) < 3 * se, (r.values[key], se)


def test_not_depending_is_reported_by_name_before_the_fit(truth_image):
    # profile='hard': σt = density where W > 0, so no derivative in α reaches the image;
    # density does reach it
    s = scene(profile="hard")
    with pytest.raises(NotDependingError, match="alpha") as e:
        fit(s, truth_image, "alpha,density", iterations=1)
    assert len(e.value.names) == 1 and e.value.names[0].endswith("interior_medium.alpha")
    assert "density" not in str(e.value).split("depend on")[1].split("Remove")[0]


def test_integer_and_unknown_names_are_errors(truth_image):
    with pytest.raises(FitError, match="seed.*not a continuous"):
        fit(scene(), truth_image, "perturbation.seed")
    with pytest.raises(FitError, match="unknown parameter 'albdo'.*albedo"):
        fit(scene(), truth_image, "albdo")


def test_error_bars_present_positive_and_cover(truth_image):
    r = fit(scene(alpha=0.45), truth_image, "alpha", spp=4, max_spp=32)
    key = "container.interior_medium.alpha"
    se = r.errors[key]
    assert np.isfinite(se) and se > 0
    assert abs(r.values[key] - 0.6) < max(4 * se, 0.006), (r.values, se)
    assert "±" in r.table()[0] and r.final_spp == 32
    assert r.log[-1]["event"].startswith("converged")


@pytest.mark.parametrize("start, opt", [(1.0, "lm"), (0.999999, "gauss-newton")])
def test_start_on_the_edge_of_the_range_gives_finite_values(start, opt):
    # albedo starts on its upper bound, the truth is just inside it
    img = target(spp=128, albedo=0.98)
    r = fit(scene(albedo=start), img, "albedo,alpha", optimizer=opt, spp=4, max_spp=4,
            iterations=3)
    vals = np.array(list(r.values.values()))
    assert np.all(np.isfinite(vals)) and np.all((vals > 0) & (vals < 1)), r.values
    assert all(np.isfinite(v) and v >= 0 for v in r.errors.values())


def test_four_parameters_within_three_percent():
    # scenes/fit_closeup.xml (a hypertexture_surface seen inside its silhouette, solid
    # noise albedo, prb): the surface's α and noise frequency, the albedo texture's
    # amplitude and the environment's radiance, each 8-10 % off
    import os
    from mi_hypertex import load_file
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                        "scenes", "fit_closeup.xml")

    def closeup(alpha, freq, amp, spp=4):
        return load_file(path, {"alpha": alpha, "frequency": freq, "albedo_amplitude": amp,
                                "resx": 16, "resy": 16, "spp": spp})
    img = np.array(mi.render(closeup(0.5, 1.5, 1.0, spp=256), seed=3))[..., :3]
    s = closeup(0.45, 1.62, 0.9)
    params = mi.traverse(s)
    rad = [k for k in params.keys() if k.endswith("radiance.value")][0]
    params[rad] = type(params[rad])(1.1)
    params.update()
    r = fit(s, img, "field.alpha,perturbation.frequency,reflectance.amplitude,radiance",
            spp=4, max_spp=16, iterations=8)
    truth = [0.5, 1.5, 1.0, 1.0]
    err = [abs(v - t) / t for v, t in zip(r.values.values(), truth)]
    assert max(err) < 0.03, (r.values, err, r.errors, r.message)
    assert all(e > 0 for e in r.errors.values())


def test_two_scenes_share_their_parameters(truth_image):
    # the same medium seen by two films (12² and 6²): one fit, the residuals stacked
    small = target(res=6)
    r = fit([scene(alpha=0.45), scene(res=6, alpha=0.45)], [truth_image, small], "alpha",
            spp=4, max_spp=8, iterations=5)
    a = list(r.values.values())[0]
    assert abs(a - 0.6) < max(4 * list(r.errors.values())[0], 0.03), r.values


def test_starts_and_film_levels(truth_image):
    from mi_hypertex.fit.strategies import fit_strategies
    r = fit_strategies(scene(alpha=0.45), truth_image, "alpha", starts=2, film_levels=2,
                       spp=4, max_spp=8, iterations=4)
    assert len(r.starts) == 2 and sum(s["kept"] for s in r.starts) == 1
    kept = [s for s in r.starts if s["kept"]][0]
    assert kept["loss"] == min(s["loss"] for s in r.starts)
    assert [st["film"] for st in r.stages] == ["6x6", "12x12"]
    # 4 iterations at ≤ 8 spp: the kept start is within its own error bar (starts 0.43,
    # 0.45, 0.47 measured 0.583 ± 0.037, 0.599 ± 0.022, 0.600 ± 0.026)
    (a,), (e,) = r.values.values(), r.errors.values()
    assert abs(a - 0.6) < max(3 * e, 0.03), (r.values, r.errors)


def test_cli_lm_reports_error_bars(tmp_path, capsys):
    import json
    import os

    from mi_hypertex import load_file
    from mi_hypertex.cli import main
    from mi_hypertex.images import write_image
    src = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                       "scenes", "fuzzy_ball.xml")
    small = {"resx": "12", "resy": "12"}
    truth = load_file(src, small)
    img = render_reference(truth, 128, seed=5, sensor=0)[..., :3]
    write_image(tmp_path / "t.exr", img)
    rc = main(["fit", src, "--target", str(tmp_path / "t.exr"), "--params", "alpha",
               "-D", "resx=12", "-D", "resy=12", "-D", "alpha=0.45", "--max-spp", "8",
               "--iterations", "3", "--time-budget", "600", "-q",
               "--report", str(tmp_path / "f.json")])
    assert rc == 0
    out = capsys.readouterr().out
    assert "alpha: 0.45 ->" in out and "±" in out
    assert "error bars: 4 independent pairs of Jacobians at 4 spp" in out
    data = json.loads((tmp_path / "f.json").read_text())
    assert data["optimizer"] == "lm" and all(v > 0 for v in data["errors"].values())
    assert data["error_cost"]["jacobians"] == 8 and data["error_cost"]["cpu_seconds"] > 0
    assert data["log"] and "spp" in data["log"][0]


@pytest.mark.parametrize("extra, want", [([], {"end_polish": True, "pairs_step": False}),
                                         (["--no-end-polish"], {"end_polish": False}),
                                         (["--pairs-step"], {"pairs_step": True}),
                                         (["--polish"], {"pairs_step": True})])
def test_cli_end_polish_and_pairs_step_switches(monkeypatch, extra, want):
    """``mi-hypertex fit --no-end-polish`` turns fit()'s end polish off, ``--pairs-step``
    (old name ``--polish``) is fit(pairs_step=True); the fit itself is not run (the
    arguments fit() would get are captured)."""
    import os

    import mi_hypertex.fit.strategies as strategies
    from mi_hypertex.cli import main
    seen = {}

    class Stop(Exception):
        pass

    def fake(*a, **kw):
        seen.update(kw)
        raise Stop
    monkeypatch.setattr(strategies, "fit_strategies", fake)
    src = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                       "scenes", "fuzzy_ball.xml")
    with pytest.raises(Stop):
        main(["fit", src, "--target", src, "--params", "alpha", "-D", "resx=4",
              "-D", "resy=4", "-q"] + extra)
    for k, v in want.items():
        assert seen[k] is v, (k, seen.get(k))


def test_cli_no_end_polish_is_refused_for_adam(capsys):
    import os

    from mi_hypertex.cli import main
    src = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                       "scenes", "fuzzy_ball.xml")
    rc = main(["fit", src, "--target", src, "--params", "alpha", "--optimizer", "adam",
               "--no-end-polish", "-q"])
    assert rc != 0
    assert "--no-end-polish applies to lm and gauss-newton only" in capsys.readouterr().err


@pytest.mark.parametrize("kw, match", [({"pairs_step": "yes"}, "pairs_step"),
                                       ({"polish": 1}, "polish"),
                                       ({"polish": False, "pairs_step": True}, "old name")])
def test_pairs_step_and_its_old_name_are_validated(kw, match):
    with pytest.raises(FitError, match=match):
        fit(None, None, "alpha", **kw)
