"""``mi-hypertex info``: versions, LLVM, CUDA, the variant and our plugins."""

from __future__ import annotations

import sys


def add_parser(sub, common) -> None:
    p = sub.add_parser("info", parents=[common], help="versions, LLVM, variant, plugins")
    p.set_defaults(func=run)


def registered_plugins() -> list[tuple[str, str, str]]:
    """(module, kind, name) of the plugins our modules register, found by replaying each
    module's ``register()`` with recording stand-ins for ``mi.register_*``."""
    import importlib

    import mitsuba as mi

    from .. import plugins

    kinds = [n for n in dir(mi) if n.startswith("register_")]
    found = []
    for module_name in plugins.PLUGIN_MODULES:
        module = importlib.import_module(f"{plugins.__name__}.{module_name}")
        saved = {k: getattr(mi, k) for k in kinds}
        seen = []
        try:
            for k in kinds:
                setattr(mi, k, lambda name, *a, _k=k, **kw: seen.append((_k[9:], name)))
            module.register()
        finally:
            for k, f in saved.items():
                setattr(mi, k, f)
        found += [(module_name, kind, name) for kind, name in seen] or \
            [(module_name, "?", "?")]
    return found


def run(args) -> int:
    import drjit as dr
    import mitsuba as mi

    from .. import __version__
    from .._env import cuda_usable, llvm_version
    llvm = llvm_version()
    print(f"mi-hypertex {__version__}")
    print(f"python      {sys.version.split()[0]}")
    print(f"mitsuba     {mi.__version__}")
    print(f"drjit       {dr.__version__}")
    print(f"LLVM        {'.'.join(map(str, llvm)) if llvm[0] >= 0 else 'not found'}")
    print(f"CUDA        {'usable' if cuda_usable() else 'not usable'}")
    print(f"variant     {mi.variant()}")
    print("plugins:")
    for module, kind, name in registered_plugins():
        print(f"  {name:24s} {kind:12s} (mi_hypertex.plugins.{module})")
    return 0
