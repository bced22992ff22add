#!/usr/bin/env bash
# CI smoke test of the evaluation harness (issue #7): a small phantom model, 2 FG-NET test
# photos, 2 targets, all variants and one longitudinal pair. Fails loudly if any stage breaks
# (venv, model build, landmark conversion, faceage age, age/identity models, report keys).
set -euo pipefail
cd "$(dirname "$0")/../.."
work=${FACEAGE_EVAL_SMOKE_DIR:-target/eval-smoke}
venv=${FACEAGE_EVAL_VENV:-/tmp/faceage-eval-venv}
data=../shared/data/fgnet
[ -d "$data/images" ] || { echo "eval smoke: FAILED: $data/images is missing" >&2; exit 1; }
start=$(date +%s)
stage() { echo "== eval smoke $1 (at $(( $(date +%s) - start )) s)" >&2; }
stage "1/4: venv $venv"
bash scripts/eval/setup.sh
"$venv/bin/python" scripts/eval/test_pairing.py
stage "2/4: cargo build --release faceage, faceage-build, fgnet_to_pts"
cargo build --release -q -p faceage-builder -p faceage --bin faceage --bin faceage-build --example fgnet_to_pts
bin=target/release
stage "3/4: small phantom model -> $work/model.faceage"
rm -rf "$work" && mkdir -p "$work"
$bin/faceage-build phantom --count 40 --texture-size 256 --ao-rays 16 --portrait-size 0 --seed 1 \
  --out "$work/phantom" >"$work/phantom.log" 2>&1 || { cat "$work/phantom.log" >&2; echo "eval smoke: FAILED: phantom" >&2; exit 1; }
$bin/faceage-build build "$work/phantom" --wrinkles --out "$work/model.faceage" >"$work/build.log" 2>&1 \
  || { cat "$work/build.log" >&2; echo "eval smoke: FAILED: build" >&2; exit 1; }
stage "4/4: run.py on 2 photos, 2 targets"
"$venv/bin/python" scripts/eval/run.py --strict --limit 2 --targets=-10,20 --longitudinal 1 \
  --model "$work/model.faceage" --faceage $bin/faceage --converter $bin/examples/fgnet_to_pts --out "$work/eval"
"$venv/bin/python" - "$work/eval/results.json" <<'PY'
import json, math, sys
r = json.load(open(sys.argv[1]))
keys = ["age_change_mae", "age_change_spearman", "identity_distance_p50", "identity_same_person_rate",
        "background_mae", "seconds_per_image"]
bad = []
if r["failures"]:
    bad.append(f"failures: {r['failures']}")
if r["photos"] != 2:
    bad.append(f"expected 2 photos, measured {r['photos']}")
for v in ["unchanged", "model-only", "shading", "full"]:
    s = r["variants"].get(v) or {}
    if s.get("outputs") != 2 * 2:
        bad.append(f"{v}: expected 4 outputs, found {s.get('outputs')}")
    for k in keys:
        x = s.get(k)
        # spearman is undefined for the unchanged photo (no measured change varies with the
        # request), and nothing ran to time
        if x is None and (v, k) in [("unchanged", "age_change_spearman"), ("unchanged", "seconds_per_image")]:
            continue
        if not isinstance(x, (int, float)) or not math.isfinite(x):
            bad.append(f"{v}.{k} = {x!r}")
    if v != "unchanged" and not (s.get("seconds_per_image", 0) > 0):
        bad.append(f"{v}: seconds_per_image is not positive")
if r["variants"]["unchanged"].get("identity_distance_p50") != 0.0:
    bad.append("unchanged photo has a non-zero identity distance: the measurement is not deterministic")
if not (r["longitudinal"].get("full") or {}).get("pairs") == 1:
    bad.append("longitudinal check did not run")
if bad:
    print("eval smoke: FAILED:\n  " + "\n  ".join(bad), file=sys.stderr)
    sys.exit(1)
PY
# The pairing against an earlier run, through the command line: a run against itself.
# (Into a file: `grep -q` would stop reading at the match and break the pipe.)
"$venv/bin/python" scripts/eval/run.py --table "$work/eval/results.json" --baseline "$work/eval/results.json" \
  > "$work/paired.md"
grep -q "| full | 4 | +0.00 ± 0.00 | +0.00 ± 0.00 | +0.0000 ± 0.0000 | +0.000 ± 0.000 |" "$work/paired.md" \
  || { cat "$work/paired.md" >&2; echo "eval smoke: FAILED: --table --baseline does not pair a run with itself" >&2; exit 1; }
echo "eval smoke: ok in $(( $(date +%s) - start )) s" >&2
