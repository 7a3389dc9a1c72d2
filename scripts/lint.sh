#!/usr/bin/env bash
# `make lint`: formatting and clippy with warnings as errors, as CI runs them.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo fmt --all -- --check
cargo clippy --release --all-targets -- -D warnings
# The headless build (no viewer: servers, CI machines without a display stack) must stay warning-free too.
cargo clippy --release --no-default-features --lib --bins -- -D warnings
