#!/usr/bin/env python3
"""Wraps a folder of pose files (`<frame>.json`, as `softcap model mesh --pose` reads them and
as earlier softcap versions wrote them) into a minimal `result.json`, so that
`softcap evaluate` can score them.

usage: bench/poses_to_result.py POSES_DIR OUT.json

Only what `evaluate` reads is real: the model, the up axis, the shape (taken from the first
pose file that has one) and each frame's root position and angles. Per-frame diagnostics
(points, IoU, flags) are left empty.
"""
import json
import pathlib
import sys


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    folder = pathlib.Path(sys.argv[1])
    files = sorted(folder.glob("*.json"))
    if not files:
        sys.exit(f"{folder}: no pose files (*.json)")
    poses = [(f.stem, json.loads(f.read_text())) for f in files]
    shape = next((p["shape"] for _, p in poses if p.get("shape")), {})
    first = poses[0][1]
    frames = [
        {
            "name": name,
            "translation_m": p["translation_m"],
            "angles_deg": p.get("angles_deg", {}),
            "joints_m": {},
            "points": 0,
            "points_from": "none",
            "rays": [],
            "iou": [],
            "iou_from": "masks",
            "inliers": None,
            "residual_rms": {},
            "iterations": 0,
            "reinitialized": False,
            "trusted": True,
            "flags": [],
        }
        for name, p in poses
    ]
    timings = dict.fromkeys(
        ["stereo_s", "silhouettes_s", "initialization_s", "tracking_s",
         "global_fit_s", "refinement_s", "scoring_s", "total_s"], 0.0)
    result = {
        "format": "softcap-result",
        "version": 1,
        "softcap": "pose files",
        "model": first.get("model", "human"),
        "up": first.get("up", "z"),
        "cameras": [],
        "shape": shape,
        "frames": frames,
        "initialization": {"frame": poses[0][0], "clicks": None, "score": 0.0, "hypotheses": []},
        "sequence_flags": [],
        "notes": [f"converted from the pose files in {folder}"],
        "timings_s": timings,
    }
    pathlib.Path(sys.argv[2]).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
