#!/usr/bin/env python3
"""Writes an init.json for a rendered capture from its ground truth: the true joints of
one frame (gt/joints.json, through models/joint_maps.toml) projected into every capture
camera, plus Gaussian pixel noise — what a person clicking the joints would give.

    python3 bench/make_init.py CAPTURE OUT.json [--frame 000000] [--noise-px 5] [--seed 0]

Evaluation tool only (it reads gt/, which the fit never does); standard library only.
"""
import argparse
import json
import math
import random
import re
import tomllib
from pathlib import Path


def read_matrices(path):
    """The `!!opencv-matrix` entries and the `names` list of an OpenCV FileStorage file."""
    text = Path(path).read_text()
    mats = {}
    for m in re.finditer(r"^(\w+): !!opencv-matrix\s*\n\s*rows: (\d+)\s*\n\s*cols: (\d+)\s*\n\s*dt: \w\s*\n\s*data: \[([^\]]*)\]", text, re.M):
        mats[m.group(1)] = [float(v) for v in m.group(4).replace("\n", " ").split(",")]
    names = re.search(r"^names:\s*\n((?:\s*- .*\n)+)", text, re.M)
    cams = [n.strip().strip('"').strip("'") for n in re.findall(r"- (.*)", names.group(1))] if names else []
    return cams, mats


def project(K, R, T, X):
    c = [sum(R[3 * i + j] * X[j] for j in range(3)) + T[i] for i in range(3)]
    x, y = c[0] / c[2], c[1] / c[2]
    return [K[0] * x + K[1] * y + K[2], K[4] * y + K[5]]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("capture")
    ap.add_argument("out")
    ap.add_argument("--frame", default=None)
    ap.add_argument("--noise-px", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    root = Path(a.capture)
    cams, intri = read_matrices(root / "intri.yml")
    _, extri = read_matrices(root / "extri.yml")
    gt = json.loads((root / "gt/joints.json").read_text())
    maps = tomllib.loads((Path(__file__).parent.parent / "models/joint_maps.toml").read_text())
    names = set(gt["joint_names"])
    mapping = next(m["joints"] for m in maps.values() if set(m["joints"]) <= names)
    frame = next(f for f in gt["frames"] if a.frame in (None, f["name"]))
    rng = random.Random(a.seed)
    views = {}
    for cam in cams:
        K, R, T = intri[f"K_{cam}"], extri[f"Rot_{cam}"], extri[f"T_{cam}"]
        views[cam] = {}
        for truth, joint in mapping.items():
            u, v = project(K, R, T, frame["joints"][truth])
            views[cam][joint] = [round(u + rng.gauss(0, a.noise_px), 2), round(v + rng.gauss(0, a.noise_px), 2)]
    Path(a.out).write_text(json.dumps({"frame": frame["name"], "views": views}, indent=1))


if __name__ == "__main__":
    main()
