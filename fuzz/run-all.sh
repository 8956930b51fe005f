#!/usr/bin/env bash
# Runs every fuzz target for SECONDS (default 600) on one core, one after another:
#   fuzz/run-all.sh [SECONDS] [TARGET...]
# Needs a nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`). New corpus entries
# go to fuzz/corpus/<target>/ (not committed); a crash leaves its input in
# fuzz/artifacts/<target>/ and stops that target: copy it to fuzz/regressions/<target>/ with
# the fix, where tests/integration/fuzz_regressions.rs replays it on stable.
set -euo pipefail
cd "$(dirname "$0")"
secs=${1:-600}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(board card clip event_log jpeg_frame yuyv_frame)
cargo +nightly fuzz build -O
for t in "${targets[@]}"; do
    mkdir -p "corpus/$t"
    echo "=== $t: $secs s"
    # A crash ends that target (its input is in artifacts/), not the others.
    cargo +nightly fuzz run -O "$t" "corpus/$t" "seeds/$t" -- \
        -max_total_time="$secs" -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 > "fuzz-$t.log" 2>&1 ||
        { echo "$t: FAILED (see fuzz/fuzz-$t.log and fuzz/artifacts/$t/)"; failed=1; }
    grep -E "^Done|^stat::(number_of_executed_units|new_units_added|peak_rss_mb)" "fuzz-$t.log" || true
done
exit "${failed:-0}"
