#!/usr/bin/env bash
# Localization on the six held-out worlds of docs/results.md with the radar odometry computed from the scans,
# then with the simulator's synthetic odometry, each judged by `drlisa eval`.
#
#   scripts/localize-worlds.sh WORK [route:seed ...]
#
# Defaults: suburbs 201 203 205 and farm 202 204 206, FRAMES (80) frames each, the best preset. WORK receives
# the worlds, their maps, and computed/<world>/ and synthetic/<world>/ with each run's results.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
WORK=${1:?usage: scripts/localize-worlds.sh WORK [route:seed ...]}
shift || true
WORLDS=("$@")
[ ${#WORLDS[@]} -gt 0 ] || WORLDS=(suburbs:201 suburbs:203 suburbs:205 farm:202 farm:204 farm:206)
FRAMES=${FRAMES:-80}
BIN=${DRLISA:-target/release/drlisa}
for w in "${WORLDS[@]}"; do
    route=${w%%:*}; seed=${w##*:}; name="sim-$route-s$seed"
    [ -d "$WORK/$name-repeat1" ] || "$BIN" simulate --route "$route" --seed "$seed" --frames "$FRAMES" --out "$WORK" >/dev/null
    [ -f "$WORK/maps/$name/map.json" ] || "$BIN" map --seq "$WORK/$name-teach" --out "$WORK/maps/$name" >/dev/null
done
for mode in computed synthetic; do
    for w in "${WORLDS[@]}"; do
        route=${w%%:*}; seed=${w##*:}; name="sim-$route-s$seed"
        out="$WORK/$mode/$name"
        [ -f "$out/$name-repeat1.summary.json" ] && continue
        extra=()
        [ "$mode" = synthetic ] && extra=(--odometry "$WORK/$name-repeat1/synthetic_odometry.csv")
        "$BIN" localize --map "$WORK/maps/$name" --seq "$WORK/$name-repeat1" --out "$out" "${extra[@]}" >/dev/null
        echo "== $mode $name"
        "$BIN" eval --pred "$out" --gt "$WORK" --ref "$name-teach"
    done
done
