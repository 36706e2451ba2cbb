"""The plugin parameter tables: read from the plugins' docstrings (Mitsuba's
``.. pluginparameters::`` form or a ``.. list-table::`` with a Parameter/Type/Default/
Meaning header), printed as the README's Markdown tables, and compared with the README
(``tests/test_docs.py``: a parameter documented in one place and not the other fails).

    python scripts/plugin_tables.py            # every plugin's table, Markdown
    python scripts/plugin_tables.py noise      # one plugin
"""

from __future__ import annotations

import importlib
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: plugin name -> (module, class, README heading)
PLUGINS = {
    "hypertexture": ("mi_hypertex.plugins.medium", "HypertextureMedium",
                     "### Medium `hypertexture`"),
    "hypertexture_blend": ("mi_hypertex.plugins.blend_medium", "HypertextureBlendMedium",
                           "### Medium `hypertexture_blend`"),
    "particle_deformation": ("mi_hypertex.plugins.deformation", "ParticleDeformationTexture",
                             "### Texture `particle_deformation`"),
    "noise": ("mi_hypertex.plugins.noise_texture", "NoiseTexture", "### Texture `noise`"),
    "noise_volume": ("mi_hypertex.plugins.noise_volume", "NoiseVolume",
                     "### Volume `noise_volume`"),
    "hypertexture_surface": ("mi_hypertex.plugins.surface_shape", "HypertextureSurface",
                             "### Shape `hypertexture_surface`"),
    "hypertexture_raymarch": ("mi_hypertex.plugins.raymarch", "HypertextureRaymarch",
                              "### Integrator `hypertexture_raymarch`"),
    "hypertexture_volpath": ("mi_hypertex.plugins.volpath", "HypertextureVolpath",
                             "### Integrator `hypertexture_volpath`"),
}

_ROW = re.compile(r"^(\s*)\* - ?(.*)$")
_CELL = re.compile(r"^(\s*)- ?(.*)$")


def docstring(plugin: str) -> str:
    module, cls, _ = PLUGINS[plugin]
    import mitsuba as mi
    if mi.variant() is None:
        import mi_hypertex
        mi_hypertex.ensure_started()
    return getattr(importlib.import_module(module), cls).__doc__ or ""


def docstring_rows(text: str) -> list[dict]:
    """Rows of the first parameter table of an RST docstring: dicts with ``names``
    (list), ``type``, ``default`` (None in the pluginparameters form, where the default
    is in the description), ``meaning``."""
    lines = text.splitlines()
    start = next((i for i, l in enumerate(lines)
                  if ".. pluginparameters::" in l or ".. list-table::" in l), None)
    if start is None:
        return []
    form = "plugin" if "pluginparameters" in lines[start] else "list"
    rows, cells, indent = [], None, None
    for line in lines[start + 1:]:
        m = _ROW.match(line)
        if m:
            cells = [m.group(2).strip()]
            indent = len(m.group(1))
            rows.append(cells)
            continue
        if cells is None:
            if line.strip() and not line.strip().startswith(":"):
                continue
            continue
        if line.strip() == "":
            continue
        lead = len(line) - len(line.lstrip())
        if lead <= indent:                      # the table ended
            break
        c = _CELL.match(line)
        if c and len(c.group(1)) == indent + 2:
            cells.append(c.group(2).strip())
        else:
            cells[-1] = (cells[-1] + " " + line.strip()).strip()
    out = []
    for cells in rows:
        if form == "list":
            if cells[0].lower() == "parameter":
                continue
            cells = (cells + [""] * 4)[:4]
            out.append({"names": _names(cells[0]), "type": _rst(cells[1]),
                        "default": _rst(cells[2]), "meaning": _rst(cells[3])})
        else:
            cells = (cells + [""] * 4)
            meaning = _rst(cells[2])
            if cells[3].strip():
                meaning += f" ({_rst(cells[3])})"
            out.append({"names": _names(cells[0]), "type": _rst(cells[1]), "default": None,
                        "meaning": meaning})
    return out


def markdown_table(rows: list[dict]) -> str:
    with_default = any(r["default"] is not None for r in rows)
    head = "| parameter | type | default | meaning |\n|---|---|---|---|" if with_default \
        else "| parameter | type | meaning |\n|---|---|---|"
    body = []
    for r in rows:
        names = ", ".join(n if n.startswith("(") else f"`{n}`" for n in r["names"])
        cols = [names, r["type"]] + ([r["default"] or ""] if with_default else []) + \
            [r["meaning"]]
        body.append("| " + " | ".join(c.replace("|", "\\|") for c in cols) + " |")
    return "\n".join([head, *body])


def readme_rows(readme: str, heading: str) -> list[list[str]] | None:
    """Parameter names of the first Markdown table under ``heading`` (up to the next
    heading of the same or a higher level), one list per row; None without a table."""
    lines = readme.splitlines()
    try:
        i = lines.index(heading)
    except ValueError:
        return None
    level = len(heading) - len(heading.lstrip("#"))
    table, started = [], False
    for line in lines[i + 1:]:
        if line.startswith("#") and len(line) - len(line.lstrip("#")) <= level:
            break
        if line.startswith("|"):
            started = True
            table.append(line)
        elif started:
            break                     # a table ends at its first non-table line
    if not table:
        return None
    rows = []
    for line in table[2:]:            # header, separator
        first = line.strip().strip("|").split("|")[0]
        rows.append(_names(first))
    return rows


def _names(cell: str) -> list[str]:
    cell = _rst(cell)
    if cell.startswith("("):
        return [cell]
    return [n.strip().strip("`").strip() for n in cell.split(",") if n.strip()]


def _rst(text: str) -> str:
    text = re.sub(r"\|(\w+)\|", r"\1", text)          # |float| -> float
    text = re.sub(r":math:`([^`]*)`", r"\1", text)
    text = re.sub(r":\w+:`([^`]*)`", r"`\1`", text)
    text = text.replace("``", "`")
    return re.sub(r"\s+", " ", text).strip()


def main(argv: list[str]) -> int:
    sys.path.insert(0, str(ROOT))
    for plugin in argv or list(PLUGINS):
        print(f"{PLUGINS[plugin][2]}\n\n{markdown_table(docstring_rows(docstring(plugin)))}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
