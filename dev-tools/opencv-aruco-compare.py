#!/usr/bin/env python3
"""Side by side: OpenCV's ArUco detector and pose solvers against egograsp-host's, on rig
frames written by `egograsp-host synth --scene rig` (the renderer's geometry is the truth).

    pip install opencv-contrib-python==4.10.0.84 numpy
    egograsp-host synth --scene rig --count 20 --seed 1 --size 1280x720 --out /tmp/rig
    python3 dev-tools/opencv-aruco-compare.py /tmp/rig --bin target/release/egograsp-host

OpenCV: ArucoDetector with CORNER_REFINE_SUBPIX, then the cube pose by solvePnPRansac over
every detected cube corner refined by solvePnPRefineLM (OpenCV's board-style solve).
egograsp: `aruco detect --json` and `cube pose --json` with the view's K.json.
Corner errors are taken over the markers both found, so the two see the same markers.
Measurement only: nothing here is a dependency of the programs.
"""
import argparse
import glob
import json
import os
import subprocess
import tempfile

import cv2
import numpy as np


def rot_angle_deg(r):
    c = (np.trace(r) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("rig")
    ap.add_argument("--bin", default="target/release/egograsp-host")
    a = ap.parse_args()
    cube = json.load(open(os.path.join(a.rig, "cube.json")))
    markers = {m["id"]: np.array(m["corners_mm"], dtype=np.float64) for m in cube["markers"]}
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, cube["dictionary"]))
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(dictionary, params)
    err = {"opencv": [], "egograsp": []}
    found = {"opencv": 0, "egograsp": 0}
    pose_t = {"opencv": [], "egograsp": []}
    pose_r = {"opencv": [], "egograsp": []}
    tmp = tempfile.mkdtemp()
    for fj in sorted(glob.glob(os.path.join(a.rig, "frames", "*.json"))):
        frame = json.load(open(fj))
        # The record holds world_from_cube's columns (glam's column-major arrays).
        world_from_cube = np.array(frame["cube_from_world"]["rotation"]).T
        t_cube_from_world = np.array(frame["cube_from_world"]["translation_mm"])
        for name, view in frame["views"].items():
            cam = view["camera"]
            k = cam["intrinsics"]
            kmat = np.array([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1.0]])
            dist = np.array([k.get("k1", 0.0), k.get("k2", 0.0), k.get("p1", 0.0), k.get("p2", 0.0), k.get("k3", 0.0)])
            r_cw = np.array(cam["camera_from_world_rotation"])
            t_cw = np.array(cam["camera_from_world_translation_mm"])
            # camera_from_cube = camera_from_world · world_from_cube (cube origin at -Rᵀt).
            r_cc = r_cw @ world_from_cube
            t_cc = r_cw @ (-(world_from_cube @ t_cube_from_world)) + t_cw
            rvec_true, _ = cv2.Rodrigues(r_cc)
            img_path = os.path.join(a.rig, view["rgb"])
            gray = cv2.imread(img_path, cv2.IMREAD_GRAYSCALE)
            corners, ids, _ = detector.detectMarkers(gray)
            cv = {}
            if ids is not None:
                for c, i in zip(corners, ids.ravel()):
                    if int(i) in markers:
                        cv[int(i)] = c.reshape(4, 2).astype(np.float64)
            kpath = os.path.join(tmp, "K.json")
            json.dump({"fx": k["fx"], "fy": k["fy"], "cx": k["cx"], "cy": k["cy"], "dist": dist.tolist(),
                       "width": k["width"], "height": k["height"]}, open(kpath, "w"))
            out = subprocess.run([a.bin, "aruco", "detect", img_path, "--dict", cube["dictionary"], "--intrinsics",
                                  kpath, "--json"], capture_output=True, text=True, check=True).stdout
            ours = {m["id"]: np.array(m["corners"], dtype=np.float64) for m in json.loads(out) if m["id"] in markers}
            found["opencv"] += len(cv)
            found["egograsp"] += len(ours)
            for i in set(cv) & set(ours):
                truth, _ = cv2.projectPoints(markers[i], rvec_true, t_cc, kmat, dist)
                truth = truth.reshape(4, 2)
                for tag, c in (("opencv", cv[i]), ("egograsp", ours[i])):
                    e = np.linalg.norm(c - truth, axis=1)
                    if e.max() < 3.0:
                        err[tag].extend(e.tolist())
            if len(cv) >= 1:
                obj = np.concatenate([markers[i] for i in cv])
                imgp = np.concatenate([cv[i] for i in cv])
                ok, rvec, tvec, _ = cv2.solvePnPRansac(obj, imgp, kmat, dist, reprojectionError=3.0,
                                                       flags=cv2.SOLVEPNP_ITERATIVE if len(cv) > 1 else cv2.SOLVEPNP_IPPE)
                if ok:
                    rvec, tvec = cv2.solvePnPRefineLM(obj, imgp, kmat, dist, rvec, tvec)
                    r, _ = cv2.Rodrigues(rvec)
                    pose_t["opencv"].append(float(np.linalg.norm(tvec.ravel() - t_cc)))
                    pose_r["opencv"].append(rot_angle_deg(r.T @ r_cc))
            out = subprocess.run([a.bin, "cube", "pose", img_path, "--intrinsics", kpath, "--cube",
                                  os.path.join(a.rig, "cube.json"), "--json"], capture_output=True, text=True,
                                 check=True).stdout
            p = json.loads(out)
            if p["found"]:
                pose_t["egograsp"].append(float(np.linalg.norm(np.array(p["t_mm"]) - t_cc)))
                pose_r["egograsp"].append(rot_angle_deg(np.array(p["R"]).T @ r_cc))
    for tag in ("opencv", "egograsp"):
        e = np.array(err[tag])
        print(f"{tag:9s} markers {found[tag]:4d}  corner error mean {e.mean():.3f} px median {np.median(e):.3f} "
              f"p99 {np.percentile(e, 99):.3f}  cube pose ({len(pose_t[tag])} views) median "
              f"{np.median(pose_t[tag]):.3f} mm {np.median(pose_r[tag]):.3f} deg")


if __name__ == "__main__":
    main()
