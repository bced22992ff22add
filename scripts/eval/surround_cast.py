#!/usr/bin/env python3
"""Does a FG-NET subject's photo colour drift with age where nothing ages?

For every colour adult photo of ../shared/data/fgnet: the chromaticity (R and B share of
the mean linear RGB) and median HSV saturation of a central face box and of the photo's
surround (outside the landmark box widened by 30 %). Prints, within subjects (values
relative to the subject's mean), their change per decade of age, and the face's change per
decade with the surround held (least squares on age and the surround's value).

Run with the eval venv: /tmp/faceage-eval-venv/bin/python scripts/eval/surround_cast.py
"""
import glob
import os
import re
import sys
from pathlib import Path

import numpy as np
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from run import read_pts  # noqa: E402  (the eval's own .pts reader)

DATA = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "../../../shared/data/fgnet")


def linear(image):
    return np.where(image <= 0.04045, image / 12.92, ((image + 0.055) / 1.055) ** 2.4)


def chroma(pixels):
    mean = pixels.mean(0)
    return [mean[0] / mean.sum(), mean[2] / mean.sum()]


def saturation(pixels):
    top = pixels.max(1)
    return float(np.median((top - pixels.min(1)) / np.maximum(top, 1e-3)))


def measure(image_path):
    name = os.path.basename(image_path).split(".")[0]
    match = re.match(r"(\d+)A(\d+)", name, re.I)
    points_path = os.path.join(DATA, "points", name.lower() + ".pts")
    if not match or int(match.group(2)) < 18 or not os.path.exists(points_path):
        return None
    pts = read_pts(Path(points_path))
    rgb = linear(np.asarray(Image.open(image_path).convert("RGB")).astype(np.float64) / 255)
    h, w = rgb.shape[:2]
    (x0, y0), (x1, y1) = pts.min(0), pts.max(0)
    cx, cy, sx, sy = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) * 0.25, (y1 - y0) * 0.2
    face = rgb[int(max(cy - sy, 0)):int(cy + sy), int(max(cx - sx, 0)):int(cx + sx)].reshape(-1, 3)
    outside = np.ones((h, w), bool)
    mx, my = (x1 - x0) * 0.3, (y1 - y0) * 0.3
    outside[int(max(y0 - my, 0)):int(min(y1 + my, h)), int(max(x0 - mx, 0)):int(min(x1 + mx, w))] = False
    surround = rgb[outside]
    if len(surround) < 1000 or saturation(face) < 0.05:  # a tight crop, or black and white
        return None
    return [int(match.group(1)), int(match.group(2))] + chroma(face) + chroma(surround) + [
        saturation(face), saturation(surround)]


def main():
    rows = np.array([r for r in map(measure, sorted(glob.glob(os.path.join(DATA, "images", "*")))) if r])
    subjects = rows[:, 0]
    seen_twice = [s for s in np.unique(subjects) if (subjects == s).sum() >= 2]

    def relative(column):
        return np.concatenate([rows[subjects == s, column] - rows[subjects == s, column].mean() for s in seen_twice])

    age = relative(1)
    print(f"{len(rows)} colour adult photos, {len(seen_twice)} subjects seen at least twice")
    for name, face, surround in [("R share", 2, 4), ("B share", 3, 5), ("saturation", 6, 7)]:
        y, s = relative(face), relative(surround)
        design = np.stack([age, s], 1)
        coef = np.linalg.lstsq(design, y, rcond=None)[0]
        residual = y - design @ coef
        se = np.sqrt(np.diag(residual @ residual / (len(y) - 2) * np.linalg.inv(design.T @ design)))
        print(f"{name}: per decade face {10 * (age @ y) / (age @ age):+.4f}, surround {10 * (age @ s) / (age @ age):+.4f}; "
              f"face with the surround held {10 * coef[0]:+.4f} ± {10 * se[0]:.4f}, "
              f"face per unit of surround {coef[1]:+.3f} ± {se[1]:.3f}")


if __name__ == "__main__":
    main()
