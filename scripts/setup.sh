#!/usr/bin/env bash
# Set up mi-hypertex on Debian 12/13 (or Ubuntu): system packages, .venv, editable install.
#
#   bash scripts/setup.sh
#
# Idempotent: with everything in place it only checks, in a few seconds.
#  * apt-get installs what is missing (apt-get update runs once, only if needed):
#      - python3-venv / python3-pip when `python3 -m venv` cannot create a venv;
#      - libllvm19 when no libLLVM of version >= 16 is installed: Dr.Jit 1.5 compiles its
#        CPU kernels with the system libLLVM, and with LLVM 14/15 (Debian 12's default)
#        the first kernel aborts the process.
#  * creates .venv in the repository root if missing (override the interpreter: PYTHON=...);
#  * pip install -e '.[test]' (skipped when pyproject.toml has not changed since the last
#    successful run and the package is installed);
#  * checks that Dr.Jit loads an LLVM >= 16.
# Runs as root, or through sudo when available.
set -euo pipefail

SELF="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/$(basename "${BASH_SOURCE[0]}")"
ROOT="$(cd "$(dirname "$SELF")/.." && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
PY="${PYTHON:-python3}"
MIN_LLVM=16
STAMP="$VENV/.mi-hypertex-setup"

say() { echo "setup: $*"; }
die() { echo "setup: ERROR: $*" >&2; exit 1; }

# Run a command with its output in a log; show the log only when it fails.
quiet() {
    local log
    log="$(mktemp)"
    if ! "$@" >"$log" 2>&1; then
        echo "setup: ERROR: command failed: $*" >&2
        tail -n 60 "$log" >&2
        rm -f "$log"
        exit 1
    fi
    rm -f "$log"
}

SUDO=()
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then SUDO=(sudo); fi
fi

APT_UPDATED=0
apt_update() {
    command -v apt-get >/dev/null 2>&1 || die "need to install system packages, but apt-get is not available; install them by hand (see README)"
    if [ "$(id -u)" -ne 0 ] && [ ${#SUDO[@]} -eq 0 ]; then
        die "need to install system packages with apt-get, but not root and no sudo"
    fi
    if [ "$APT_UPDATED" -eq 0 ]; then
        say "apt-get update"
        quiet "${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get update
        APT_UPDATED=1
    fi
}
apt_install() {
    apt_update
    say "apt-get install $*"
    quiet "${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive \
        apt-get install -y --no-install-recommends "$@"
}

# libllvm19 (Debian 12 and 13 both have it), else the oldest libllvmNN >= 16 on offer
# (the closest to what Dr.Jit 1.5 was tested with).
# Call apt_update first (in this shell: $(...) is a subshell).
llvm_package() {
    if apt-cache show libllvm19 >/dev/null 2>&1; then echo libllvm19; return; fi
    apt-cache pkgnames libllvm 2>/dev/null | sed -nE 's/^libllvm([0-9]+)$/\1/p' |
        sort -n | awk -v min="$MIN_LLVM" '$1 >= min && !v { v = $1 } END { if (v) print "libllvm" v }' || true
}

# Newest major version among the installed libLLVM shared libraries (0 if none), from the
# file names: libLLVM-15.so.1, libLLVM-14.0.6.so.1, libLLVM.so.19.1, libLLVM-19.so ...
system_llvm_major() {
    local best=0 f base v
    for f in /usr/lib/*/libLLVM*.so* /usr/lib/libLLVM*.so* /usr/lib/llvm-*/lib/libLLVM*.so*; do
        [ -e "$f" ] || continue
        base="${f##*/}"
        v="$(printf '%s\n' "$base" | sed -nE 's/^libLLVM(-|\.so\.)([0-9]+).*/\2/p')"
        [ -n "$v" ] && [ "$v" -gt "$best" ] && best="$v"
    done
    echo "$best"
}

# ------------------------------------------------------------------ system packages
need=()
if [ ! -x "$VENV/bin/python" ]; then
    command -v "$PY" >/dev/null 2>&1 || need+=(python3 python3-venv python3-pip)
fi
if [ -z "${DRJIT_LIBLLVM_PATH:-}" ] && [ "$(system_llvm_major)" -lt "$MIN_LLVM" ]; then
    apt_update
    pkg="$(llvm_package)"
    [ -n "$pkg" ] || die "no libllvm package of version >= $MIN_LLVM in apt's sources"
    need+=("$pkg")
fi
# The real OpenVDB library (Debian's python3-openvdb, for the system's python3): the
# tests read the exported .vdb files with it, from /usr/bin/python3 (optional: skipped
# where the package does not exist).
if [ -z "${MI_HYPERTEX_NO_OPENVDB:-}" ] && [ -x /usr/bin/python3 ] &&
        command -v apt-get >/dev/null 2>&1 && { [ "$(id -u)" -eq 0 ] || [ ${#SUDO[@]} -gt 0 ]; } &&
        ! /usr/bin/python3 -c 'import pyopenvdb' >/dev/null 2>&1; then
    apt_update
    if apt-cache show python3-openvdb >/dev/null 2>&1; then need+=(python3-openvdb); fi
fi
if [ ${#need[@]} -gt 0 ]; then
    apt_install "${need[@]}"
fi
if [ -z "${DRJIT_LIBLLVM_PATH:-}" ] && [ "$(system_llvm_major)" -lt "$MIN_LLVM" ]; then
    die "no libLLVM >= $MIN_LLVM in /usr/lib/*/ even after installing ${pkg:-it}"
fi

# ---------------------------------------------------------------------- virtualenv
if [ -x "$VENV/bin/python" ] && ! "$VENV/bin/python" -c 'import sys' >/dev/null 2>&1; then
    say "$VENV is broken (its interpreter does not run): recreating it"
    rm -rf "$VENV"
fi
if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 10))' ||
        die "$PY is $("$PY" -V 2>&1); mi-hypertex needs Python >= 3.10"
    say "creating $VENV with $("$PY" -V 2>&1)"
    if ! "$PY" -m venv "$VENV" >/dev/null 2>&1; then
        rm -rf "$VENV"
        # Debian/Ubuntu split venv and ensurepip out of the interpreter.
        apt_install python3-venv python3-pip
        quiet "$PY" -m venv "$VENV"
    fi
    quiet "$VENV/bin/python" -m pip install --upgrade pip
    rm -f "$STAMP"
fi

# -------------------------------------------------------------------------- package
want="$(cat pyproject.toml "$SELF" | sha256sum | cut -d' ' -f1)"
installed() {
    [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] &&
        "$VENV/bin/python" -c 'import importlib.metadata as m; m.version("mi-hypertex")
import mitsuba, drjit, numpy, imageio, tqdm, trimesh, pytest, skimage, OpenEXR, xuvdb, tinyvdb' >/dev/null 2>&1
}
if installed; then
    say "python packages up to date"
else
    say "pip install -e '.[test]' (a few minutes the first time)"
    quiet "$VENV/bin/python" -m pip install -e '.[test]'
    echo "$want" >"$STAMP"
fi

# ------------------------------------------------------------------- LLVM via Dr.Jit
llvm="$("$VENV/bin/python" -c 'import drjit; print(".".join(map(str, drjit.detail.llvm_version())))')"
major="${llvm%%.*}"
if [ "$major" -lt "$MIN_LLVM" ]; then
    die "Dr.Jit loads LLVM $llvm, it needs >= $MIN_LLVM (apt-get install libllvm19, or set DRJIT_LIBLLVM_PATH)"
fi
say "ready: $("$VENV/bin/python" -V 2>&1), LLVM $llvm for Dr.Jit (.venv/bin/mi-hypertex, .venv/bin/python -m pytest)"
