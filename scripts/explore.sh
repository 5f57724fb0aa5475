#!/usr/bin/env bash
# The main job: a simulated fleet exploring a built-in world, with the coordinator and one
# agent per robot as separate processes talking Zenoh (peer mode, loopback, no router).
# Arguments replace the default world/robots/seed and are passed to `sim-fleet run`.
set -euo pipefail
cd "$(dirname "$0")/.."
# The dev profile: dependencies and the geometry are built at opt-level 2 (Cargo.toml), so
# runs are fast and the first build is minutes shorter than a release build.
cargo build -p agent -p coordinator -p sim-fleet
target="${CARGO_TARGET_DIR:-target}/debug"
if [ "$#" -eq 0 ]; then set -- --world two-rooms --agents 3 --seed 1; fi
exec "$target/sim-fleet" run --bus zenoh --processes --no-multicast "$@"
