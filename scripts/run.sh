#!/usr/bin/env bash
# `make run`: set up libtorch if missing, build in release, run the main job.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo build --release
# Until the viewer lands (issue #8) the main job is the demo data: generated on first use into the cache
# (≈1 min, ≈450 MB), then summarized.
exec target/release/drlisa demo "$@"
