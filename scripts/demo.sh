#!/usr/bin/env bash
# The main job on the built-in default data: generate the phantom population, build a
# model from it, and age the held-out demo portrait into out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
count=${FACEAGE_DEMO_SCANS:-150}
seed=${FACEAGE_DEMO_SEED:-1}
mkdir -p out
start=$(date +%s)
cargo build --release -p faceage-builder -p faceage
bin=target/release
echo "== 1/3 phantom population: $count scans, seed $seed -> out/phantom" >&2
$bin/faceage-build phantom --count "$count" --seed "$seed" --out out/phantom
echo "== 2/3 model -> out/model.faceage (report out/build-report.json)" >&2
$bin/faceage-build build out/phantom --wrinkles --out out/model.faceage --report out/build-report.json
echo "== 3/3 age the demo portrait -> out/aged" >&2
age=$(sed -n 's/.*"age": *\([0-9.]*\).*/\1/p' out/phantom/demo/portrait.json | head -1)
$bin/faceage age --model out/model.faceage --image out/phantom/demo/portrait.png \
  --landmarks out/phantom/demo/portrait.pts --age "$age" --to 25,35,45,55,65,75 --out out/aged --stages out/aged/stages
echo "demo finished in $(( $(date +%s) - start )) s: see out/aged/contact_sheet.png and out/aged/stages/stages.png" >&2
