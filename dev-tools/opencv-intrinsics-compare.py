#!/usr/bin/env python3
"""OpenCV's intrinsics calibration on the views `calib bench intrinsics --write-views DIR`
wrote, beside ours, both against the true camera (K_true.json).

    egograsp-host calib bench intrinsics --target charuco --views 15 --write-views /tmp/v
    python3 dev-tools/opencv-intrinsics-compare.py /tmp/v --bin ./target/release/egograsp-host

OpenCV (opencv-contrib-python 4.10): ArucoDetector with CORNER_REFINE_SUBPIX; ChArUco
boards through CharucoDetector (interpolated chessboard corners, as OpenCV users calibrate),
grid boards through the marker corners; calibrateCamera with k3 and the tangential terms
fixed at zero, as our default `--model radial`. A side check only, never a dependency.
"""
import argparse
import glob
import json
import os
import subprocess
import sys

import cv2
import numpy as np


def dictionary(name):
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def undistortion_error(k_est, d_est, k_true, d_true, w, h):
    """Mean and max distance between each model's undistorted pixels (each through its own
    K) over a 33x19 grid: the figure `undistortion_error_px` computes in Rust."""
    xs = np.linspace(0, w - 1, 33)
    ys = np.linspace(0, h - 1, 19)
    pts = np.array([[x, y] for y in ys for x in xs], np.float64).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    a = cv2.undistortPointsIter(pts, k_est, d_est, None, k_est, crit).reshape(-1, 2)
    b = cv2.undistortPointsIter(pts, k_true, d_true, None, k_true, crit).reshape(-1, 2)
    e = np.linalg.norm(a - b, axis=1)
    return e.mean(), e.max()


def k_of(f):
    k = np.array([[f["fx"], 0, f["cx"]], [0, f["fy"], f["cy"]], [0, 0, 1]], np.float64)
    d = np.array((f.get("dist", []) + [0.0] * 5)[:5], np.float64)
    return k, d


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--bin", default="./target/release/egograsp-host")
    args = ap.parse_args()
    truth = json.load(open(os.path.join(args.dir, "K_true.json")))
    w, h = truth["width"], truth["height"]
    k_true, d_true = k_of(truth)
    board_path = os.path.join(args.dir, "board.json")
    if not os.path.exists(board_path):
        sys.exit("the cube has no OpenCV board equivalent: write views of --target grid or charuco")
    spec = json.load(open(board_path))
    dic = dictionary(spec["dictionary"])
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    images = sorted(glob.glob(os.path.join(args.dir, "view*.png")))
    obj_all, img_all = [], []
    if spec["kind"] == "charuco":
        board = cv2.aruco.CharucoBoard((spec["cols"], spec["rows"]), spec["square_mm"], spec["marker_mm"], dic)
        det = cv2.aruco.CharucoDetector(board, detectorParams=params)
        for p in images:
            g = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
            cc, ci, _, _ = det.detectBoard(g)
            if ci is None or len(ci) < 6:
                continue
            o, i = board.matchImagePoints(cc, ci)
            obj_all.append(o)
            img_all.append(i)
    else:
        board = cv2.aruco.GridBoard(
            (spec["cols"], spec["rows"]), spec["marker_mm"], spec["separation_mm"], dic
        )
        det = cv2.aruco.ArucoDetector(dic, params)
        for p in images:
            g = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
            corners, ids, _ = det.detectMarkers(g)
            if ids is None or len(ids) < 2:
                continue
            o, i = board.matchImagePoints(corners, ids)
            obj_all.append(o)
            img_all.append(i)
    flags = cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    rms, k_cv, d_cv, _, _ = cv2.calibrateCamera(obj_all, img_all, (w, h), None, None, flags=flags)
    out = subprocess.run(
        [args.bin, "calib", "intrinsics", *images, "--target", f"board:{board_path}", "--out", "/tmp/_k_ours.json"],
        capture_output=True,
        text=True,
    )
    if out.returncode != 0:
        sys.exit(out.stderr)
    ours = json.load(open("/tmp/_k_ours.json"))
    k_us, d_us = k_of(ours)
    print(f"{len(images)} views of {spec['kind']} ({len(obj_all)} used by OpenCV), truth fx {truth['fx']:.3f}")
    print("| | fx error | fy error | cx error | cy error | undistorted points mean / max | RMS |")
    print("|---|---|---|---|---|---|---|")
    for name, k, d, r in [("OpenCV 4.10", k_cv, d_cv.ravel()[:5], rms), ("egograsp", k_us, d_us, float("nan"))]:
        um, ux = undistortion_error(k, d, k_true, d_true, w, h)
        print(
            f"| {name} | {100 * (k[0, 0] / k_true[0, 0] - 1):+.4f} % | {100 * (k[1, 1] / k_true[1, 1] - 1):+.4f} % "
            f"| {k[0, 2] - k_true[0, 2]:+.3f} px | {k[1, 2] - k_true[1, 2]:+.3f} px | {um:.3f} / {ux:.3f} px | {r:.3f} |"
        )


if __name__ == "__main__":
    main()
