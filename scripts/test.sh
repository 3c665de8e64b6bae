#!/usr/bin/env bash
# The one command that installs everything drema's tests need and runs them all:
#   apt packages (when missing), rustfmt/clippy, a .venv with the Python test packages and the
#   drema extension built into it; then cargo fmt --check, clippy -D warnings, ruff, the Rust
#   tests and the Python tests. Safe to re-run: installed pieces are reused.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)

step() { printf '\n==> %s\n' "$*"; }

# A fresh clone (CI) has no target/ to reuse: build it without incremental caches, which would
# add about 2 GB of disk that nothing reads again. A working tree keeps its own setting.
if [ ! -d target ] && [ -z "${CARGO_TARGET_DIR:-}" ] && [ -z "${CARGO_INCREMENTAL:-}" ]; then
  export CARGO_INCREMENTAL=0
fi

# System packages the tests need: Python's venv module, and Mesa's lavapipe (Vulkan on the CPU)
# so that the wgpu renderer's parity tests really run on machines without a GPU.
APT_PACKAGES=(mesa-vulkan-drivers libvulkan1)
if ! python3 -c 'import venv, ensurepip' 2>/dev/null; then APT_PACKAGES+=(python3-venv); fi
missing=()
for p in "${APT_PACKAGES[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
  step "apt-get install ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}"
fi

if command -v rustup >/dev/null 2>&1; then
  rustup component add rustfmt clippy >/dev/null 2>&1 || true
fi

step "Python virtualenv (.venv) with the test packages and the drema extension"
if [ ! -x .venv/bin/python ]; then python3 -m venv .venv; fi
PY="$ROOT/.venv/bin/python"
"$PY" -m pip install -q --disable-pip-version-check "maturin>=1.16,<2"
export PYO3_PYTHON="$PY"
# Builds crates/drema-py into drema._drema and installs the package with its [test] extras.
"$ROOT/.venv/bin/maturin" develop -E test >.venv/maturin-develop.log 2>&1 ||
  { cat .venv/maturin-develop.log; exit 1; }

step "splat-transform (PlayCanvas's Gaussian-splat converter, for the compressed.ply tests)"
if ! command -v npm >/dev/null 2>&1; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq nodejs npm
fi
if [ ! -x .venv/npm/node_modules/.bin/splat-transform ]; then
  npm install --silent --no-audit --no-fund --prefix .venv/npm @playcanvas/splat-transform@2.7.1
fi
export DREMA_SPLAT_TRANSFORM="$ROOT/.venv/npm/node_modules/.bin/splat-transform"

# Mesa wants a private runtime directory; without one it warns on every wgpu test.
if [ -z "${XDG_RUNTIME_DIR:-}" ] || [ ! -d "${XDG_RUNTIME_DIR}" ]; then
  export XDG_RUNTIME_DIR="$ROOT/.venv/xdg-runtime"
  mkdir -p -m 700 "$XDG_RUNTIME_DIR"
fi

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy --workspace --all-targets -D warnings"
cargo clippy -q --workspace --all-targets -- -D warnings

step "ruff"
"$ROOT/.venv/bin/ruff" check python tests/python docs/examples crates/drema-sim/assets benchmarks
"$ROOT/.venv/bin/ruff" format --check python tests/python docs/examples crates/drema-sim/assets benchmarks crates/drema-sim/assets

step "cargo test (Rust)"
cargo test -q --workspace --exclude drema-py

step "pytest (Python)"
"$PY" -m pytest -q tests/python
