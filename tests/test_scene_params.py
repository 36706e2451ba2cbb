"""The one traverse-key resolver (mi_hypertex.scene_params.resolve_key) as timelines and
fits see it: exact keys win, then a dot-aligned suffix with the trailing .value/.data
optional; unknown and ambiguous names list the candidates."""

import pytest

from mi_hypertex.scene_params import ParameterNameError, resolve_key

KEYS = ["a.to_world", "b.to_world", "a.interior_medium.alpha",
        "b.bsdf.reflectance.value", "c.bsdf.reflectance.value", "c.grid.data",
        "x.alpha", "y.x.alpha"]


def test_exact_key_wins_over_a_longer_key_with_that_suffix():
    assert resolve_key(KEYS, "x.alpha") == "x.alpha"
    assert resolve_key(KEYS, "a.to_world") == "a.to_world"


def test_trailing_value_or_data_may_be_dropped():
    assert resolve_key(KEYS, "b.bsdf.reflectance") == "b.bsdf.reflectance.value"
    assert resolve_key(KEYS, "grid") == "c.grid.data"
    assert resolve_key(KEYS, "c.bsdf.reflectance.value") == "c.bsdf.reflectance.value"


def test_unique_suffix_and_mappings():
    assert resolve_key(KEYS, "interior_medium.alpha") == "a.interior_medium.alpha"
    assert resolve_key(dict.fromkeys(KEYS), "grid.data") == "c.grid.data"


def test_ambiguous_and_unknown_names_list_candidates():
    with pytest.raises(ParameterNameError, match="ambiguous.*a.to_world.*b.to_world"):
        resolve_key(KEYS, "to_world")
    with pytest.raises(ParameterNameError, match="ambiguous.*b.bsdf.*c.bsdf"):
        resolve_key(KEYS, "reflectance")
    with pytest.raises(ParameterNameError, match="unknown parameter 'alhpa'.*'alpha'"):
        resolve_key(KEYS, "alhpa")
    with pytest.raises(ParameterNameError, match="unknown parameter 'pha'"):
        resolve_key(KEYS, "pha")          # suffixes are whole dot-separated components
