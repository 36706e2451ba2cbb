"""Names users type for scene parameters: the one resolver of ``mi.traverse`` keys.

Fits, timelines and ``-D``-style overrides name a parameter the way a user reads the
scene (``alpha``, ``albedo``, ``perturbation.frequency``), not by its full traverse key
(``container.interior_medium.albedo.value``).  :func:`resolve_key` maps one to the other:

1. the exact key;
2. else the unique key that equals the name once its trailing ``.value`` / ``.data``
   parts are dropped from the key (``albedo`` → ``m.albedo.value``, ``radiance`` →
   ``emitter.radiance.value``), compared as dot-aligned suffixes;
3. else the unique key of which the name is a dot-aligned suffix
   (``interior_medium.alpha``, ``frequency``).

No match, or several at the first step that matches at all, raises
:class:`ParameterNameError` listing the candidates (or the closest names).
"""

from __future__ import annotations

import difflib

__all__ = ["ParameterNameError", "resolve_key", "short_name"]

_TRAILING = (".value", ".data")


class ParameterNameError(ValueError):
    """A parameter name that names no key, or more than one."""


def _strip(key: str) -> str:
    """``key`` without its trailing ``.value`` / ``.data`` parts (a homogeneous medium's
    ``sigma_t.value.value`` is ``sigma_t``)."""
    changed = True
    while changed:
        changed = False
        for t in _TRAILING:
            if key.endswith(t) and len(key) > len(t):
                key, changed = key[: -len(t)], True
    return key


def _suffix(key: str, name: str) -> bool:
    return key == name or key.endswith("." + name)


def resolve_key(params, name: str, what: str = "parameter") -> str:
    """The ``mi.traverse`` key of ``params`` (a SceneParameters or any iterable of keys)
    that ``name`` names (rules in the module docstring)."""
    keys = list(params.keys()) if hasattr(params, "keys") else list(params)
    name = str(name).strip()
    if not name:
        raise ParameterNameError(f"empty {what} name")
    if name in keys:
        return name
    # step 2: a dot-aligned suffix of the key once a trailing .value/.data is dropped
    found = [k for k in keys if _suffix(_strip(k), name)]
    if len(found) == 1:
        return found[0]
    # step 3: a dot-aligned suffix of the key itself (e.g. 'albedo.value')
    if not found:
        found = [k for k in keys if _suffix(k, name)]
        if len(found) == 1:
            return found[0]
    if found:
        raise ParameterNameError(
            f"{what} name '{name}' is ambiguous; it matches " + ", ".join(found)
            + ". Give a longer suffix (e.g. '" + _longer(found[0], name) + "').")
    tails = {".".join(k.split(".")[i:]): k for k in keys
             for i in range(len(k.split(".")))}
    tails.update({_strip(t): k for t, k in list(tails.items())})
    close = difflib.get_close_matches(name, list(tails), n=6, cutoff=0.6)
    near = [k for k in keys if name.split(".")[-1] in k]
    hint = ""
    if close:
        hint = " Did you mean " + ", ".join(repr(c) for c in close) + "?"
    elif near:
        hint = " Similar keys: " + ", ".join(near[:8]) + "."
    raise ParameterNameError(f"unknown {what} '{name}': no mi.traverse key is named so "
                             f"(a key, or a dot-aligned suffix of one, '.value' "
                             f"optional).{hint}")


def short_name(key: str, keys) -> str:
    """The shortest dot-aligned suffix of ``key`` (``.value`` dropped) that
    :func:`resolve_key` maps back to ``key`` among ``keys``: what a report shows."""
    keys = list(keys)
    parts = _strip(key).split(".")
    for i in range(len(parts) - 1, -1, -1):
        cand = ".".join(parts[i:])
        try:
            if resolve_key(keys, cand) == key:
                return cand
        except ParameterNameError:
            continue
    return key


def _longer(key: str, name: str) -> str:
    parts = _strip(key).split(".")
    n = len(name.split("."))
    return ".".join(parts[-(n + 1):])
