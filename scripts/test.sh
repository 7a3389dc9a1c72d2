#!/usr/bin/env bash
# `make test`: set up libtorch and the pyboreas judge if missing, then run the whole test suite in release
# (the numeric tests are heavy in debug builds).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
source scripts/pyboreas-env.sh
source scripts/display-env.sh
cargo test --release "$@"
