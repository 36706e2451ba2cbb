"""Naming scene parameters: the one resolver from a user's name to an ``mi.traverse`` key,
used by timelines (:mod:`mi_hypertex.anim.timeline`) and fits (:mod:`mi_hypertex.fit`).

A name is, in this order of preference,

1. a key itself (``object_2.to_world``);
2. the one key that is the name once a trailing ``.value`` or ``.data`` is dropped
   (``bsdf.reflectance`` for ``bsdf.reflectance.value``);
3. the one key that ends in ``'.' + name`` (suffixes start at a ``.`` boundary:
   ``alpha``, ``perturbation.offset``), with or without that trailing ``.value``/``.data``.

An unknown name or an ambiguous one is a :class:`ParamKeyError` that lists the
candidates (the close matches, or the keys it matches).
"""

from __future__ import annotations

import difflib

__all__ = ["ParamKeyError", "resolve_key"]

_LEAVES = (".value", ".data")


class ParamKeyError(ValueError):
    """A parameter name that names no key, or more than one."""


def _keys(params) -> list[str]:
    return list(params.keys() if hasattr(params, "keys") else params)


def _bare(key: str) -> str:
    for leaf in _LEAVES:
        if key.endswith(leaf):
            return key[:-len(leaf)]
    return key


def resolve_key(params, name: str) -> str:
    """The ``mi.traverse`` key that ``name`` names (rules in the module docstring).
    ``params`` is an ``mi.SceneParameters`` (or any mapping, or an iterable of keys)."""
    keys = _keys(params)
    if name in keys:
        return name
    found = [k for k in keys if _bare(k) == name]
    if len(found) == 1:
        return found[0]
    if not found:
        found = [k for k in keys if k.endswith("." + name) or _bare(k).endswith("." + name)]
        if len(found) == 1:
            return found[0]
    if found:
        raise ParamKeyError(f"parameter name '{name}' is ambiguous; it matches "
                            + ", ".join(found) + " (give a longer suffix)")
    tails = {".".join(k.split(".")[i:]) for k in keys for i in range(1, len(k.split(".")))}
    close = difflib.get_close_matches(name, sorted(tails), n=4, cutoff=0.6)
    hint = f" Did you mean {', '.join(repr(c) for c in close)}?" if close else ""
    raise ParamKeyError(f"unknown parameter '{name}': no scene parameter is named "
                        f"'{name}' or ends in '.{name}'.{hint}")
