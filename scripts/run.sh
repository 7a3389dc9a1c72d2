#!/usr/bin/env bash
# `make run`: set up libtorch (and, without a display, Xvfb) if missing, build in release, open the viewer on the
# built-in demo data (generated, mapped and cached on first use: ≈1 min, ≈450 MB). Extra arguments go to
# `drlisa view`.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo build --release
if [ -n "${DISPLAY:-}${WAYLAND_DISPLAY:-}" ]; then
    exec target/release/drlisa view "$@"
fi
# No display (a server or CI): run the real window under Xvfb and save what it shows.
source scripts/display-env.sh
mkdir -p target/viewer
# Every panel of the frame first: its prediction, the 1-D and 2-D cost slices and the tracker's estimates of the
# frame and the one before (with the demo cached, 1–2 min on 2 cores: docs/viewer.md), after the demo
# world's first-use generation; the longer limit leaves room for that and for a loaded machine.
export DRLISA_SCREENSHOT_TIMEOUT_S="${DRLISA_SCREENSHOT_TIMEOUT_S:-1800}"
echo "no display: running the viewer under Xvfb; it saves target/viewer/demo.png once every panel of frame 5 is" \
    "computed (minutes on a small machine; gives up after $DRLISA_SCREENSHOT_TIMEOUT_S s)" >&2
exec xvfb-run -a -s "-screen 0 1600x1000x24" target/release/drlisa view --frame 5 --screenshot target/viewer/demo.png "$@"
