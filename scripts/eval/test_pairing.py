#!/usr/bin/env python3
"""Checks run.py's pairing against a baseline run (--baseline) on synthetic outputs with a
known difference: exits 1 naming what is wrong. No judges or photos needed."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import run  # noqa: E402


def outputs(shift, photos=("001A20", "003A30", "005A40")):
    """Outputs of three photos at −10 and +20: this run's apparent change is the request
    plus 2 (photo 0), less 1 (photo 1), plus 0.5 (photo 2), then `shift` more."""
    offsets = {"001A20": 2.0, "003A30": -1.0, "005A40": 0.5}
    rows = []
    for p in photos:
        age = int(p[4:6])
        for request in (-10, 20):
            change = request + offsets[p] + shift
            rows.append({"photo": p, "target": age + request, "requested_change": request,
                         "apparent_change": change, "identity_distance": 0.2 + 0.01 * shift,
                         "background_mae": 0.5})
    return rows


def main():
    bad = []
    this = {"full": outputs(0.0), "shading": outputs(0.0)}
    # The baseline aged everything one year further and lacks photo 005A40 and "shading".
    baseline = {"date": "earlier", "outputs": {"full": outputs(1.0, photos=("001A20", "003A30"))}}
    paired = run.paired_with(this, baseline)
    if set(paired) != {"full"}:
        bad.append(f"variants paired: {sorted(paired)} (expected only full)")
    full = paired.get("full", {})
    if full.get("outputs") != 4:
        bad.append(f"pairs: {full.get('outputs')} (expected 4: 2 photos x 2 targets)")
    change = full.get("apparent_change", {})
    if abs((change.get("mean") or 0) + 1.0) > 1e-9 or abs(change.get("error") or 0) > 1e-9:
        bad.append(f"apparent change {change} (expected −1 ± 0)")
    # |c − r| this run less the baseline's: photo 001A20 |2| − |3| = −1, photo 003A30 |−1| − |0| = +1.
    error = full.get("age_error", {})
    if abs(error.get("mean", 1)) > 1e-9 or abs((error.get("error") or 0) - 1.0) > 1e-9:
        bad.append(f"age error {error} (expected 0 ± 1: −1 and +1 over two photos)")
    identity = full.get("identity_distance", {})
    if abs((identity.get("mean") or 0) + 0.01) > 1e-9:
        bad.append(f"identity distance {identity} (expected −0.01)")
    by_offset = full.get("apparent_change_by_offset", {})
    if sorted(by_offset) != ["+20", "-10"] or any(abs(v["mean"] + 1.0) > 1e-9 for v in by_offset.values()):
        bad.append(f"by offset {by_offset} (expected −1 at −10 and +20)")
    itself = run.paired_with(this, {"outputs": this})
    if any(abs(x[m]["mean"]) > 0 for x in itself.values() for m in run.PAIRED_MEASURES):
        bad.append("a run paired with itself differs")
    table = run.format_table({
        "photos": 3, "subjects": 3, "offsets": [-10, 20], "date": "now", "machine": "test",
        "age_model_on_inputs": {"mae": None, "bias": None}, "variants": {}, "longitudinal": {}, "failures": [],
        "paired_with_baseline": {"baseline": "b.json", "baseline_date": "earlier", "variants": paired}})
    if "| full | 4 | +0.00 ± 1.00 | -1.00 ± 0.00 |" not in table:
        bad.append("the table's paired row is missing or wrong:\n" + table)
    if bad:
        print("eval pairing: FAILED:\n  " + "\n  ".join(bad), file=sys.stderr)
        return 1
    print("eval pairing: ok", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
