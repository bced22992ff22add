#!/usr/bin/env python3
"""Does the result depend on the photo's resolution? And what does a large photo cost?

A photo (default: FG-NET's 041A21, 378 x 496, from ../shared/data; nothing is written into
the project) is enlarged --zoom times (Lanczos; 8 gives a 12-megapixel portrait) into a
temporary folder. Each faceage binary given (--faceage, repeatable: e.g. this build and
an older one, measured in the same run) ages both the photo and its enlargement with
automatic landmarks; the enlarged output is reduced back to the photo's size and compared
with the output of the photo itself. With --canvas WxH the enlargement is placed in the
middle of a larger canvas (a grey gradient), as a face is a small part of a camera's
portrait; the comparison takes the enlargement's part of the output. With
--photo-landmarks the enlargement is aged with the photo's landmarks, enlarged and moved
with it (a face the detector cannot find at a large photo's working size).

  consistency   mean |reduced enlarged output - output| (0..255 sRGB) over the face box
                (the saved landmarks' bounding box, grown by 10 %)
  floor         the same between the reduced enlarged INPUT and the input: what the
                enlargement and reduction alone change
  seconds       faceage's own total (series.json) for the photo and for its enlargement
                (median over --repeat rounds that alternate the binaries)
  x first       the enlargement's seconds over those of the first binary given
  MB large      peak resident memory of the enlargement's runs (GNU time, the largest)

Run with the evaluation venv (scripts/eval/setup.sh):
  /tmp/faceage-eval-venv/bin/python scripts/eval/large_photo.py --model out/fgnet.faceage
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[2]


def read_pts(path: Path) -> np.ndarray:
    text = path.read_text()
    body = text[text.index("{") + 1 : text.index("}")]
    return np.array([[float(v) for v in line.split()] for line in body.strip().splitlines()])


TIME = Path("/usr/bin/time")


def write_pts(path: Path, points: np.ndarray) -> None:
    lines = "\n".join(f"{x:.4f} {y:.4f}" for x, y in points)
    path.write_text(f"version: 1\nn_points: {len(points)}\n{{\n{lines}\n}}\n")


def age(faceage: Path, model: Path, image: Path, current: float, target: float, out: Path,
        landmarks: Path | None = None) -> tuple[dict, float]:
    """Runs faceage (automatic landmarks unless given); returns its series.json and its peak
    memory in MB (NaN without GNU time)."""
    command = [str(faceage), "age", "--model", str(model), "--image", str(image), "--age", str(current),
               "--to", str(target), "--out", str(out), "--save-landmarks"]
    if landmarks is not None:
        command += ["--landmarks", str(landmarks)]
    timed = [str(TIME), "-f", "peak-kb %M"] + command if TIME.exists() else command
    result = subprocess.run(timed, capture_output=True, text=True)
    if result.returncode != 0:
        sys.exit(f"large_photo: {' '.join(command)} failed:\n{result.stderr}")
    peak = [line for line in result.stderr.splitlines() if line.startswith("peak-kb ")]
    megabytes = int(peak[-1].split()[1]) / 1024 if peak else float("nan")
    return json.loads((out / "series.json").read_text()), megabytes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--faceage", type=Path, action="append",
                    help="faceage binary (repeatable; default target/release/faceage)")
    ap.add_argument("--photo", type=Path, default=ROOT / ".." / "shared" / "data" / "fgnet" / "images" / "041A21.JPG")
    ap.add_argument("--age", type=float, default=21.0, help="the person's age in the photo")
    ap.add_argument("--to", type=float, default=51.0, help="target age")
    ap.add_argument("--zoom", type=int, default=8)
    ap.add_argument("--canvas", help="WxH: place the enlargement in the middle of a canvas this large")
    ap.add_argument("--repeat", type=int, default=1, help="rounds over the binaries (median seconds)")
    ap.add_argument("--photo-landmarks", action="store_true",
                    help="age the enlargement with the photo's own automatic landmarks, enlarged and "
                         "moved with it, instead of detecting its face (a face too small for the "
                         "detector's working size, or a build that cannot find it)")
    args = ap.parse_args()
    binaries = args.faceage or [ROOT / "target" / "release" / "faceage"]

    with tempfile.TemporaryDirectory(prefix="faceage-large-") as tmp:
        tmp = Path(tmp)
        photo = Image.open(args.photo).convert("RGB")
        large = photo.resize((photo.width * args.zoom, photo.height * args.zoom), Image.LANCZOS)
        large_path = tmp / "large.png"
        # Where the enlargement lies in what faceage ages (the whole of it without a canvas).
        place = (0, 0, large.width, large.height)
        if args.canvas:
            width, height = (int(v) for v in args.canvas.lower().split("x"))
            if width < large.width or height < large.height:
                sys.exit(f"large_photo: --canvas {args.canvas} is smaller than the enlargement "
                         f"({large.width}x{large.height})")
            ramp = np.linspace(60, 160, width)[None, :, None] * np.ones((height, 1, 3))
            canvas = Image.fromarray(ramp.astype(np.uint8))
            left, top = (width - large.width) // 2, (height - large.height) // 2
            canvas.paste(large, (left, top))
            place = (left, top, left + large.width, top + large.height)
            canvas.save(large_path)
        else:
            large.save(large_path)
        small = np.asarray(photo, dtype=np.float64)
        back = np.asarray(large.resize(photo.size, Image.LANCZOS), dtype=np.float64)
        canvas_note = f" in a {args.canvas} canvas" if args.canvas else ""
        print(f"{args.photo.name}: {photo.width}x{photo.height} and x{args.zoom} "
              f"({large.width}x{large.height}){canvas_note}, aged {args.age:g} -> {args.to:g}")
        # Rounds alternate the binaries, so that a host that slows down or speeds up
        # during the run weighs on each alike; the medians are printed.
        results = {index: {"photo": [], "large": [], "mb": []} for index in range(len(binaries))}
        outs = {}
        for _ in range(args.repeat):
            for index, binary in enumerate(binaries):
                for name, image in (("photo", args.photo), ("large", large_path)):
                    out = tmp / f"{index}-{name}"
                    landmarks = None
                    if name == "large" and args.photo_landmarks:
                        # Pixel centres: photo pixel x covers [x - ½, x + ½) and lands on
                        # zoom of the enlargement's.
                        points = read_pts(next(outs[index, "photo"].glob("*.pts")))
                        landmarks = tmp / f"{index}-large.pts"
                        write_pts(landmarks, (points + 0.5) * args.zoom - 0.5 + np.array(place[:2]))
                    (series, megabytes) = age(binary, args.model, image, args.age, args.to, out, landmarks)
                    results[index][name].append(series["total_seconds"])
                    if name == "large":
                        results[index]["mb"].append(megabytes)
                    outs[index, name] = out
        print(f"{'binary':<40} {'consistency':>11} {'floor':>6} {'s photo':>8} {'s large':>8} {'× first':>8} "
              f"{'MB large':>9}")
        first_large = None
        for index, binary in enumerate(binaries):
            target = f"age_{int(round(args.to)):03d}.png"
            aged = np.asarray(Image.open(outs[index, "photo"] / target).convert("RGB"), dtype=np.float64)
            aged_large = Image.open(outs[index, "large"] / target).convert("RGB").crop(place)
            aged_back = np.asarray(aged_large.resize(photo.size, Image.LANCZOS), dtype=np.float64)
            points = read_pts(next(outs[index, "photo"].glob("*.pts")))
            (x0, y0), (x1, y1) = points.min(axis=0), points.max(axis=0)
            grow = 0.1 * max(x1 - x0, y1 - y0)
            box = (slice(max(int(y0 - grow), 0), int(y1 + grow) + 1), slice(max(int(x0 - grow), 0), int(x1 + grow) + 1))
            consistency = np.abs(aged_back[box] - aged[box]).mean()
            floor = np.abs(back[box] - small[box]).mean()
            seconds = [float(np.median(results[index][n])) for n in ("photo", "large")]
            first_large = first_large or seconds[1]
            megabytes = max(results[index]["mb"])
            print(f"{str(binary):<40} {consistency:>11.2f} {floor:>6.2f} {seconds[0]:>8.1f} {seconds[1]:>8.1f} "
                  f"{seconds[1] / first_large:>8.3f} {megabytes:>9.0f}")


if __name__ == "__main__":
    main()
