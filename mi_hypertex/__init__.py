"""mi-hypertex: Dischler's animated shape perturbation (hypertextures) as Mitsuba 3 plugins.

``import mi_hypertex`` checks that Dr.Jit can run (a usable LLVM, or CUDA), selects a
variant if none is active (``cuda_ad_rgb`` with a GPU, else ``llvm_ad_rgb``; override with
``$MI_HYPERTEX_VARIANT`` or :func:`set_variant`) and registers every plugin for it, again
whenever the variant changes.  Importing it twice is harmless.
"""

from __future__ import annotations

from ._env import LLVMError, check_llvm, default_variant, llvm_version  # noqa: F401

__version__ = "0.1.0"

import mitsuba as _mi

from . import plugins as _plugins


def set_variant(variant: str | None = None) -> str:
    """Activate ``variant`` (default: :func:`default_variant`) and register the plugins."""
    from ._env import check_variant
    variant = check_variant(variant or default_variant())
    if _mi.variant() != variant:
        _mi.set_variant(variant)
    _plugins.register_all()
    return variant


def _startup() -> None:
    """Select a variant if none (or a scalar one) is active and register the plugins."""
    current = _mi.variant()
    if current is None or current.startswith("scalar"):
        set_variant()
    else:
        from ._env import check_variant
        check_variant(current)
        _plugins.register_all()
    _plugins.follow_variant_changes()


def _deferred() -> bool:
    # The `mi-hypertex` console script starts things itself, after reading --variant,
    # so that a wrong LLVM becomes a one-line error instead of an import traceback.
    import os
    import sys
    return (os.environ.get("MI_HYPERTEX_DEFER_STARTUP") == "1"
            or os.path.basename(sys.argv[0] if sys.argv else "") == "mi-hypertex")


def ensure_started(variant: str | None = None) -> str:
    """Run the start-up now (used by the CLI after it parsed ``--variant``)."""
    if variant:
        set_variant(variant)
    else:
        _startup()
    _plugins.follow_variant_changes()
    return _mi.variant()


if not _deferred():
    _startup()

from .scene import load_file, load_dict, check_scene  # noqa: E402,F401
