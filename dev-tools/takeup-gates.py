#!/usr/bin/env python3
"""What a board's take-up thresholds trade, from `detector eval --refine ... --takeups CSV`.

Reads the CSV (one row per detector box taken through the keypoint model) and the eval's
JSON (for the number of labelled hands), and prints:
- the mean keypoint confidence and the detector score on boxes on a hand (IoU >= 0.5) and on
  boxes on none (IoU < 0.3), as 10th / 25th / 50th / 75th / 90th centiles, with each one's
  ranking AUC between the two;
- for pairs (min_score, min_takeup_confidence): the share of hands taken up with the
  keypoints' box at IoU >= 0.5, and the false boxes taken up;
- the same for a take-up level that falls as the box score rises,
  `level - k x (score - min_score)`.

A frame's hits are capped at two hands, so the figures match `detector eval --refine` to
within a box where two boxes land on one hand. docs/detector.md, "What the device takes up".

    H=./target/release/egograsp-host
    $H detector eval --model models/detector-int8.onnx --synthetic 400 --backgrounds data/backgrounds \
        --min-score 0.1 --refine models/edge96-border-int8.onnx --refine-confidence 0 \
        --takeups t.csv > t.json
    python3 dev-tools/takeup-gates.py t.csv t.json
"""
import bisect
import csv
import json
import sys


def load(csv_path, json_path):
    rows = []
    with open(csv_path) as f:
        for r in csv.DictReader(f):
            rows.append({
                "frame": r["frame"],
                "score": float(r["score"]),
                "confidence": float(r["confidence"]),
                "box_iou": float(r["box_iou"]),
                "kp_iou": float(r["keypoint_box_iou"]),
            })
    scores = json.load(open(json_path))
    return rows, scores[0]["hands"]


def centiles(v):
    v = sorted(v)
    return " / ".join(f"{v[min(len(v) - 1, int(len(v) * p))]:.2f}" for p in (0.1, 0.25, 0.5, 0.75, 0.9)) if v else "-"


def ranking_auc(pos, neg):
    neg = sorted(neg)
    if not pos or not neg:
        return float("nan")
    return sum(bisect.bisect_left(neg, x) + 0.5 * (bisect.bisect_right(neg, x) - bisect.bisect_left(neg, x)) for x in pos) / (
        len(pos) * len(neg))


def take_up(rows, hands, keep):
    per_frame, false = {}, 0
    for r in rows:
        if not keep(r):
            continue
        if r["kp_iou"] >= 0.5:
            per_frame[r["frame"]] = min(2, per_frame.get(r["frame"], 0) + 1)
        else:
            false += 1
    return sum(per_frame.values()) / max(hands, 1), false


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    rows, hands = load(sys.argv[1], sys.argv[2])
    print(f"{len(rows)} boxes, {hands} labelled hands")
    on_hand = [r for r in rows if r["box_iou"] >= 0.5]
    on_none = [r for r in rows if r["box_iou"] < 0.3]
    for key in ("confidence", "score"):
        pos, neg = [r[key] for r in on_hand], [r[key] for r in on_none]
        print(f"{key:>10}: on hands ({len(pos)}) {centiles(pos)}; on none ({len(neg)}) {centiles(neg)};"
              f" ranking AUC {ranking_auc(pos, neg):.3f}")
    print("\nmin_score  level  take-up  false boxes")
    for s in (0.3, 0.4, 0.5):
        for c in (0.0, 0.3, 0.4, 0.45, 0.5, 0.55, 0.6):
            rec, false = take_up(rows, hands, lambda r: r["score"] >= s and r["confidence"] >= c)
            print(f"{s:9.2f}  {c:5.2f}  {rec:7.3f}  {false:11d}")
    print("\nlevel falling with the score (min_score 0.5): level - k x (score - 0.5), floor 0.3")
    print("level     k  take-up  false boxes")
    for base in (0.55, 0.6):
        for k in (0.0, 0.25, 0.5, 1.0):
            rec, false = take_up(
                rows, hands, lambda r: r["score"] >= 0.5 and r["confidence"] >= max(0.3, base - k * (r["score"] - 0.5)))
            print(f"{base:5.2f}  {k:4.2f}  {rec:7.3f}  {false:11d}")


if __name__ == "__main__":
    main()
