#!/usr/bin/env bash
# The main job: a simulated fleet exploring a built-in world, with the coordinator and one
# agent per robot as separate processes talking Zenoh (peer mode, loopback, no router).
# Arguments replace the default world/robots/seed and are passed to `sim-fleet run`.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p agent -p coordinator -p sim-fleet
target="${CARGO_TARGET_DIR:-target}/release"
if [ "$#" -eq 0 ]; then set -- --world two-rooms --agents 3 --seed 1; fi
exec "$target/sim-fleet" run --bus zenoh --processes --no-multicast "$@"
