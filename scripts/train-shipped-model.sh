#!/usr/bin/env bash
# Reproduces the shipped forward models (docs/models.md): `fast` models trained on simulated teach drives with
# seeds other than the demo world's (2026). Each stage starts from the previous one's weights; the shipped ones
# are written to assets/models/, the stages between them to $WORK:
#   MODEL=sim4    $WORK/fast-sim4: the paper's model (binary skip branch, the paper's loss) from scratch on four
#                 worlds (one per route, seeds 101-104)
#   MODEL=beam    $WORK/fast-beam: fast-sim4 fine-tuned with the skip branch and the loss's occupancy limited
#                 to the beam's columns (`--skip beam`)
#   MODEL=beam9   $WORK/fast-beam9: fast-beam fine-tuned on nine worlds (five more, seeds 105-109, two farms)
#   MODEL=occ     $WORK/fast-beam-occ: fast-beam9 fine-tuned with every lidar-seen bin supervised
#                 (`--loss covis-occupied`)
#   MODEL=pattern assets/models/fast-pattern (the default model): fast-beam-occ fine-tuned with the beam
#                 pattern's skip branch (`--skip pattern`)
#   MODEL=wide    $WORK/fast-wide: fast-pattern fine-tuned on patches of 0.2° pixels (`--patch-deg 0.2`)
#   MODEL=low     $WORK/fast-low: fast-wide fine-tuned on 0.2° patches lowered by 4° (`--patch-elevation -4`)
#   MODEL=unfiltered $WORK/fast-unfiltered: fast-pattern fine-tuned on the nine worlds simulated with the
#                 range-spread beam (`--beam-quadrature range-spread`, into $WORK/range-spread/) on the raw
#                 waveform (`--no-filter --loss mse`)
#   MODEL=unfiltered-wide $WORK/fast-unfiltered-wide: fast-unfiltered fine-tuned on 0.2° patches
#   MODEL=unfiltered-low  $WORK/fast-unfiltered-low: fast-unfiltered fine-tuned on 0.2° patches lowered by 4°
#   MODEL=unfiltered-heave assets/models/fast-unfiltered-low-heave (the out-of-plane model,
#                 `localize --out-of-plane-model`): fast-unfiltered-low fine-tuned on the nine worlds simulated
#                 once more with a suspension heave of ±0.25 m (`--heave-m 0.25`, into $WORK/range-spread-heave/),
#                 so that the training patches see the radar at heights other than its mounting height
# MODEL=beam, beam9, occ and pattern train the stages before them that $WORK does not hold yet; the later stages
# say which stage to run first.
#   WORK   scratch folder for the simulated data, maps and intermediate models
#          (default: $DRLISA_CACHE/shipped-model-data)
#   EPOCHS training epochs of the stage asked for (default 12 for sim4, a chain's sim4 takes 8; 4, 3, 2, 3, 3,
#          3, 6, 3, 3, 2 for beam, beam9, occ, pattern, wide, low, unfiltered, unfiltered-wide, unfiltered-low,
#          unfiltered-heave)
#   OUT    weights file of the stage asked for (defaults above)
#   EXTRA  more `drlisa train` flags for that stage, e.g. EXTRA="--loss mse" or EXTRA="--no-skip" for the
#          ablations of the paper's model (MODEL=sim4)
#   ABLATE mse | no-skip: train the whole lineage up to MODEL with that ablation in every stage (`--loss mse`
#          instead of each stage's loss, or `--no-skip`), into $WORK/ablate-$ABLATE/ (the same file names); e.g.
#          ABLATE=mse MODEL=pattern for the default model's ablation (`--skip pattern` is the skip branch
#          ABLATE=no-skip drops)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo build --release
bin=target/release/drlisa
work="${WORK:-$DRLISA_CACHE/shipped-model-data}"
mkdir -p "$work" assets/models

# Training worlds: the first four's farm has no pole and fence lines (--no-roadside).
# world DIR ROUTE SEED ROADSIDE(yes|no) [SIMULATE FLAGS...]: one teach drive and its map in DIR.
world() {
    local dir=$1 route=$2 seed=$3 roadside=$4
    shift 4
    local seq="$dir/sim-$route-s$seed-teach"
    if [ ! -d "$seq" ]; then
        # shellcheck disable=SC2046 # an optional flag
        "$bin" simulate --route "$route" --seed "$seed" --frames 48 --repeats 0 \
            --radar-bins 2900 --lidar-columns 512 --lidar-hz 5 $([ "$roadside" = no ] && echo --no-roadside) \
            "$@" --out "$dir"
    fi
    if [ ! -f "$dir/map-$route-s$seed/map.json" ]; then
        "$bin" map --seq "$seq" --out "$dir/map-$route-s$seed"
    fi
    seqs+=("$seq") maps+=("$dir/map-$route-s$seed")
}
# The nine worlds in DIR, with these simulate flags; the first four's farm has no pole and fence lines.
worlds() {
    local dir=$1 pair route
    shift
    seqs=() maps=()
    for pair in suburbs:101 industrial:102 regional:103 farm:104; do
        route=${pair%%:*}
        world "$dir" "$route" "${pair##*:}" "$([ "$route" = farm ] && echo no || echo yes)" "$@"
    done
    four_seqs=("${seqs[@]}") four_maps=("${maps[@]}")
    for pair in suburbs:105 industrial:106 regional:107 farm:108 farm:109; do
        world "$dir" "${pair%%:*}" "${pair##*:}" yes "$@"
    done
    nine_seqs=("${seqs[@]}") nine_maps=("${maps[@]}")
}
model="${MODEL:-pattern}"
if [ "$model" = unfiltered-heave ]; then
    worlds "$work/range-spread-heave" --beam-quadrature range-spread --heave-m 0.25
elif [ "$model" = unfiltered ] || [ "$model" = unfiltered-wide ] || [ "$model" = unfiltered-low ]; then
    worlds "$work/range-spread" --beam-quadrature range-spread
else
    worlds "$work"
fi

ablate="${ABLATE:-}"
case "$ablate" in
    "" | mse | no-skip) ;;
    *) echo "ABLATE must be mse or no-skip, not $ablate" >&2; exit 2 ;;
esac

# stage NAME EPOCHS OUT WORLDS(four|nine) FLAGS...: one `drlisa train` run (with the ablation's flags in place of
# the stage's own loss / skip branch).
stage() {
    local name=$1 epochs=$2 out=$3 worlds=$4
    shift 4
    local s m flags=()
    while [ $# -gt 0 ]; do
        case "$ablate:$1" in
            mse:--loss | no-skip:--skip) shift 2 ;;
            *) flags+=("$1"); shift ;;
        esac
    done
    case "$ablate" in
        mse) flags+=(--loss mse) ;;
        no-skip) flags+=(--no-skip) ;;
    esac
    set -- "${flags[@]}"
    if [ "$worlds" = four ]; then s=("${four_seqs[@]}") m=("${four_maps[@]}"); else s=("${nine_seqs[@]}") m=("${nine_maps[@]}"); fi
    echo "training $name ($epochs epochs) into $out" >&2
    "$bin" train --seq "${s[@]}" --map "${m[@]}" --out "$out" --preset fast --epochs "$epochs" \
        --azimuth-stride 4 --seed 0 "$@"
}
sim4="$work/fast-sim4.safetensors" beam="$work/fast-beam.safetensors" beam9="$work/fast-beam9.safetensors"
occ="$work/fast-beam-occ.safetensors" pattern=assets/models/fast-pattern.safetensors
wide="$work/fast-wide.safetensors" low="$work/fast-low.safetensors"
unfiltered="$work/fast-unfiltered.safetensors" unfiltered_wide="$work/fast-unfiltered-wide.safetensors"
unfiltered_low="$work/fast-unfiltered-low.safetensors" unfiltered_heave=assets/models/fast-unfiltered-low-heave.safetensors
if [ -n "$ablate" ]; then
    dir="$work/ablate-$ablate"
    mkdir -p "$dir"
    sim4="$dir/fast-sim4.safetensors" beam="$dir/fast-beam.safetensors" beam9="$dir/fast-beam9.safetensors"
    occ="$dir/fast-beam-occ.safetensors" pattern="$dir/fast-pattern.safetensors" wide="$dir/fast-wide.safetensors"
    low="$dir/fast-low.safetensors" unfiltered="$dir/fast-unfiltered.safetensors"
    unfiltered_wide="$dir/fast-unfiltered-wide.safetensors" unfiltered_low="$dir/fast-unfiltered-low.safetensors"
    unfiltered_heave="$dir/fast-unfiltered-low-heave.safetensors"
fi
# Stages before the one asked for, where $WORK does not hold them yet.
case "$model" in
    sim4 | wide | low | unfiltered | unfiltered-wide | unfiltered-low | unfiltered-heave) ;;
    beam) [ -f "$sim4" ] || stage sim4 8 "$sim4" four ;;
    beam9 | occ | pattern)
        if [ "$model" != pattern ] || [ ! -f "$occ" ]; then
            [ -f "$sim4" ] || stage sim4 8 "$sim4" four
            [ -f "$beam" ] || stage beam 4 "$beam" four --skip beam --init "$sim4"
            if [ "$model" != beam9 ] && [ ! -f "$beam9" ]; then stage beam9 3 "$beam9" nine --skip beam --init "$beam"; fi
        fi
        if [ "$model" = pattern ] && [ ! -f "$occ" ]; then
            stage occ 2 "$occ" nine --skip beam --loss covis-occupied --init "$beam9"
        fi
        ;;
    *)
        echo "MODEL must be sim4, beam, beam9, occ, pattern, wide, low, unfiltered, unfiltered-wide, unfiltered-low or unfiltered-heave, not $model" >&2
        exit 2
        ;;
esac
# shellcheck disable=SC2086 # EXTRA is a list of flags
case "$model" in
    sim4) stage sim4 "${EPOCHS:-12}" "${OUT:-$sim4}" four ${EXTRA:-} ;;
    beam) stage beam "${EPOCHS:-4}" "${OUT:-$beam}" four --skip beam --init "$sim4" ${EXTRA:-} ;;
    beam9) stage beam9 "${EPOCHS:-3}" "${OUT:-$beam9}" nine --skip beam --init "$beam" ${EXTRA:-} ;;
    occ) stage occ "${EPOCHS:-2}" "${OUT:-$occ}" nine --skip beam --loss covis-occupied --init "$beam9" ${EXTRA:-} ;;
    pattern)
        stage pattern "${EPOCHS:-3}" "${OUT:-$pattern}" nine --skip pattern --loss covis-occupied --init "$occ" \
            ${EXTRA:-}
        ;;
    wide)
        [ -f "$pattern" ] || { echo "MODEL=wide starts from $pattern: train MODEL=pattern first" >&2; exit 2; }
        stage wide "${EPOCHS:-3}" "${OUT:-$wide}" nine --skip pattern --loss covis-occupied --patch-deg 0.2 \
            --init "$pattern" ${EXTRA:-}
        ;;
    low)
        [ -f "$wide" ] || { echo "MODEL=low starts from $wide: train MODEL=wide first" >&2; exit 2; }
        stage low "${EPOCHS:-3}" "${OUT:-$low}" nine --skip pattern --loss covis-occupied --patch-deg 0.2 \
            --patch-elevation -4 --init "$wide" ${EXTRA:-}
        ;;
    unfiltered)
        [ -f "$pattern" ] || { echo "MODEL=unfiltered starts from $pattern: train MODEL=pattern first" >&2; exit 2; }
        stage unfiltered "${EPOCHS:-6}" "${OUT:-$unfiltered}" nine --skip pattern --no-filter --loss mse \
            --init "$pattern" ${EXTRA:-}
        ;;
    unfiltered-wide)
        [ -f "$unfiltered" ] || { echo "MODEL=unfiltered-wide starts from $unfiltered: train MODEL=unfiltered first" >&2; exit 2; }
        stage unfiltered-wide "${EPOCHS:-3}" "${OUT:-$unfiltered_wide}" nine --skip pattern --no-filter --loss mse \
            --patch-deg 0.2 --init "$unfiltered" ${EXTRA:-}
        ;;
    unfiltered-low)
        [ -f "$unfiltered" ] || { echo "MODEL=unfiltered-low starts from $unfiltered: train MODEL=unfiltered first" >&2; exit 2; }
        stage unfiltered-low "${EPOCHS:-3}" "${OUT:-$unfiltered_low}" nine --skip pattern --no-filter --loss mse \
            --patch-deg 0.2 --patch-elevation -4 --init "$unfiltered" ${EXTRA:-}
        ;;
    unfiltered-heave)
        [ -f "$unfiltered_low" ] || { echo "MODEL=unfiltered-heave starts from $unfiltered_low: train MODEL=unfiltered-low first" >&2; exit 2; }
        stage unfiltered-heave "${EPOCHS:-2}" "${OUT:-$unfiltered_heave}" nine --skip pattern --no-filter --loss mse \
            --patch-deg 0.2 --patch-elevation -4 --init "$unfiltered_low" ${EXTRA:-}
        ;;
esac
