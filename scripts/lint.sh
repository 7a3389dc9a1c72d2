#!/usr/bin/env bash
# `make lint`: formatting and clippy with warnings as errors, as CI runs them.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo fmt --all -- --check
cargo clippy --release --all-targets -- -D warnings
