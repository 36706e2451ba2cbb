"""Start-up checks: a usable LLVM for Dr.Jit and the choice of Mitsuba variant.

Dr.Jit 1.5 compiles its CPU kernels with the system's libLLVM.  With LLVM 14 or 15
(Debian 12's default) the first kernel that uses ``dr.maximum`` aborts the whole process
(``LLVM ERROR: Cannot select ... fmaximum``), with no Python exception.  We therefore ask
Dr.Jit which LLVM it loaded *before any kernel runs* and refuse politely.
"""

from __future__ import annotations

import os

#: Oldest LLVM major version that Dr.Jit 1.5 compiles our kernels with.
MIN_LLVM_MAJOR = 16

#: Environment variable that overrides the default variant.
VARIANT_ENV = "MI_HYPERTEX_VARIANT"

#: Variants the plugins support, in order of preference.
SUPPORTED_VARIANTS = ("cuda_ad_rgb", "llvm_ad_rgb", "cuda_ad_spectral", "llvm_ad_spectral",
                      "cuda_ad_mono", "llvm_ad_mono")

INSTALL_HINT = (
    "Install a newer LLVM, e.g. on Debian/Ubuntu: `apt-get install libllvm19` "
    "(or point DRJIT_LIBLLVM_PATH at a libLLVM.so of version >= 16)."
)


class LLVMError(ImportError):
    """No LLVM that Dr.Jit can safely use was found."""


def llvm_version() -> tuple[int, int, int]:
    """The version of the libLLVM that Dr.Jit loaded, (-1, -1, -1) when none."""
    import drjit as dr
    return tuple(dr.detail.llvm_version())


def check_llvm() -> tuple[int, int, int]:
    """Raise :class:`LLVMError` unless Dr.Jit's LLVM backend is usable (version >= 16).

    Safe to call before any kernel: asking for the version loads the library but
    compiles nothing.
    """
    version = llvm_version()
    if version[0] < 0:
        raise LLVMError(
            "mi_hypertex: Dr.Jit found no LLVM shared library, so the CPU variant "
            f"llvm_ad_rgb cannot run. {INSTALL_HINT}")
    if version[0] < MIN_LLVM_MAJOR:
        found = ".".join(map(str, version))
        raise LLVMError(
            f"mi_hypertex: Dr.Jit loaded LLVM {found}, but Dr.Jit 1.5 needs LLVM >= "
            f"{MIN_LLVM_MAJOR}: with LLVM 14/15 its first kernel aborts the process "
            f"('LLVM ERROR: Cannot select ... fmaximum'). {INSTALL_HINT}")
    return version


def cuda_usable() -> bool:
    """True when Dr.Jit can use a CUDA device."""
    import drjit as dr
    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # pragma: no cover - depends on the driver
        return False


def default_variant() -> str:
    """``$MI_HYPERTEX_VARIANT`` if set, else ``cuda_ad_rgb`` with a usable GPU, else
    ``llvm_ad_rgb``."""
    requested = os.environ.get(VARIANT_ENV, "").strip()
    if requested:
        return requested
    return "cuda_ad_rgb" if cuda_usable() else "llvm_ad_rgb"


def check_variant(variant: str) -> str:
    """Validate ``variant`` for our plugins and make sure its backend can run."""
    if variant not in SUPPORTED_VARIANTS:
        raise ValueError(
            f"mi_hypertex: variant '{variant}' is not supported; the plugins need a JIT "
            f"variant, one of {', '.join(SUPPORTED_VARIANTS)}.")
    if variant.startswith("llvm"):
        check_llvm()
    elif not cuda_usable():
        raise RuntimeError(
            f"mi_hypertex: variant '{variant}' needs a CUDA device, and Dr.Jit found none. "
            "Use llvm_ad_rgb instead.")
    return variant
