#!/usr/bin/env bash
# The event log on a real full disk and a real read-only remount (needs root: it mounts a
# small tmpfs). Plays the bundled clip in a loop with `egograsp soak`, its log on the tmpfs:
#   1. ENOSPC: a filler file leaves no room; after FULL_S seconds the filler is removed;
#   2. EROFS: after RO_AT_S seconds the tmpfs is remounted read-only, RO_S seconds later
#      read-write again.
# Then checks that the run exited 0, said so in the log, and that the log holds every event
# the run counted, each a whole line, with none twice.
#   dev-tools/log-faults.sh [path/to/egograsp]   (default: target/release/egograsp)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/release/egograsp}
mnt=$(mktemp -d)
trap 'umount "$mnt" 2>/dev/null || true; rmdir "$mnt"' EXIT
mount -t tmpfs -o size=256k tmpfs "$mnt"
check() { # $1: case name, $2: soak stdout, $3: stderr, $4: log
    local counted lines unique
    counted=$(sed -n 's/^[0-9]* frames, \([0-9]*\) events.*/\1/p' "$2")
    lines=$(wc -l < "$4")
    unique=$(sort -u "$4" | wc -l)
    python3 -c "import json,sys; [json.loads(l) for l in open(sys.argv[1])]" "$4"
    echo "$1: run counted $counted events; the log holds $lines lines, $unique distinct, all whole JSON"
    grep -E "cannot write|writing again" "$3" | sed 's/^/    /'
    [ "$counted" = "$lines" ] && [ "$lines" = "$unique" ] && [ "$lines" -gt 0 ]
}

echo "== ENOSPC"
head -c 10M /dev/zero > "$mnt/filler" 2>/dev/null || true   # fills the tmpfs to the last block
"$bin" --root . soak --duration-s 30 --window-s 10 --events "$mnt/events.jsonl" \
    > "$mnt.out" 2> "$mnt.err" &
pid=$!
sleep "${FULL_S:-10}"
rm -f "$mnt/filler"
wait $pid
check "ENOSPC for ${FULL_S:-10} s" "$mnt.out" "$mnt.err" "$mnt/events.jsonl"

echo "== EROFS"
# A read-only remount as a board sees it: ext4 (errors=remount-ro) hits an error while the
# log is open (trigger_fs_error), goes read-only under the running program; an operator
# unmounts, checks and mounts it again, and the program's next retry reopens the log.
umount "$mnt"
img=$(mktemp)
truncate -s 16M "$img"
mkfs.ext4 -q "$img"
mount -o loop,errors=remount-ro "$img" "$mnt"
dev=$(basename "$(findmnt -n -o SOURCE "$mnt")")
trap 'umount -l "$mnt" 2>/dev/null || true; rmdir "$mnt"; rm -f "$img"' EXIT
"$bin" --root . soak --duration-s 40 --window-s 10 --events "$mnt/events.jsonl" \
    > "$mnt.out" 2> "$mnt.err" &
pid=$!
sleep "${RO_AT_S:-8}"
echo 1 > "/sys/fs/ext4/$dev/trigger_fs_error"
echo "    $(date +%T) $(findmnt -n -o OPTIONS "$mnt")"
sleep "${RO_S:-10}"
umount -l "$mnt"
e2fsck -fy "$img" >/dev/null 2>&1 || true
mount -o loop,errors=remount-ro "$img" "$mnt"
echo "    $(date +%T) mounted again: $(findmnt -n -o OPTIONS "$mnt")"
wait $pid
check "read-only for ${RO_S:-10} s" "$mnt.out" "$mnt.err" "$mnt/events.jsonl"
rm -f "$mnt.out" "$mnt.err"
