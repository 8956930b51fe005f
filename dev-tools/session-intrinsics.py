#!/usr/bin/env python3
"""K_<camera>.json for every camera of a synthetic session, from the renderer's own cameras
(frame 0): the true intrinsics, for benchmarks of what comes after calibration. A real rig's
K.json comes from `egograsp-host calib intrinsics`.

    python3 dev-tools/session-intrinsics.py SESSION OUTDIR
"""
import json
import os
import sys

session, out = sys.argv[1], sys.argv[2]
os.makedirs(out, exist_ok=True)
frame = json.load(open(os.path.join(session, "frames", "000000.json")))
for name, view in frame["views"].items():
    k = view["camera"]["intrinsics"]
    dist = [k.get(t, 0.0) for t in ("k1", "k2", "p1", "p2", "k3")]
    f = {"fx": k["fx"], "fy": k["fy"], "cx": k["cx"], "cy": k["cy"], "dist": dist, "width": k["width"], "height": k["height"]}
    path = os.path.join(out, f"K_{name}.json")
    json.dump(f, open(path, "w"), indent=1)
    print(path)
