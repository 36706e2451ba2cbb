"""Plugin registration.

Each plugin module defines its class against the *active* variant's ``mi.Medium``/
``mi.Texture``/… and registers it when imported.  On a variant change we re-import the
modules (as Mitsuba does for its own Python integrators) so that the classes derive from
the new variant's bases.
"""

from __future__ import annotations

import importlib
import warnings

import mitsuba as mi

#: Plugin modules, in registration order (a nested plugin before the ones that use it).
PLUGIN_MODULES = (
    "noise_texture",
    "noise_volume",
    "deformation",
    "medium",
    "blend_medium",
    "surface_shape",
    "raymarch",
    "volpath",
)

_registered_for: str | None = None   # variant the plugins are currently registered for
_callback_installed = False


def register_all() -> None:
    """Register every plugin for the active variant; a no-op when already done."""
    global _registered_for
    variant = mi.variant()
    if variant is None or variant == _registered_for:
        return
    if variant.startswith("scalar"):
        warnings.warn(f"mi_hypertex: plugins are not available in variant '{variant}'"
                      " (they need a JIT variant such as llvm_ad_rgb).", stacklevel=2)
        return
    from .._env import check_variant
    check_variant(variant)
    for name in PLUGIN_MODULES:
        module = importlib.import_module(f"{__name__}.{name}")
        # A module's classes derive from the bases of the variant it was imported under.
        if getattr(module, "_built_for_variant", variant) != variant:
            module = importlib.reload(module)
        module._built_for_variant = variant
        module.register()
    _registered_for = variant


def follow_variant_changes() -> None:
    """Re-register the plugins whenever Mitsuba's variant changes."""
    global _callback_installed
    if _callback_installed:
        return
    mi.detail.add_variant_callback(lambda *args: register_all())
    _callback_installed = True
