#!/usr/bin/env bash
# `make fuzz`: run each cargo-fuzz target for a bounded time (FUZZ_SECONDS, default 60) and fail on any panic.
# cargo-fuzz needs nightly-only rustc flags; RUSTC_BOOTSTRAP lets the stable toolchain accept them.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
command -v cargo-fuzz >/dev/null || cargo install --locked cargo-fuzz
export RUSTC_BOOTSTRAP=1
seconds="${FUZZ_SECONDS:-60}"
for target in radar_png pose_csv text_files mesh_ply; do
    mkdir -p "fuzz/corpus/$target"
    echo "fuzz: $target for ${seconds}s"
    cargo fuzz run --release "$target" "fuzz/corpus/$target" fuzz/seeds -- -max_total_time="$seconds" -max_len=65536
done
