#!/usr/bin/env bash
# Times `faceage batch` (the model loaded once) against one `faceage age` process per photo,
# in the same run, on the first N adult FG-NET photos (FG-NET's own landmark files), and
# checks that both write the same bytes.
#
#   scripts/batch_bench.sh MODEL [N] [FGNET_DIR]
#
# MODEL: a photo model (README: `faceage-build photos`); N: photos (default 12); FGNET_DIR:
# default ../shared/data/fgnet. Needs target/release/faceage (cargo build --release).
set -euo pipefail
cd "$(dirname "$0")/.."
model=${1:?usage: scripts/batch_bench.sh MODEL [N] [FGNET_DIR]}
count=${2:-12}
fgnet=${3:-../shared/data/fgnet}
faceage=target/release/faceage
[[ -x $faceage ]] || { echo "batch_bench: build $faceage first (cargo build --release)" >&2; exit 1; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# The manifest: adults only, targets −10 and +10 … +30 years around each photo's age.
manifest=$work/photos.csv
echo "image,age,to,landmarks" > "$manifest"
n=0
for image in "$fgnet"/images/*.JPG; do
    stem=$(basename "$image" .JPG)
    age=$((10#$(sed -E 's/^[0-9]+A([0-9]+).*/\1/' <<< "$stem")))
    points=$fgnet/points/$(tr 'A-Z' 'a-z' <<< "$stem").pts
    ((age >= 18)) && [[ -f $points ]] || continue
    echo "$(realpath "$image"),$age,$((age - 10)) $((age + 10)) $((age + 20)) $((age + 30)),$(realpath "$points")" >> "$manifest"
    n=$((n + 1))
    ((n < count)) || break
done
echo "batch_bench: $n photos, 4 target ages each, $(nproc) cores"

start=$(date +%s.%N)
tail -n +2 "$manifest" | while IFS=, read -r image age to points; do
    stem=$(basename "$image" .JPG)
    "$faceage" age --model "$model" --image "$image" --landmarks "$points" --landmark-format fgnet \
        --age "$age" --to "${to// /,}" --out "$work/single/$stem" 2> /dev/null
done
single=$(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN { print b - a }')

start=$(date +%s.%N)
"$faceage" batch --model "$model" --manifest "$manifest" --landmark-format fgnet --out "$work/batch" 2> /dev/null
batch=$(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN { print b - a }')

differing=0
for dir in "$work"/single/*/; do
    stem=$(basename "$dir")
    for png in "$dir"*.png; do
        cmp -s "$png" "$work/batch/$stem/$(basename "$png")" || differing=$((differing + 1))
    done
done
awk -v s="$single" -v b="$batch" -v n="$n" 'BEGIN {
    printf "one process per photo: %.1f s (%.2f s per photo)\n", s, s / n
    printf "faceage batch:         %.1f s (%.2f s per photo)\n", b, b / n
    printf "batch / per photo:     %.3f\n", b / s
}'
echo "PNG files that differ: $differing"
((differing == 0))
