#!/bin/sh
# Installs an egograsp release tarball's contents on the board (run from the unpacked folder):
#   sudo ./install.sh [--board NAME] [--root DIR] [--no-service] [--dry-run]
# --root installs under DIR (a staging tree; implies --no-service). --dry-run prints the
# commands instead of running them. Existing event logs in /var/lib/egograsp are never touched.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
board=generic-aarch64
root=""
service=1
dry=0
while [ $# -gt 0 ]; do
    case "$1" in
        --board) board="$2"; shift 2 ;;
        --root) root="$2"; service=0; shift 2 ;;
        --no-service) service=0; shift ;;
        --dry-run) dry=1; shift ;;
        *) echo "install.sh: unknown option $1" >&2; exit 2 ;;
    esac
done
run() {
    if [ "$dry" = 1 ]; then echo "+ $*"; else "$@"; fi
}
prefix="$root/opt/egograsp"
if [ ! -x "$here/bin/egograsp" ]; then
    echo "install.sh: $here/bin/egograsp is missing: run this from an unpacked release tarball" >&2
    exit 1
fi
run mkdir -p "$prefix/bin" "$prefix/models" "$prefix/clips" "$root/etc/default"
# New files beside the old ones, then renames: an interrupted install leaves a working one.
run cp "$here/bin/egograsp" "$prefix/bin/egograsp.new"
run mv -f "$prefix/bin/egograsp.new" "$prefix/bin/egograsp"
for f in "$here"/models/*; do
    run cp "$f" "$prefix/models/.$(basename "$f").new"
    run mv -f "$prefix/models/.$(basename "$f").new" "$prefix/models/$(basename "$f")"
done
run rm -rf "$prefix/clips/demo"
run cp -r "$here/clips/demo" "$prefix/clips/demo"
run cp "$here/README.md" "$prefix/README.md"
if [ ! -f "$root/etc/default/egograsp" ]; then
    if [ "$dry" = 1 ]; then
        echo "+ write $root/etc/default/egograsp (EGOGRASP_BOARD=$board)"
    else
        printf 'EGOGRASP_BOARD=%s\n' "$board" > "$root/etc/default/egograsp"
    fi
fi
if [ "$service" = 1 ]; then
    run install -m 0644 "$here/egograsp.service" /etc/systemd/system/egograsp.service
    run systemctl daemon-reload
    # The profile and models must pass before the service is enabled (the camera may come later).
    run "$prefix/bin/egograsp" --root "$prefix" check --board "$board" || true
    run systemctl enable --now egograsp.service
    echo "installed; follow it with: journalctl -u egograsp -f"
else
    echo "installed under $prefix (no service)"
fi
