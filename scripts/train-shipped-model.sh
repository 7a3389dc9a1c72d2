#!/usr/bin/env bash
# Reproduces the shipped forward models, `fast` models trained on simulated teach drives of all four routes, with
# seeds different from the demo world's (2026):
#   MODEL=sim4  assets/models/fast-sim4.safetensors: the paper's model (binary skip branch), from scratch
#   MODEL=beam  assets/models/fast-beam.safetensors (drlisa's default): fast-sim4 fine-tuned for 4 epochs with the
#               skip branch and the loss's occupancy limited to the beam's columns (`--skip beam`)
#   WORK   scratch folder for the simulated data and maps (default: $DRLISA_CACHE/shipped-model-data)
#   EPOCHS training epochs (default 12 for sim4, whose shipped weights are the best of the first 8; 4 for beam)
#   OUT    weights file (default assets/models/fast-<MODEL>.safetensors)
#   EXTRA  more `drlisa train` flags, e.g. EXTRA="--loss mse" or EXTRA="--no-skip" for the ablations (MODEL=sim4)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo build --release
bin=target/release/drlisa
work="${WORK:-$DRLISA_CACHE/shipped-model-data}"
mkdir -p "$work" assets/models
seqs=() maps=()
for pair in suburbs:101 industrial:102 regional:103 farm:104; do
    route=${pair%%:*} seed=${pair##*:}
    seq="$work/sim-$route-s$seed-teach"
    if [ ! -d "$seq" ]; then
        # The shipped model's farm world predates the farm roads' pole and fence lines (--no-roadside).
        # shellcheck disable=SC2046 # an optional flag
        "$bin" simulate --route "$route" --seed "$seed" --frames 48 --repeats 0 \
            --radar-bins 2900 --lidar-columns 512 --lidar-hz 5 $([ "$route" = farm ] && echo --no-roadside) \
            --out "$work"
    fi
    if [ ! -f "$work/map-$route-s$seed/map.json" ]; then
        "$bin" map --seq "$seq" --out "$work/map-$route-s$seed"
    fi
    seqs+=("$seq") maps+=("$work/map-$route-s$seed")
done
model="${MODEL:-sim4}"
case "$model" in
    sim4) epochs=12 stage=() ;;
    beam) epochs=4 stage=(--skip beam --init assets/models/fast-sim4.safetensors) ;;
    *) echo "MODEL must be sim4 or beam, not $model" >&2; exit 2 ;;
esac
# shellcheck disable=SC2086 # EXTRA is a list of flags
"$bin" train --seq "${seqs[@]}" --map "${maps[@]}" --out "${OUT:-assets/models/fast-$model.safetensors}" \
    --preset fast --epochs "${EPOCHS:-$epochs}" --azimuth-stride 4 --seed 0 "${stage[@]}" ${EXTRA:-}
