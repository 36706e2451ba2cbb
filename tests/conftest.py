import importlib
import importlib.metadata
import os
import time

import pytest

import mi_hypertex  # selects the variant and registers the plugins

#: Seed of the "fresh" values some tests need (values never used in an earlier run, so a
#: literal baked into a kernel shows up as a compilation instead of hiding in Dr.Jit's
#: disk cache).  New every run, printed in the header; MI_HYPERTEX_FRESH_SEED=N
#: reproduces a run.
FRESH_SEED = int(os.environ.get("MI_HYPERTEX_FRESH_SEED", time.time_ns() % (1 << 32)))
os.environ.setdefault("MI_HYPERTEX_FRESH_SEED", str(FRESH_SEED))


def pytest_report_header(config):
    return [f"fresh seed: {FRESH_SEED} (MI_HYPERTEX_FRESH_SEED={FRESH_SEED} reproduces)"]


# -- an installed extra whose tests would be skipped is a failure, not a green run ------
_importorskip = pytest.importorskip


def _installed(modname: str) -> list[str]:
    """The installed distributions that provide the top-level module ``modname``."""
    top = modname.split(".")[0]
    try:
        return importlib.metadata.packages_distributions().get(top, [])
    except Exception:                                    # pragma: no cover
        return []


def strict_importorskip(modname, minversion=None, reason=None, **kw):
    """``pytest.importorskip`` that skips only when the package is not installed at all
    (or MI_HYPERTEX_ALLOW_SKIP=1): an installed extra that fails to import, or is too
    old, fails the run instead of silently skipping its tests."""
    dists = _installed(modname)
    if not dists or os.environ.get("MI_HYPERTEX_ALLOW_SKIP") == "1":
        return _importorskip(modname, minversion=minversion, reason=reason, **kw)
    module = importlib.import_module(modname)            # an ImportError fails the run
    if minversion is not None:
        version = getattr(module, "__version__", None)
        if version is not None:
            from packaging.version import Version
            if Version(version) < Version(minversion):
                pytest.fail(f"{modname} {version} is installed ({', '.join(dists)}) but "
                            f"the tests need >= {minversion}", pytrace=False)
    return module


pytest.importorskip = strict_importorskip
