#!/usr/bin/env bash
# The CUDA check of issue 15: on a machine with a CUDA device, run the statistical
# oracles of the suite on cuda_ad_rgb, a small render of every shipped scene on
# cuda_ad_rgb and llvm_ad_rgb compared with each other (independent seeds, block
# z-scores), a fit and an animation frame on cuda_ad_rgb, and print timings.
# A few minutes on one GPU.  Without CUDA it stops at once with exit status 3.
#
#   bash scripts/gpu_check.sh [--res 32x24] [--spp 16] [--seeds 6] [--skip-tests]
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-.venv/bin/python}"
[ -x "$PY" ] || PY="$(command -v python3)"

if ! command -v nvidia-smi >/dev/null 2>&1 || ! nvidia-smi -L >/dev/null 2>&1; then
    echo "gpu_check: no CUDA device here (nvidia-smi finds none); nothing was run." >&2
    exit 3
fi
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
exec "$PY" scripts/gpu_check.py "$@"
