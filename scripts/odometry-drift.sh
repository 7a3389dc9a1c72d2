#!/usr/bin/env bash
# The radar odometry's drift on simulated drives, as docs/odometry.md reports it: per drive `drlisa odometry`
# without and with the gyro, the simulator's synthetic odometry beside them, each judged by `drlisa eval
# --odometry` (pyboreas' eval_odom metric).
#
#   scripts/odometry-drift.sh WORK [suburbs:SEED ...] [farm:SEED ...]
#
# Defaults: the held-out drives suburbs 201 202 203 and farm 211 212 213, 200 frames each. WORK receives the
# drives (sim-*), and off/, gyro/ and synthetic/ with one <sequence>.txt each.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
WORK=${1:?usage: scripts/odometry-drift.sh WORK [route:seed ...]}
shift || true
DRIVES=("$@")
[ ${#DRIVES[@]} -gt 0 ] || DRIVES=(suburbs:201 suburbs:202 suburbs:203 farm:211 farm:212 farm:213)
FRAMES=${FRAMES:-200}
BIN=${DRLISA:-target/release/drlisa}
mkdir -p "$WORK"/{off,gyro,synthetic}
for d in "${DRIVES[@]}"; do
    route=${d%%:*}; seed=${d##*:}
    seq="$WORK/sim-$route-s$seed-teach"
    [ -d "$seq" ] || "$BIN" simulate --route "$route" --seed "$seed" --frames "$FRAMES" --repeats 0 --lidar-hz 0.5 \
        --out "$WORK" >/dev/null
    "$BIN" odometry --seq "$seq" --out "$WORK/off" --gyro off
    "$BIN" odometry --seq "$seq" --out "$WORK/gyro" --gyro auto
    # The synthetic odometry (drlisa's CSV) as pyboreas rows: the stamp, then T_rk_r0's top 3×4.
    python3 - "$seq/synthetic_odometry.csv" "$WORK/synthetic/$(basename "$seq").txt" <<'PY'
import sys, math
rows = [l.strip().split(",") for l in open(sys.argv[1]).read().splitlines()[1:] if l.strip()]
with open(sys.argv[2], "w") as f:
    for r in rows:
        t, x, y, yaw = int(r[0]), float(r[1]), float(r[2]), float(r[3])
        c, s = math.cos(yaw), math.sin(yaw)
        # inverse of [R(yaw) | (x, y)]
        tx, ty = -(c * x + s * y), -(-s * x + c * y)
        f.write(f"{t} {c!r} {s!r} 0.0 {tx!r} {-s!r} {c!r} 0.0 {ty!r} 0.0 0.0 1.0 0.0\n")
PY
done
for mode in off gyro synthetic; do
    echo "== $mode"
    "$BIN" eval --odometry --pred "$WORK/$mode" --gt "$WORK"
done
