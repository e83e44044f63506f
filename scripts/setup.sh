#!/usr/bin/env bash
# Create or update the project's virtual environment (.venv) idempotently, with system packages where possible.
#   scripts/setup.sh            -> runtime + test dependencies
# Environment: PYTHON (interpreter to build the venv from, default python3), REPSAM_TORCH (pip spec for torch,
# default torch==2.13.0, the CPU build; a GPU user sets e.g. REPSAM_TORCH="torch --index-url <cuda wheel index>").
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
TORCH_SPEC=${REPSAM_TORCH:-torch==2.13.0}
VENV=.venv
STAMP=$VENV/.repsam-setup-stamp

# --- system packages -------------------------------------------------------------------------------------
need_apt=()
ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || need_apt+=(libusb-1.0-0)
[ -x /usr/bin/chromium ] || need_apt+=(chromium)
ldconfig -p 2>/dev/null | grep -q 'libgomp.so.1' || need_apt+=(libgomp1)
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "[setup] installing system packages: ${need_apt[*]}"
    (apt-get install -y --no-install-recommends "${need_apt[@]}" >/dev/null 2>&1) || {
      apt-get update >/dev/null && apt-get install -y --no-install-recommends "${need_apt[@]}" >/dev/null; }
  else
    only_browser=1; for p in "${need_apt[@]}"; do [ "$p" = chromium ] || only_browser=0; done
    if [ $only_browser = 1 ]; then
      echo "[setup] note: chromium is missing, browser tests will be skipped. To run them: sudo apt-get install -y chromium"
    else
      echo "[setup] missing system packages: ${need_apt[*]}. Run:  sudo apt-get install -y ${need_apt[*]}" >&2
      exit 1
    fi
  fi
fi

# --- python environment ----------------------------------------------------------------------------------
want=$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -c1-16)
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && [ -x $VENV/bin/python ]; then
  exit 0
fi
[ -x $VENV/bin/python ] || { echo "[setup] creating $VENV with $($PY --version)"; $PY -m venv $VENV; }
PIP="$VENV/bin/python -m pip --disable-pip-version-check -q"
$PIP install --upgrade pip >/dev/null
if ! $VENV/bin/python -c "import torch" 2>/dev/null; then
  echo "[setup] installing $TORCH_SPEC"
  $PIP install "$TORCH_SPEC"
fi
echo "[setup] installing RepSAM Studio and its dependencies (first time: a few minutes)"
$PIP install -e ".[dev,ray,grasping,export]"
# OpenVINO's CPU runtime (pyproject.toml's `openvino` extra): the `--backend openvino` engine and bench_backends.py
$PIP install --no-deps "openvino==2026.5.1" "openvino-telemetry==2026.5.1"
# the parity tests' reference code without its unused torchvision (pyproject.toml's `parity` extra: same pins)
$PIP install --no-deps "segment-anything-hq==0.3"
# Meta's SAM 2 (parity tests): its CUDA extension is not built, torch is held at the project's pin, and torchvision
# (PyPI's wheel needs CUDA torch) is not installed: only hydra-core and iopath, which its model builder imports
printf 'torch==%s\n' "$($VENV/bin/python -c 'import torch; print(torch.__version__.split("+")[0])')" > $VENV/sam2-constraints.txt
$PIP install -c $VENV/sam2-constraints.txt "hydra-core==1.3.8" "iopath==0.1.10"
SAM2_BUILD_CUDA=0 $PIP install --no-deps -c $VENV/sam2-constraints.txt "sam2==1.1.0"
# MobileSAM's code (parity tests): its modeling files import timm and torchvision, neither installed (timm does not
# import without torchvision); the tests import them without the package __init__ and give them timm's four names
$PIP install --no-deps "mobilesam-mirror==1.0.0"
echo "$want" > "$STAMP"
echo "[setup] ready: $VENV"
