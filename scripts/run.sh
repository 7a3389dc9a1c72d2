#!/usr/bin/env bash
# `make run`: set up libtorch if missing, build in release, run the main job.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo build --release
# Until the viewer lands (issue #8) the main job is the sequence summary of the shipped real Boreas ground truth.
exec target/release/drlisa info --seq tests/fixtures/real-boreas/boreas-2021-08-05-13-34 "$@"
