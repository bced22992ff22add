#!/usr/bin/env python3
"""Compares faceage's pure-Rust dlib shape predictor with dlib itself on FG-NET.

Runs the landmark_bench example with --dump (grey images + Rust predictions on the
same boxes), then runs dlib (PyPI wheel `dlib-bin`, installed into a venv under
/tmp if missing) on the same grey images and boxes. dlib returns whole-pixel parts,
so the Rust points are compared after rounding as well as raw. Also fits the
SeetaFace→dlib box mapping (DLIB_FROM_SEETA in runtime/src/landmarking/mod.rs)
from dlib's own HOG detector boxes.

    python3 scripts/check_landmarks_vs_dlib.py [--limit N] [--data ../shared/data/fgnet]
Exit status 1 when the mean disagreement exceeds 0.5 px.
"""
import argparse, json, os, subprocess, sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
VENV = "/tmp/faceage-dlib-venv"


def ensure_dlib():
    try:
        import dlib, numpy  # noqa: F401
        return None
    except ImportError:
        py = os.path.join(VENV, "bin", "python")
        if os.environ.get("FACEAGE_IN_VENV"):
            sys.exit("dlib not importable inside the venv")
        if not os.path.exists(py):
            subprocess.check_call([sys.executable, "-m", "venv", VENV])
        subprocess.check_call([py, "-m", "pip", "install", "-q", "dlib-bin", "numpy"])
        env = dict(os.environ, FACEAGE_IN_VENV="1")
        sys.exit(subprocess.call([py] + sys.argv, env=env))


def read_pgm(path):
    import numpy as np
    with open(path, "rb") as f:
        data = f.read()
    parts = data.split(b"\n", 3)
    w, h = map(int, parts[1].split())
    return np.frombuffer(parts[3], dtype=np.uint8).reshape(h, w).copy()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data", "fgnet"))
    ap.add_argument("--model", default="/usr/share/dlib/shape_predictor_68_face_landmarks.dat")
    ap.add_argument("--limit", type=int, default=100000)
    ap.add_argument("--dump", default="/tmp/faceage-landmark-dump")
    ap.add_argument("--no-build", action="store_true", help="reuse an existing dump")
    args = ap.parse_args()
    ensure_dlib()
    import dlib
    import numpy as np

    if not args.no_build:
        subprocess.check_call(
            ["cargo", "run", "-q", "-p", "faceage", "--release", "--example", "landmark_bench", "--",
             "--data", args.data, "--model", args.model, "--limit", str(args.limit), "--dump", args.dump],
            cwd=ROOT)
    sp = dlib.shape_predictor(args.model)
    hog = dlib.get_frontal_face_detector()
    diffs_raw, diffs_round, max_round, calib = [], [], 0.0, []
    names = sorted(n[:-5] for n in os.listdir(args.dump) if n.endswith(".json"))[: args.limit]
    for name in names:
        info = json.load(open(os.path.join(args.dump, name + ".json")))
        gray = read_pgm(os.path.join(args.dump, name + ".pgm"))
        cases = [("manual_box", "on_manual_box")] + ([("box", "points")] if "box" in info else [])
        for box_key, pts_key in cases:
            l, t, r, b = (int(round(v)) for v in info[box_key])
            shape = sp(gray, dlib.rectangle(l, t, r, b))
            ref = np.array([[p.x, p.y] for p in shape.parts()], dtype=np.float64)
            ours = np.array(info[pts_key], dtype=np.float64)
            d_raw = np.linalg.norm(ours - ref, axis=1)
            d_round = np.linalg.norm(np.floor(ours + 0.5) - ref, axis=1)
            diffs_raw.append(d_raw.mean())
            diffs_round.append(d_round.mean())
            max_round = max(max_round, d_round.max())
        if "seeta_box" in info:
            dets = hog(gray, 1)
            if len(dets):
                d = max(dets, key=lambda r: r.area())
                sl, st, sr, sb = info["seeta_box"]
                sw, sh = sr - sl + 1, sb - st + 1
                dw = d.right() - d.left() + 1
                calib.append(((d.left() + d.right()) / 2 - (sl + sr) / 2) / sw)
                calib[-1] = (calib[-1], ((d.top() + d.bottom()) / 2 - (st + sb) / 2) / sh, dw / (0.5 * (sw + sh)))
    print(f"{len(names)} images, {len(diffs_raw)} (image, box) cases")
    print(f"Rust vs dlib mean point distance: raw {np.mean(diffs_raw):.3f} px, rounded {np.mean(diffs_round):.3f} px; "
          f"worst case mean {np.max(diffs_round):.3f} px, worst point {max_round:.2f} px")
    if calib:
        c = np.array(calib)
        print(f"SeetaFace→dlib box over {len(c)} faces: centre shift x {np.median(c[:,0]):+.4f}, "
              f"y {np.median(c[:,1]):+.4f} (box sizes), scale {np.median(c[:,2]):.4f} (medians)")
    return 0 if np.mean(diffs_round) <= 0.5 else 1


if __name__ == "__main__":
    sys.exit(main())
