#!/usr/bin/env bash
# Builds the board binary and the release tarball:
#   packaging/package.sh [--target TRIPLE] [--out DIR] [--no-build] [--profile NAME]
# -> DIR/egograsp-VERSION-ARCH.tar.gz with bin/egograsp, models/, clips/demo, the systemd
#    unit, install.sh and README.md. --no-build packages an already built binary; --profile
#    takes it from another cargo profile than release (CI's ci-cross, built without LTO).
set -euo pipefail
cd "$(dirname "$0")/.."
target=aarch64-unknown-linux-gnu
out=dist
build=1
profile=release
while [ $# -gt 0 ]; do
    case "$1" in
        --target) target="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        --no-build) build=0; shift ;;
        --profile) profile="$2"; shift 2 ;;
        *) echo "package.sh: unknown option $1" >&2; exit 2 ;;
    esac
done
target_dir="${CARGO_TARGET_DIR:-target}"
if [ "$build" = 1 ]; then
    # The binary's version says -dirty when tracked files differ from the commit (build.rs
    # does not watch the index, so the flag comes from here).
    dirty=0
    git diff --quiet HEAD -- 2>/dev/null || dirty=1
    EGOGRASP_BUILD_DIRTY=$dirty cargo build --profile "$profile" --target "$target" -p egograsp
fi
bin="$target_dir/$target/$profile/egograsp"
[ -x "$bin" ] || { echo "package.sh: $bin is not built (drop --no-build)" >&2; exit 1; }
version=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -1)
arch=${target%%-*}
name="egograsp-$version-$arch"
stage=$(mktemp -d)
trap 'rm -rf "$stage"' EXIT
mkdir -p "$stage/$name/bin" "$stage/$name/models" "$stage/$name/clips"
cp "$bin" "$stage/$name/bin/egograsp"
cp models/*.onnx models/*.json "$stage/$name/models/"
rm -f "$stage/$name/models/"*-f32.onnx "$stage/$name/models/"*-f32.json   # the board runs int8
cp -r clips/demo "$stage/$name/clips/demo"
cp packaging/egograsp.service packaging/install.sh README.md "$stage/$name/"
chmod +x "$stage/$name/install.sh"
mkdir -p "$out"
tar -C "$stage" -czf "$out/$name.tar.gz" "$name"
(cd "$out" && sha256sum "$name.tar.gz" > "$name.tar.gz.sha256")
echo "$out/$name.tar.gz ($(stat -c %s "$out/$name.tar.gz") bytes)"
