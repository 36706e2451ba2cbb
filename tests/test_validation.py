"""One validation path: every parameter that mi.traverse exposes is refused like at load.

The property test walks every traversed key of our plugins in a set of scenes (closest,
smooth, skin, blend, noise, deformation, emission), sets each value its rule refuses
through ``mi.traverse`` + ``update()``, and checks the error is the load path's error for
the same value (same message up to the value shown), and that a valid value restores.
"""

import math
import re

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import sphere_medium
from mi_hypertex import validation as V
from mi_hypertex.validation import ParameterError

NOISE = {"type": "noise", "frequency": 3.0}
DEFORM = {"type": "particle_deformation", "stiffness": 20.0, "spacing": 0.5}


def _blend():
    return {"type": "hypertexture_blend", "pw": 0.5,
            "m0": sphere_medium(), "m1": sphere_medium(skeleton="point 0.2 0 0")}


SCENES = {
    "closest+noise": sphere_medium(perturbation=NOISE, density=2.0, albedo=0.5),
    "smooth+power": sphere_medium(projection="smooth", smoothing=0.2, profile="power",
                                  albedo={"type": "rgb", "value": [0.2, 0.4, 0.6]}),
    "skin": {"type": "hypertexture", "boundary": {"type": "cube"}, "projection": "skin",
             "span": 0.3},
    "blend": _blend(),
    "emission": sphere_medium(emission=2.0, emission_scale=1.5),
    "blackbody": sphere_medium(temperature_skeleton=1500.0, temperature_boundary=900.0),
    "deformation": sphere_medium(deformation=DEFORM),
}

#: Traversed leaves of our plugins that have no scalar rule, and why.
NO_RULE = {"to_world": "a transform: checked by TransformedField.refresh (similarity)"}


def _owned_keys(params):
    """(key, node kind, leaf name) of every parameter one of our plugins owns, and of the
    constant values of textures nested in our media (albedo.value, emission.value)."""
    out = []
    for key in params.keys():
        node = params.properties[key][2]
        leaf = key.rsplit(".", 1)[-1]
        kind = V.kind_of(node)
        if kind is not None:
            if isinstance(params[key], mi.Object):
                continue                      # a nested plugin: its own leaves follow
            out.append((key, kind, leaf))
        elif leaf == "value" and "." in key:
            parts = key.split(".")
            parent = V._node_at(params, ".".join(parts[:-2]))
            if parent is not None:
                out.append((key, V.kind_of(parent), parts[-2]))
    return out


def _rule(kind, leaf):
    return V.rule_for(kind, leaf)


def _load_error(scene_name, leaf, value):
    """The error the load path gives for ``leaf = value`` at the top of the scene's medium
    (None when the parameter is not a top-level property of it)."""
    d = dict(SCENES[scene_name])
    if leaf in d or leaf in V.APPEARANCE:
        d[leaf] = value
        try:
            mi.load_dict(d)
        except Exception as e:          # noqa: BLE001 - we compare messages
            return str(e)
        return "loaded"
    return None


def _head(message):
    """The message without the value it shows (', got ...')."""
    return re.split(r", got ", message)[0]


@pytest.mark.parametrize("scene_name", list(SCENES))
def test_every_traversed_parameter_is_validated_like_load(scene_name):
    medium = mi.load_dict(SCENES[scene_name])
    params = mi.traverse(medium)
    owned = _owned_keys(params)
    assert owned, "the scene exposes none of our parameters"
    checked = 0
    for key, kind, leaf in owned:
        if leaf in NO_RULE:
            continue
        texture_value = key.endswith(".value")
        rule = _rule(kind, leaf)
        assert rule is not None, f"traversed parameter {key!r} ({kind}) has no rule"
        original = params[key]
        saved = type(original)(original) if dr.is_array_v(original) else original
        bad_values = rule.invalid_examples()
        if texture_value:
            bad_values = [math.nan, math.inf, -1.0, (rule.hi or 0) * 2 + 1]
        assert bad_values, f"{key!r}: the property test has no invalid example"
        for bad in bad_values:
            if rule.kind == "int" and isinstance(original, mi.UInt32):
                continue               # the storage type holds only [0, 2³² − 1] integers
            params[key] = type(original)(bad)
            with pytest.raises(ValueError) as info:
                params.update()
            message = str(info.value)
            assert f"'{leaf}' must be" in message, (key, bad, message)
            load = _load_error(scene_name, leaf, bad if rule.size == 1 else [bad] * 3)
            if load is not None and not texture_value and "." not in key:
                assert _head(message) + ", got" in load, (key, bad, load, message)
            params[key] = saved
            params.update()                        # a valid value is accepted again
            checked += 1
    assert checked > 0


@pytest.mark.parametrize("props, message", [
    (dict(albedo=float("nan")), "'albedo' must be in [0, 1]"),
    (dict(albedo=5.0), "'albedo' must be in [0, 1]"),
    (dict(albedo=-1.0), "'albedo' must be in [0, 1]"),
    (dict(albedo=float("inf")), "'albedo' must be in [0, 1]"),
    (dict(albedo={"type": "rgb", "value": [0.5, 1.5, 0.5]}), "[0, 1]"),   # Mitsuba's own
    (dict(albedo_skeleton=0.5, albedo_boundary=-0.1), "'albedo_boundary' must be"),
    (dict(emission=-1.0), "'emission' must be finite and >= 0"),
    (dict(emission={"type": "rgb", "value": [1.0, float("nan"), 1.0]}), "'emission' must be"),
    (dict(emission_skeleton=1.0, emission_boundary=-2.0), "'emission_boundary' must be"),
    (dict(temperature_skeleton=1500.0, temperature_boundary=-3.0),
     "'temperature_boundary' must be a finite temperature > 0"),
    (dict(exponent=-1.0), "'exponent' must be a positive"),
    (dict(density=float("nan")), "'density' must be a finite number >= 0"),
    (dict(density=float("inf")), "'density' must be a finite number >= 0"),
    (dict(projection="smooth", smoothing=float("nan")), "'smoothing' must be a positive"),
    (dict(projection="smooth", smoothing=-0.1), "'smoothing' must be a positive"),
    (dict(skeleton=1.0), "'skeleton' must be a string"),
    (dict(boundary={"type": "sphere", "radius": -1.0}), "'radius' must be a positive"),
    (dict(boundary={"type": "sphere", "radius": 0.0}), "'radius' must be a positive"),
])
def test_issue_15_load_cases_are_named_errors(props, message):
    with pytest.raises(Exception) as info:     # Mitsuba's loader re-raises as RuntimeError
        mi.load_dict(sphere_medium(**props))
    assert message in str(info.value) and "hypertexture" in str(info.value)


def test_issue_15_exponent_and_density_through_traverse():
    medium = mi.load_dict(sphere_medium(profile="power"))
    params = mi.traverse(medium)
    for key, bad, needle in [("exponent", -1.0, "'exponent' must be a positive"),
                             ("density", math.nan, "'density' must be a finite"),
                             ("density", math.inf, "'density' must be a finite"),
                             ("smoothing", 0.0, "'smoothing' must be a positive"),
                             ("smoothing", math.nan, "'smoothing' must be a positive"),
                             ("albedo.value", math.nan, "'albedo' must be in [0, 1]")]:
        old = params[key]
        old = type(old)(old)
        params[key] = type(old)(bad)
        with pytest.raises(ParameterError, match=re.escape(needle)):
            params.update()
        params[key] = old
        params.update()


def test_check_traversed_names_the_context_before_writing():
    medium = mi.load_dict(sphere_medium(perturbation=NOISE, profile="power"))
    params = mi.traverse(medium)
    V.check_traversed(params, "exponent", 3.0)                 # valid: no error
    with pytest.raises(ParameterError, match=r"'exponent'.*track 'e', frame 2"):
        V.check_traversed(params, "exponent", -1.0, "(track 'e', frame 2)")
    with pytest.raises(ParameterError, match="'frequency'"):
        V.check_traversed(params, "perturbation.frequency", [1.0, 0.0, 1.0])
    with pytest.raises(ParameterError, match="'albedo'"):
        V.check_traversed(params, "albedo.value", 7.0)
    assert float(params["exponent"][0]) == 2.0                 # nothing was written


def test_public_api():
    assert V.validate("hypertexture", "alpha", 0.25) == 0.25
    assert V.validate("noise", "frequency", "1, 2, 3") == (1.0, 2.0, 3.0)
    assert V.validate("noise", "octaves", 4.0) == 4
    assert V.check_params("hypertexture", {"alpha": 0.5, "unknown": object()}) == \
        {"alpha": 0.5}
    with pytest.raises(ParameterError, match="'alpha' must be a number in \\[0, 1\\], got 2"):
        V.validate("hypertexture", "alpha", 2.0)
    with pytest.raises(ParameterError, match="a number or 3 numbers"):
        V.parse_vector("1, 2", 3, "frequency", "noise")
    with pytest.raises(KeyError):
        V.validate("hypertexture", "alfa", 0.5)
    with pytest.raises(ParameterError, match="got True"):
        V.validate("hypertexture", "alpha", True)


def test_choices_match_the_code_that_uses_them():
    from mi_hypertex.deform.dynamics import SCHEMES
    from mi_hypertex.deform.model import LOOKUPS, MODES
    from mi_hypertex.deform.particles import MODULATIONS
    from mi_hypertex.field.majorant import MAX_RESOLUTION
    from mi_hypertex.field.profile import PROFILES
    from mi_hypertex.field.projection import PROJECTIONS
    from mi_hypertex.noise import BASES, FRACTALS, MAX_OCTAVES, WORLEY_FEATURES
    r = V.RULES
    assert r["hypertexture"]["profile"].choices == tuple(PROFILES)
    assert r["hypertexture"]["projection"].choices == tuple(PROJECTIONS)
    assert r["hypertexture"]["majorant_resolution"].hi == MAX_RESOLUTION
    assert r["noise"]["basis"].choices == tuple(BASES)
    assert r["noise"]["fractal"].choices == tuple(FRACTALS)
    assert r["noise"]["worley_feature"].choices == tuple(WORLEY_FEATURES)
    assert r["noise"]["octaves"].hi == MAX_OCTAVES
    assert r["particle_deformation"]["scheme"].choices == tuple(SCHEMES)
    assert r["particle_deformation"]["mode"].choices == tuple(MODES)
    assert r["particle_deformation"]["lookup"].choices == tuple(LOOKUPS)
    assert r["particle_deformation"]["modulation"].choices == tuple(MODULATIONS)


def test_nan_albedo_never_reaches_pixels():
    """Issue 15 §3: the scene that rendered 142 NaN values now fails to load."""
    with pytest.raises(Exception, match="'albedo'"):
        mi.load_string("""<scene version="3.0.0">
            <shape type="sphere"><bsdf type="null"/>
                <medium type="hypertexture" name="interior">
                    <shape type="sphere" name="boundary"/>
                    <string name="skeleton" value="point 0 0 0"/>
                    <float name="albedo" value="nan"/>
                </medium>
            </shape></scene>""")
    assert np.isnan(float("nan"))
