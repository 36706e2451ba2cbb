"""The README's plugin tables against the plugins' docstrings (either docstring form:
Mitsuba's ``pluginparameters`` or a ``list-table``): every registered plugin has a README
section with one unbroken table, and both list the same parameters."""

import importlib.util
from pathlib import Path

import mitsuba as mi
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tables():
    spec = importlib.util.spec_from_file_location("plugin_tables",
                                                  ROOT / "scripts" / "plugin_tables.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


pt = _tables()


def _norm(names):
    return {"(nested)" if n.startswith("(") else n for n in names}


def test_every_registered_plugin_is_documented(monkeypatch):
    # record what each plugin module registers
    import importlib
    from mi_hypertex import plugins
    registered = set()
    for kind in ("medium", "texture", "shape", "integrator", "volume", "phase"):
        if hasattr(mi, f"register_{kind}"):
            monkeypatch.setattr(mi, f"register_{kind}",
                                lambda name, *a, **k: registered.add(name))
    for name in plugins.PLUGIN_MODULES:
        importlib.import_module(f"mi_hypertex.plugins.{name}").register()
    assert registered == set(pt.PLUGINS), registered ^ set(pt.PLUGINS)


@pytest.mark.parametrize("plugin", sorted(pt.PLUGINS))
def test_readme_table_lists_the_docstring_parameters(plugin):
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    heading = pt.PLUGINS[plugin][2]
    rows = pt.readme_rows(readme, heading)
    assert rows is not None, f"README: no table under {heading!r}"
    doc = pt.docstring_rows(pt.docstring(plugin))
    assert doc, f"{plugin}: no parameter table in the docstring"
    in_readme = _norm(n for r in rows for n in r)
    in_doc = _norm(n for r in doc for n in r["names"])
    assert in_readme == in_doc, (f"{plugin}: only in the README {sorted(in_readme - in_doc)}, "
                                 f"only in the docstring {sorted(in_doc - in_readme)}")


def test_table_parsers_on_both_forms():
    plugin_form = '''
    .. pluginparameters::

     * - basis
       - |string|
       - ``perlin`` or
         ``worley``.
     * - gain, lacunarity
       - |float|
       - Ratio.
       - |exposed|

    After the table.
    '''
    list_form = '''
    .. list-table::
       :header-rows: 1

     * - Parameter
       - Type
       - Default
       - Meaning
     * - alpha
       - float
       - 0.5
       - Depth.
    '''
    a = pt.docstring_rows(plugin_form)
    assert [r["names"] for r in a] == [["basis"], ["gain", "lacunarity"]]
    assert a[0]["meaning"] == "`perlin` or `worley`." and "exposed" in a[1]["meaning"]
    b = pt.docstring_rows(list_form)
    assert b == [{"names": ["alpha"], "type": "float", "default": "0.5", "meaning": "Depth."}]
    # a blank line inside a Markdown table ends it: the rows after it are not seen
    broken = "### X\n\n| parameter | type |\n|---|---|\n| `a` | f |\n\n| `b` | f |\n"
    assert pt.readme_rows(broken, "### X") == [["a"]]
    assert mi.variant() is not None
