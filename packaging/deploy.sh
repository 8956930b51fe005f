#!/usr/bin/env bash
# Copies a release tarball to a board and installs it there over ssh:
#   packaging/deploy.sh [--dry-run] [--board NAME] [--tarball FILE] USER@HOST
# Without --tarball it builds one (packaging/package.sh). --dry-run prints every command
# (build, copy, remote install) without running any of them.
set -euo pipefail
cd "$(dirname "$0")/.."
dry=0
board=generic-aarch64
tarball=""
host=""
while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run) dry=1; shift ;;
        --board) board="$2"; shift 2 ;;
        --tarball) tarball="$2"; shift 2 ;;
        -*) echo "deploy.sh: unknown option $1" >&2; exit 2 ;;
        *) host="$1"; shift ;;
    esac
done
[ -n "$host" ] || { echo "usage: packaging/deploy.sh [--dry-run] [--board NAME] [--tarball FILE] USER@HOST" >&2; exit 2; }
[ -f "board/$board/board.toml" ] || { echo "deploy.sh: no board profile board/$board/board.toml" >&2; exit 2; }
run() {
    # Arguments are printed one per quote pair, as they would be passed.
    if [ "$dry" = 1 ]; then printf '+'; printf " '%s'" "$@"; printf '\n'; else "$@"; fi
}
version=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -1)
name="egograsp-$version-aarch64"
if [ -z "$tarball" ]; then
    tarball="dist/$name.tar.gz"
    run packaging/package.sh --out dist
fi
run scp "$tarball" "$host:/tmp/$name.tar.gz"
run ssh "$host" "set -e; cd /tmp && tar -xzf $name.tar.gz && sudo ./$name/install.sh --board $board && rm -rf /tmp/$name /tmp/$name.tar.gz"
run ssh "$host" "systemctl is-active egograsp && /opt/egograsp/bin/egograsp --version"
