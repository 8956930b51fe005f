#!/usr/bin/env python3
"""MediaPipe Hands 0.10.21 on the bundled clip, for the side-by-side speed comparison with
`egograsp bench` (docs/speed.md). Not a test and not a dependency of either program.

    pip install mediapipe==0.10.21          # bundles its models; opencv comes with it
    taskset -c 0 python3 dev-tools/mediapipe-bench.py [--clip clips/demo] [--loops 3]
    taskset -c 0 target/release/egograsp bench

Video mode (`static_image_mode=False`, one hand, tracking between detections), the lite
(`model_complexity=0`) and full (1) landmark models; `hands.process` is timed per frame on
RGB frames decoded beforehand (egograsp's bench times decode separately as well). The first
loop warms up and is not counted. Prints p50 / p95 per model.
"""

import argparse
import json
import os
import statistics
import sys
import time


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clip", default="clips/demo")
    ap.add_argument("--loops", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    try:
        import cv2
        import mediapipe as mp
    except ImportError as e:
        print(f"mediapipe-bench: {e}; pip install mediapipe==0.10.21", file=sys.stderr)
        return 2
    with open(os.path.join(args.clip, "clip.json")) as f:
        clip = json.load(f)
    frames = []
    for fr in clip["frames"]:
        img = cv2.imread(os.path.join(args.clip, fr["file"]), cv2.IMREAD_COLOR)
        if img is None:
            print(f"mediapipe-bench: {fr['file']}: does not decode", file=sys.stderr)
            return 1
        frames.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
    results = {"mediapipe": mp.__version__, "frames": len(frames), "loops": args.loops, "models": {}}
    for name, complexity in (("lite", 0), ("full", 1)):
        times = []
        found = 0
        with mp.solutions.hands.Hands(
            static_image_mode=False,
            max_num_hands=1,
            model_complexity=complexity,
            min_detection_confidence=0.5,
            min_tracking_confidence=0.5,
        ) as hands:
            for loop in range(args.loops + 1):
                for img in frames:
                    t0 = time.perf_counter()
                    r = hands.process(img)
                    dt = (time.perf_counter() - t0) * 1e3
                    if loop > 0:
                        times.append(dt)
                        found += r.multi_hand_landmarks is not None
        times.sort()
        p95 = times[min(len(times) - 1, round(0.95 * (len(times) - 1)))]
        results["models"][name] = {
            "p50_ms": statistics.median(times),
            "p95_ms": p95,
            "frames_timed": len(times),
            "frames_with_hand": found,
        }
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(f"MediaPipe Hands {results['mediapipe']}, {len(frames)} frames x {args.loops} loops, video mode, 1 hand")
        for name, r in results["models"].items():
            print(f"{name:<5} p50 {r['p50_ms']:6.2f} ms  p95 {r['p95_ms']:6.2f} ms  hand in {r['frames_with_hand']}/{r['frames_timed']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
