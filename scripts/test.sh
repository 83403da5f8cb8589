#!/usr/bin/env bash
# Runs the test suite on the llvm_ad_rgb variant (installs everything first).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export PICA_MI_VARIANT=${PICA_MI_VARIANT:-llvm_ad_rgb}
exec .venv/bin/python -m pytest -q "$@"
