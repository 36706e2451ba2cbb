"""Optional imports name their extra; .toml is read with tomllib or tomli."""

import sys

import pytest

from mi_hypertex.extras import EXTRAS, MissingExtraError, require, toml_loader


def test_missing_module_names_the_extra():
    with pytest.raises(MissingExtraError, match=r"pip install 'mi-hypertex\[surface\]'") as e:
        require("skimage_not_installed_here", "surface", "the hard surface")
    assert isinstance(e.value, ImportError) and "the hard surface needs" in str(e.value)
    # the extra is looked up from the top-level module when not given
    assert EXTRAS["skimage"][0] == "surface" and EXTRAS["xuvdb"][0] == "vdb"
    assert require("json").dumps([1]) == "[1]"


def test_toml_loader_by_python_version():
    mod = toml_loader()
    assert mod.__name__ == ("tomllib" if sys.version_info >= (3, 11) else "tomli")
    assert mod.loads('a = 1\n[b]\nc = "x"') == {"a": 1, "b": {"c": "x"}}
