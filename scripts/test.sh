#!/usr/bin/env bash
# The one test command (README "Run the tests"; .ci/run calls exactly this).
# Installs what the tests need on a fresh Debian machine (as root), then runs formatting,
# lints with warnings as errors, every test, the no_std builds for the ESP32-C3 and the
# ESP32-C3 firmware's release build.
set -euo pipefail
cd "$(dirname "$0")/.."

log() { printf '\n==> %s\n' "$*"; }

# --- system packages ---------------------------------------------------------------
# Debian packages the tests need.
# fonts-dejavu-core: the TrueType font `sim-fleet bench` draws its PNG plots with.
# python3-venv: a venv for rerun-sdk, which reads recordings back in the tests.
# clang libclang-dev libopencv-dev libopencv-contrib-dev: the camera tracker's OpenCV 4.6
# (ArUco is in contrib there); the `opencv` crate generates its bindings with libclang.
# mosquitto-clients: mosquitto_sub and mosquitto_pub, the outside MQTT clients of the
# bridge's system tests.
DEBS=(fonts-dejavu-core python3-venv clang libclang-dev libopencv-dev libopencv-contrib-dev mosquitto-clients)
missing=()
for pkg in "${DEBS[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if ((${#missing[@]})); then
  log "installing Debian packages: ${missing[*]}"
  if [[ $(id -u) -ne 0 ]]; then echo "need root to apt-get install ${missing[*]}" >&2; exit 1; fi
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# --- rust components -----------------------------------------------------------------
NO_STD_TARGET=riscv32imc-unknown-none-elf   # ESP32-C3; proves protocol and firmware-core are no_std
rustup component list --installed 2>/dev/null | grep -q '^rustfmt' || rustup component add rustfmt
rustup component list --installed 2>/dev/null | grep -q '^clippy' || rustup component add clippy
rustup target list --installed | grep -qx "$NO_STD_TARGET" || rustup target add "$NO_STD_TARGET"

# --- build cache outside the clone ----------------------------------------------------
# A fresh CI clone reuses this, so warm runs take minutes instead of a cold build.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/fleet/target}"
mkdir -p "$CARGO_TARGET_DIR"
export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"
log "target dir: $CARGO_TARGET_DIR"

# --- rerun-sdk for reading recordings back (same version as the Rust crate) ----------
RERUN_VERSION=$(sed -n 's/^rerun = { version = "=\([0-9.]*\)".*/\1/p' Cargo.toml)
[[ -n "$RERUN_VERSION" ]] || { echo "cannot find the pinned rerun version in Cargo.toml" >&2; exit 1; }
VENV="${FLEET_VENV:-$HOME/.cache/fleet/venv}"
if ! "$VENV/bin/python" -c "import rerun, sys; sys.exit(rerun.__version__ != '$RERUN_VERSION')" 2>/dev/null; then
  log "installing rerun-sdk==$RERUN_VERSION into $VENV"
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q "rerun-sdk==$RERUN_VERSION"
fi
# The viewer's usage analytics stay off on test machines.
"$VENV/bin/rerun" analytics disable >/dev/null 2>&1 || true
export FLEET_PYTHON="$VENV/bin/python"

log "cargo fmt --check"
cargo fmt --all -- --check

log "cargo clippy (warnings are errors)"
cargo clippy --workspace --all-targets --locked -- -D warnings

log "protocol and firmware-core without std, for $NO_STD_TARGET"
cargo build -p protocol --no-default-features --target "$NO_STD_TARGET" --locked
cargo build -p firmware-core --target "$NO_STD_TARGET" --locked

log "ESP32-C3 firmware: format, lints, release build (its own workspace and lockfile)"
(
  cd firmware/esp32c3
  cargo fmt -- --check
  cargo clippy --release --locked -- -D warnings
  cargo build --release --locked
)

log "fuzz targets compile (fuzzing itself needs nightly: see README)"
cargo check --manifest-path protocol/fuzz/Cargo.toml --locked
cargo check --manifest-path shared-map/fuzz/Cargo.toml --locked

log "cargo test"
cargo test --workspace --locked

log "all checks passed"
