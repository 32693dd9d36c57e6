#!/usr/bin/env python3
"""softcap NCC stereo versus OpenCV StereoBM / StereoSGBM on the Middlebury pairs.

    python3 bench/stereo_opencv.py            # creates bench/.venv on first use

Runs `cargo run --release --example middlebury_eval -- --out DIR` (softcap's matcher:
disparity maps, pair list, search ranges, timings), then OpenCV's StereoBM and
StereoSGBM on the same grey images with the same number of disparities, and scores all
three with one metric (this file): bad pixels (|d - gt| > 1 and > 2 px) over the
non-occluded pixels where the method returns a disparity, coverage of the non-occluded
pixels, and the time per pair (best of 3; softcap runs before and after OpenCV and keeps
the faster run). Non-occluded as in examples/middlebury_eval.rs
(left-right GT check where both GT views exist, else every pixel with known GT).
Prints one Markdown table.
"""

import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
VENV = os.path.join(HERE, ".venv")


def ensure_venv():
    py = os.path.join(VENV, "bin", "python")
    if os.path.abspath(sys.executable).startswith(os.path.abspath(VENV)):
        return
    if not os.path.exists(py):
        subprocess.check_call([sys.executable, "-m", "venv", VENV])
        subprocess.check_call([py, "-m", "pip", "install", "-q", "opencv-python-headless", "numpy"])
    os.execv(py, [py] + sys.argv)


ensure_venv()

import cv2  # noqa: E402
import numpy as np  # noqa: E402


def read_pfm(path):
    with open(path, "rb") as f:
        magic = f.readline().strip()
        if magic != b"Pf":
            raise ValueError(f"{path}: not a grey PFM")
        w, h = map(int, f.readline().split())
        scale = float(f.readline())
        data = np.frombuffer(f.read(4 * w * h), dtype="<f4" if scale < 0 else ">f4")
    return np.flipud(data.reshape(h, w)).astype(np.float32)


def read_gt(path, scale):
    if path.endswith(".pfm"):
        gt = read_pfm(path)
    else:
        gt = cv2.imread(path, cv2.IMREAD_UNCHANGED).astype(np.float32)
    gt = gt / scale
    gt[~np.isfinite(gt) | (gt <= 0)] = np.nan
    return gt


def non_occluded(gt_l, gt_r):
    valid = ~np.isnan(gt_l)
    if gt_r is None:
        return valid
    h, w = gt_l.shape
    xs = np.arange(w)[None, :].repeat(h, 0)
    xr = xs - np.nan_to_num(gt_l)
    inside = xr >= -0.5
    j = np.clip(np.floor(xr + 0.5), 0, w - 1).astype(int)
    dr = gt_r[np.arange(h)[:, None], j]
    return valid & inside & ~np.isnan(dr) & (np.abs(np.nan_to_num(dr, nan=1e9) - gt_l) <= 1.0)


def score(disp, gt, mask):
    have = np.isfinite(disp) & mask
    err = np.abs(disp[have] - gt[have])
    n = max(have.sum(), 1)
    return 100.0 * (err > 1).sum() / n, 100.0 * (err > 2).sum() / n, 100.0 * have.sum() / max(mask.sum(), 1)


def grey(path):
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)


def opencv_matchers(n):
    bm = cv2.StereoBM_create(numDisparities=n, blockSize=9)
    bm.setPreFilterCap(31)
    bm.setTextureThreshold(10)
    bm.setUniquenessRatio(15)
    bm.setSpeckleWindowSize(100)
    bm.setSpeckleRange(32)
    bm.setDisp12MaxDiff(1)
    bs = 3
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=n, blockSize=bs, P1=8 * bs * bs, P2=32 * bs * bs,
        disp12MaxDiff=1, preFilterCap=63, uniquenessRatio=10, speckleWindowSize=100,
        speckleRange=32, mode=cv2.STEREO_SGBM_MODE_SGBM)
    return [("OpenCV StereoBM", bm), ("OpenCV StereoSGBM", sgbm)]


def run_softcap(out):
    subprocess.check_call(
        ["cargo", "run", "--release", "--quiet", "--example", "middlebury_eval", "--", "--out", out],
        cwd=ROOT, stdout=subprocess.DEVNULL)
    with open(os.path.join(out, "softcap.json")) as f:
        return json.load(f)


def main():
    out = tempfile.mkdtemp(prefix="softcap_stereo_")
    info = run_softcap(out)
    data = info["data"]
    print(f"OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads\n")
    print("| pair | method | bad>1 % | bad>2 % | coverage % | time ms |")
    print("|---|---|---|---|---|---|")
    rows_of = {}
    for p in info["pairs"]:
        gt_l = read_gt(os.path.join(data, p["gt_left"]), p["scale"])
        gt_r = read_gt(os.path.join(data, p["gt_right"]), p["scale"]) if p["gt_right"] else None
        mask = non_occluded(gt_l, gt_r)
        left, right = grey(os.path.join(data, p["left"])), grey(os.path.join(data, p["right"]))
        rows = []
        ours = read_pfm(os.path.join(out, p["name"] + ".pfm"))
        rows.append(("softcap NCC",) + score(ours, gt_l, mask) + (1e3 * p["time_s"],))
        for name, matcher in opencv_matchers(p["num_disparities"]):
            best = 1e9
            for _ in range(3):
                t = time.perf_counter()
                raw = matcher.compute(left, right)
                best = min(best, time.perf_counter() - t)
            disp = raw.astype(np.float32) / 16.0
            disp[raw < 0] = np.inf
            rows.append((name,) + score(disp, gt_l, mask) + (1e3 * best,))
        rows_of[p["name"]] = rows
    # softcap once more after OpenCV, keeping the faster time of the two runs, so that
    # load from other work on a shared machine biases neither side.
    again = {p["name"]: p["time_s"] for p in run_softcap(out)["pairs"]}
    for p in info["pairs"]:
        rows = rows_of[p["name"]]
        first = rows[0]
        rows[0] = first[:4] + (min(first[4], 1e3 * again[p["name"]]),)
        for name, b1, b2, cov, ms in rows:
            print(f"| {p['name']} | {name} | {b1:.2f} | {b2:.2f} | {cov:.1f} | {ms:.1f} |")


if __name__ == "__main__":
    main()
