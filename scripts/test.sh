#!/usr/bin/env bash
# Runs the test suite on the llvm_ad_rgb variant (installs everything first); when a CUDA GPU
# is present, runs it a second time on cuda_ad_rgb. PICA_MI_VARIANT=V runs one pass on V.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
if [ -n "${PICA_MI_VARIANT:-}" ]; then
    exec .venv/bin/python -m pytest -q "$@"
fi
PICA_MI_VARIANT=llvm_ad_rgb .venv/bin/python -m pytest -q "$@"
if .venv/bin/python -c "import sys, pica_mi.variant as v; sys.exit(0 if v.gpu_available() else 1)"; then
    echo "CUDA GPU found: running the suite on cuda_ad_rgb"
    PICA_MI_VARIANT=cuda_ad_rgb .venv/bin/python -m pytest -q "$@"
else
    echo "no CUDA GPU: the cuda_ad_rgb pass is skipped"
fi
