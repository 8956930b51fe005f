#!/usr/bin/env bash
# egograsp beside MediaPipe Hands on one core, alternating, three rounds, then plain
# egograsp's peak RSS three times (docs/speed.md). Not a test. Needs a release build and
# `pip install mediapipe==0.10.21`; run with nothing else on the machine.
#   dev-tools/speed-side-by-side.sh [egograsp bench args, e.g. --precision f32]
set -euo pipefail
cd "$(dirname "$0")/.."
E=${E:-target/release/egograsp}
for r in 1 2 3; do
    echo "=== round $r: taskset -c 0 $E bench $*"
    taskset -c 0 "$E" bench "$@" 2>&1 | tail -12
    echo "=== round $r: taskset -c 0 python3 dev-tools/mediapipe-bench.py --loops 3"
    taskset -c 0 python3 dev-tools/mediapipe-bench.py --loops 3 2>&1 | tail -3
done
for i in 1 2 3; do
    echo "=== plain egograsp, peak RSS, run $i"
    /usr/bin/time -v "$E" 2>&1 >/dev/null | grep -E "Maximum resident|fps"
done
