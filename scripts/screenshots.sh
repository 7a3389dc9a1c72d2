#!/usr/bin/env bash
# Refreshes screenshots/ with the real viewer window under Xvfb (`drlisa view --screenshot`) on the demo data.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
source scripts/display-env.sh
cargo build --release
mkdir -p screenshots
for k in ${FRAMES:-20}; do
    xvfb-run -a -s "-screen 0 1600x1000x24" target/release/drlisa view --frame "$k" --screenshot "screenshots/demo-frame$k.png"
done
