#!/usr/bin/env python3
"""3-D joint error of `annotate fit` output against a synthetic session's truth, in the rig's
reference camera frame (default `left`): median, p95 and mean over all frames and joints.

    python3 dev-tools/annotation-error.py SESSION ANNOTATIONS_DIR [--reference left]
"""
import argparse
import glob
import json
import os

import numpy as np

ap = argparse.ArgumentParser()
ap.add_argument("session")
ap.add_argument("out")
ap.add_argument("--reference", default="left")
a = ap.parse_args()
errs = []
for path in sorted(glob.glob(os.path.join(a.out, "annotations", "*.json"))):
    ann = json.load(open(path))
    rec = json.load(open(os.path.join(a.session, "frames", f"{ann['index']:06d}.json")))
    truth = np.array(rec["views"][a.reference]["joints_3d_mm"])
    got = np.array(ann["joints_3d_mm"])
    errs.extend(np.linalg.norm(got - truth, axis=1))
e = np.array(errs)
print(f"{len(e) // 21} frames: 3-D joint error median {np.median(e):.2f} mm, p95 {np.percentile(e, 95):.2f} mm, mean {e.mean():.2f} mm")
