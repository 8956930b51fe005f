#!/usr/bin/env python3
"""2-D error of keypoint files (`annotate keypoints` or `synth-keypoints`) against a synthetic
session's `joints_2d_px`, per camera: median and the share within 10 px.

    python3 dev-tools/keypoint-error.py SESSION KEYPOINTS_DIR
"""
import glob
import json
import os
import sys

import numpy as np

session, kp_dir = sys.argv[1], sys.argv[2]
errs = {}
for f in sorted(glob.glob(os.path.join(kp_dir, "*.json"))):
    idx, cam = os.path.basename(f)[:-5].split("_", 1)
    rec = json.load(open(os.path.join(session, "frames", f"{idx}.json")))
    truth = np.array(rec["views"][cam]["joints_2d_px"])
    got = np.array([p if p else [np.nan, np.nan] for p in json.load(open(f))["keypoints_px"]])
    errs.setdefault(cam, []).extend(np.linalg.norm(got - truth, axis=1))
for cam, e in sorted(errs.items()):
    e = np.array(e)
    print(f"{cam}: median {np.nanmedian(e):.1f} px, within 10 px {np.mean(e < 10):.0%}")
