#!/usr/bin/env python3
"""How an evaluation run's outputs change the face's proportions, against people's.

Landmarks every input and output of a `run.py` run (one variant, some offsets) and every
adult FG-NET photo with `faceage landmarks` (dlib's 68 points), and prints, per requested
offset, the mean change of a few landmark ratios (output less input, in outer eye-corner
distances) next to the within-subject trend of FG-NET's adults, scaled to the same years
(a pooled regression of each subject's deviations from its own means).

    scripts/eval/shape_ratios.py --eval out/eval --faceage target/release/faceage

Run with the evaluation's virtual environment (scripts/eval/setup.sh: numpy).
"""

import argparse
import re
import subprocess
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
NAME = re.compile(r"(\d{3})A(\d{2})")


def read_pts(path):
    text = path.read_text()
    values = text.split("{")[1].split("}")[0].split()
    return np.array(list(map(float, values))).reshape(-1, 2)


def lids(p, scale):
    """Upper and lower lid distances from each eye's corner line, both eyes averaged."""
    d = p[45] - p[36]
    u = d / np.linalg.norm(d)
    down = np.array([-u[1], u[0]])
    upper, lower = [], []
    for c0, c1, up, lo in [(36, 39, (37, 38), (40, 41)), (42, 45, (43, 44), (46, 47))]:
        base = (p[c0] + p[c1]) / 2
        upper.append(-np.mean([(p[i] - base) @ down for i in up]) / scale)
        lower.append(np.mean([(p[i] - base) @ down for i in lo]) / scale)
    return np.mean(upper), np.mean(lower)


def ratios(p):
    scale = np.linalg.norm(p[45] - p[36])
    upper, lower = lids(p, scale)
    dist = lambda a, b: np.linalg.norm(p[a] - p[b]) / scale  # noqa: E731
    return {
        "jaw width (4–12)": dist(4, 12),
        "face width (0–16)": dist(0, 16),
        "nose base to chin (33–8)": dist(33, 8),
        "mouth width (48–54)": dist(48, 54),
        "upper lid": upper,
        "lower lid": lower,
        "eye opening": upper + lower,
    }


def landmark(faceage, photos, out):
    """`faceage landmarks` of a folder; a photo without a face is left out (and listed)."""
    run = subprocess.run([str(faceage), "landmarks", str(photos), "--out", str(out)], capture_output=True, text=True)
    if run.returncode != 0 and "have no landmarks" not in run.stderr:
        raise SystemExit(run.stderr)
    if run.stderr.strip():
        print(run.stderr.strip().splitlines()[-1])
    return {f.stem: ratios(read_pts(f)) for f in out.glob("*.pts")}


def within_subject_trend(by_photo, years):
    """Per ratio: the pooled within-subject slope × `years` and its standard error."""
    subjects = {}
    for stem, r in by_photo.items():
        m = NAME.match(stem)
        if m and int(m.group(2)) >= 18:
            subjects.setdefault(m.group(1), []).append((int(m.group(2)), r))
    trend = {}
    for key in next(iter(by_photo.values())):
        xs, ys = [], []
        for photos in subjects.values():
            if len(photos) < 2:
                continue
            ages = np.array([a for a, _ in photos], float)
            values = np.array([r[key] for _, r in photos])
            xs += list(ages - ages.mean())
            ys += list(values - values.mean())
        xs, ys = np.array(xs), np.array(ys)
        slope = xs @ ys / (xs @ xs)
        residual = ys - slope * xs
        se = np.sqrt(residual @ residual / (len(xs) - 2) / (xs @ xs))
        trend[key] = (slope * years, se * abs(years), len(xs))
    return trend


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--eval", type=Path, required=True, help="a run.py output folder")
    ap.add_argument("--variant", default="full")
    ap.add_argument("--offsets", default="-20,30")
    ap.add_argument("--faceage", type=Path, default=ROOT / "target" / "release" / "faceage")
    ap.add_argument("--data", type=Path, default=ROOT / ".." / "shared" / "data" / "fgnet")
    args = ap.parse_args()
    offsets = [int(o) for o in args.offsets.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        inputs, outputs = tmp / "inputs", tmp / "outputs"
        inputs.mkdir()
        outputs.mkdir()
        for f in (args.eval / "inputs").glob("*_input.png"):
            (inputs / f.name).symlink_to(f.resolve())
        for folder in sorted((args.eval / "aged" / args.variant).iterdir()):
            m = NAME.match(folder.name)
            if not m:
                continue
            for offset in offsets:
                aged = folder / f"age_{int(m.group(2)) + offset:03d}.png"
                if aged.exists():
                    (outputs / f"{folder.name}_{offset:+d}.png").symlink_to(aged.resolve())
        inputs_r = landmark(args.faceage, inputs, tmp / "inputs_pts")
        outputs_r = landmark(args.faceage, outputs, tmp / "outputs_pts")
        people = landmark(args.faceage, args.data / "images", tmp / "fgnet_pts")
    keys = list(next(iter(inputs_r.values())))
    for offset in offsets:
        changes = []
        for stem, r in outputs_r.items():
            name, _ = stem.rsplit("_", 1)
            if stem.endswith(f"_{offset:+d}") and f"{name}_input" in inputs_r:
                changes.append({k: r[k] - inputs_r[f"{name}_input"][k] for k in keys})
        trend = within_subject_trend(people, offset)
        n_people = next(iter(trend.values()))[2]
        print(f"\n{offset:+d} years ({len(changes)} outputs of {args.variant}; people: {n_people} adult photos "
              "of subjects seen twice), in outer eye-corner distances:\n")
        print(f"| ratio | people (within subjects) | {args.variant} |")
        print("|---|---|---|")
        for k in keys:
            slope, se, _ = trend[k]
            print(f"| {k} | {slope:+.4f} ± {se:.4f} | {np.mean([c[k] for c in changes]):+.4f} |")


if __name__ == "__main__":
    main()
