#!/usr/bin/env bash
# Refreshes screenshots/ with the real viewer window under Xvfb (`drlisa view --screenshot`) on the demo data.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
source scripts/display-env.sh
cargo build --release
mkdir -p screenshots
# The window waits for every panel of the frame: its prediction, the 1-D and 2-D cost slices and the tracker's
# estimates of the frame and the one before: 1–2 min on 2 cores with the demo cached (docs/viewer.md), more on
# a loaded machine, hence a limit above the viewer's 600 s default.
export DRLISA_SCREENSHOT_TIMEOUT_S="${DRLISA_SCREENSHOT_TIMEOUT_S:-1200}"
for k in ${FRAMES:-20}; do
    xvfb-run -a -s "-screen 0 1600x1000x24" target/release/drlisa view --frame "$k" --screenshot "screenshots/demo-frame$k.png"
done
