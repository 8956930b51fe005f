#!/usr/bin/env python3
"""Test-time sensitivity of a keypoint model on a GANerated-layout set: how its figures move
when the images are changed in one global way (tone, colour, blur, noise, resolution, padding).

A change that *raises* the figure says where our renders and the set differ; one that lowers it
says what the model leans on. This is measurement only: the perturbed copies go to a scratch
folder, are read by `egograsp-host eval`, and are never trained on (the realistic set is test
material; docs/models.md, "Where the realistic set differs, tested at evaluation").

    python3 dev-tools/realval-sensitivity.py --model models/edge96-posture-f32.onnx \
        --set ../shared/realval/ganerated_left --scratch /tmp/rv [--only sat0,pad-symmetric]

Needs Pillow and numpy, and a release build of egograsp-host (--host, default
target/release/egograsp-host). Prints one line per change: AUC 0-30 px, mean px and 3-D mm,
with the object and without.
"""
import argparse
import json
import os
import shutil
import subprocess
import sys

import numpy as np
from PIL import Image, ImageFilter

IMAGE_SUFFIX = "_color_composed.png"
LABEL_2D_SUFFIX = "_joint2D.txt"

# name -> (kind, value)
CHANGES = {
    "none": ("none", 0),
    "bright-30": ("bright", -30), "bright+30": ("bright", 30),
    "gamma0.7": ("gamma", 0.7), "gamma1.4": ("gamma", 1.4),
    "contrast0.7": ("contrast", 0.7), "contrast1.35": ("contrast", 1.35),
    "sat0": ("sat", 0.0), "sat0.5": ("sat", 0.5), "sat1.5": ("sat", 1.5),
    "warm1.15": ("warm", 1.15), "warm0.85": ("warm", 0.85),
    "blur0.6": ("blur", 0.6), "blur1.6": ("blur", 1.6), "sharpen": ("sharpen", 120),
    "noise8": ("noise", 8), "down2": ("down", 2),
    # Padding: 48 px on every side, labels moved with it, so the labels' 1.5x square no longer
    # reaches past the image's end; the fill is what the crop reads there instead of black.
    "pad-black": ("pad", "constant"), "pad-edge": ("pad", "edge"),
    "pad-symmetric": ("pad", "symmetric"), "pad-grey": ("pad", "grey"),
}
PAD_PX = 48


def change_image(im, kind, val, rng):
    a = np.asarray(im).astype(np.float32)
    if kind == "none":
        return im
    if kind == "gamma":
        a = 255 * (a / 255) ** val
    elif kind == "contrast":
        a = (a - a.mean()) * val + a.mean()
    elif kind == "bright":
        a = a + val
    elif kind == "sat":
        g = a.mean(axis=2, keepdims=True)
        a = g + (a - g) * val
    elif kind == "warm":
        a = a * np.array([val, 1.0, 2 - val])
    elif kind == "blur":
        return im.filter(ImageFilter.GaussianBlur(val))
    elif kind == "sharpen":
        return im.filter(ImageFilter.UnsharpMask(radius=2, percent=int(val), threshold=0))
    elif kind == "noise":
        a = a + rng.normal(0, val, a.shape)
    elif kind == "down":
        w, h = im.size
        return im.resize((int(w / val), int(h / val)), Image.BILINEAR).resize((w, h), Image.BILINEAR)
    elif kind == "pad":
        u = np.asarray(im)
        width = ((PAD_PX, PAD_PX), (PAD_PX, PAD_PX), (0, 0))
        if val == "grey":
            b = np.pad(u, width, constant_values=128)
        else:
            b = np.pad(u, width, mode=val)
        return Image.fromarray(b)
    return Image.fromarray(np.clip(a, 0, 255).astype(np.uint8))


def write_copy(src, dst, kind, val):
    rng = np.random.default_rng(0)
    for root, _, files in os.walk(src):
        out = os.path.join(dst, os.path.relpath(root, src))
        os.makedirs(out, exist_ok=True)
        for n in sorted(files):
            p = os.path.join(root, n)
            if n.endswith(IMAGE_SUFFIX):
                change_image(Image.open(p).convert("RGB"), kind, val, rng).save(os.path.join(out, n))
            elif n.endswith(LABEL_2D_SUFFIX) and kind == "pad":
                v = [float(x) + PAD_PX for x in open(p).read().replace(",", " ").split()]
                with open(os.path.join(out, n), "w") as f:
                    f.write(",".join("%.6f" % x for x in v))
            else:
                shutil.copy(p, os.path.join(out, n))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--set", required=True, help="a GANerated-layout folder (noObject/, withObject/)")
    ap.add_argument("--scratch", required=True, help="where the perturbed copies are written")
    ap.add_argument("--host", default="target/release/egograsp-host")
    ap.add_argument("--only", default="", help="comma-separated change names (default: all)")
    args = ap.parse_args()
    names = [n for n in args.only.split(",") if n] or list(CHANGES)
    for n in names:
        if n not in CHANGES:
            sys.exit(f"--only: `{n}` is not one of {', '.join(CHANGES)}")
    print("change | AUC with / without | mean px with / without | 3-D mm with / without")
    for n in names:
        kind, val = CHANGES[n]
        dst = os.path.join(args.scratch, n)
        if not os.path.isdir(dst):
            write_copy(args.set, dst, kind, val)
        figs = {}
        for sub in ["withObject", "noObject"]:
            r = subprocess.run([args.host, "eval", "--model", args.model, "--dataset", f"ganerated:{dst}",
                                "--subset", sub, "--json"], capture_output=True, text=True)
            if r.returncode != 0:
                sys.exit(f"{n} {sub}: eval failed: {r.stderr.strip()}")
            figs[sub] = json.loads(r.stdout)
        w, o = figs["withObject"], figs["noObject"]
        print(f"{n} | {w['auc_2d']:.3f} / {o['auc_2d']:.3f} | {w['mean_2d_px']:.1f} / {o['mean_2d_px']:.1f} | "
              f"{w['mean_3d_mm']:.1f} / {o['mean_3d_mm']:.1f}", flush=True)


if __name__ == "__main__":
    main()
