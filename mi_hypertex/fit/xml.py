"""Writing fitted values back into a Mitsuba XML scene file.

The rule: a traverse key ``<object path>.<property>`` (``….value`` of a nested rgb or
float texture names its parent property, e.g. ``albedo.value`` → ``albedo``) is mapped to
the XML element ``<float|rgb|vector|… name="<property>">`` whose enclosing elements best
match the object path (their ``name``/``id`` attributes and tags; ``interior_medium`` is
``name="interior"``; Mitsuba's generated ``object_…`` ids are ignored).  Then

* if the element's value is a ``$name`` reference, the ``<default name="name">`` is
  rewritten (every other use of that default changes too — by design, a default is one
  value);
* else the element's own ``value`` (or ``x``/``y``/``z``) attribute is rewritten.

``defaults`` (the CLI's ``-D``) are written into their ``<default>`` elements as well, so
the file reproduces the scene that was fitted.

Only the attribute values that change are rewritten, in the source text itself: every
other byte of the file (declaration, comments, layout, quoting, ``/>`` spacing,
entities) stays as it was, so the diff of a fit shows exactly the fitted values.

Limits: values set in an ``<include>``d file, through ``<ref>`` to an object defined
elsewhere with the same property name twice, or computed by Python, are not found; a key
matching two elements equally well is an error.  Comments and layout are kept.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
import xml.parsers.expat

from .params import FitError

__all__ = ["write_fitted"]

_VALUE_TAGS = {"float", "rgb", "vector", "point", "spectrum", "integer"}
_AXES = ("x", "y", "z")


def write_fitted(src, dst, values: dict, defaults: dict | None = None) -> list[str]:
    """Copy scene ``src`` to ``dst`` with ``values`` ({'key' or 'key[i]': θ}) written in.
    Returns one line per value saying where it went.  ``dst`` is written atomically."""
    try:
        with open(os.fspath(src), "rb") as f:
            data = f.read()
        root = ET.fromstring(data)
    except (OSError, ET.ParseError) as e:
        raise FitError(f"fit: cannot read scene '{src}' to write the fitted values: {e}") from e
    parents = {c: p for p in root.iter() for c in p}
    original = {e: dict(e.attrib) for e in root.iter()}
    report = []
    for name, value in (defaults or {}).items():
        d = _default(root, name)
        if d is not None:
            d.set("value", str(value))
    grouped: dict[str, dict] = {}
    for label, value in values.items():
        key, index = _split(label)
        grouped.setdefault(key, {})[index] = float(value)
    for key, comps in grouped.items():
        elem = _find(root, parents, key)
        for index, value in comps.items():
            report.append(_write(root, elem, key, index, value))
    from ..atomic import atomic_output
    with atomic_output(os.fspath(dst)) as tmp:
        with open(tmp, "wb") as f:
            f.write(_patched(data, root, original))
    return report


def _patched(data: bytes, root, original: dict) -> bytes:
    """``data`` with the attribute values that differ from ``original`` replaced in
    place (nothing else touched).  Elements are matched to their start tags by document
    order (ElementTree and expat see the same elements in the same order)."""
    starts = []
    parser = xml.parsers.expat.ParserCreate()
    parser.StartElementHandler = lambda *a: starts.append(parser.CurrentByteIndex)
    parser.Parse(data, True)
    elems = list(root.iter())
    assert len(elems) == len(starts)
    edits = []                                # (start, end, new bytes)
    for elem, start in zip(elems, starts):
        for attr, value in elem.attrib.items():
            if original[elem].get(attr) == value:
                continue
            tag_end = _tag_end(data, start)
            m = re.compile(rb"\s" + re.escape(attr.encode()) + rb"\s*=\s*(\"[^\"]*\"|'[^']*')"
                           ).search(data, start, tag_end)
            if m is None:
                raise FitError(f"fit: cannot locate attribute '{attr}' of <{elem.tag}> "
                               "in the scene file to rewrite it")
            edits.append((m.start(1) + 1, m.end(1) - 1, _escape(value).encode("utf-8")))
    out = bytearray(data)
    for a, b, new in sorted(edits, reverse=True):
        out[a:b] = new
    return bytes(out)


def _tag_end(data: bytes, start: int) -> int:
    """Index of the '>' closing the start tag at ``start`` (quotes respected)."""
    quote = None
    for i in range(start, len(data)):
        c = data[i:i + 1]
        if quote:
            if c == quote:
                quote = None
        elif c in (b'"', b"'"):
            quote = c
        elif c == b">":
            return i
    return len(data)


def _escape(value: str) -> str:
    return (value.replace("&", "&amp;").replace("<", "&lt;").replace('"', "&quot;")
            .replace("'", "&apos;"))


def _split(label: str):
    if label.endswith("]") and "[" in label:
        key, idx = label[:-1].rsplit("[", 1)
        return key, int(idx)
    return label, None


def _tokens(elem) -> set[str]:
    out = {elem.tag}
    for attr in ("name", "id"):
        v = elem.get(attr)
        if v:
            out |= {v, f"{v}_medium"}
    return out


def _find(root, parents, key: str):
    parts = key.split(".")
    prop = parts[-2] if parts[-1] == "value" and len(parts) > 1 else parts[-1]
    path = [p for p in parts[:-1 if parts[-1] != "value" else -2]
            if not p.startswith("object_")]
    candidates = [e for e in root.iter() if e.tag in _VALUE_TAGS and e.get("name") == prop
                  and parents.get(e) is not None and parents[e].tag != "scene"]
    if not candidates:
        raise FitError(f"fit: cannot write '{key}' into the scene file: no element "
                       f"<... name=\"{prop}\"> found (see mi_hypertex.fit.xml for the rule)")

    def score(e):
        tokens, p = set(), parents.get(e)
        while p is not None:
            tokens |= _tokens(p)
            p = parents.get(p)
        return sum(t in tokens for t in path)
    scores = [score(e) for e in candidates]
    best = max(scores)
    winners = [e for e, s in zip(candidates, scores) if s == best]
    if len(winners) > 1:
        raise FitError(f"fit: cannot write '{key}' into the scene file: {len(winners)} "
                       f"elements named '{prop}' match it equally well; give the objects "
                       "ids or edit the file by hand")
    return winners[0]


def _default(root, name):
    for d in root.iter("default"):
        if d.get("name") == name:
            return d
    return None


def _numbers(text: str) -> list[str]:
    return [t for t in text.replace(",", " ").split() if t]


def _write(root, elem, key, index, value) -> str:
    v = f"{value:.9g}"
    attrs = [a for a in _AXES if elem.get(a) is not None]
    if attrs:                                       # <vector x= y= z=>
        targets = _AXES if index is None else (_AXES[index],)
        where = []
        for a in targets:
            where.append(_set_attr(root, elem, a, v, None))
        return f"{key}{'' if index is None else f'[{index}]'} = {v} -> " + ", ".join(where)
    return f"{key}{'' if index is None else f'[{index}]'} = {v} -> " + \
        _set_attr(root, elem, "value", v, index)


def _set_attr(root, elem, attr, v, index) -> str:
    text = elem.get(attr, "")
    holder, what = elem, f"<{elem.tag} name=\"{elem.get('name')}\"> {attr}"
    if text.strip().startswith("$"):
        name = text.strip()[1:]
        d = _default(root, name)
        if d is None:
            raise FitError(f"fit: the scene uses ${name} but declares no <default "
                           f"name=\"{name}\">")
        holder, attr, text, what = d, "value", d.get("value", ""), f"<default name=\"{name}\">"
    nums = _numbers(text)
    if index is None or len(nums) <= 1:
        if index is not None and len(nums) <= 1:   # one number standing for 3: expand
            nums = (nums or ["0"]) * 3
            nums[index] = v
            holder.set(attr, ", ".join(nums))
        else:
            holder.set(attr, v)
    else:
        nums[index] = v
        holder.set(attr, ", ".join(nums))
    return what
