#!/bin/sh
# Installs frictiond for the rig: the release binary without its debug sections, and the debug
# info apart, compressed, under /usr/lib/debug/.build-id/ where gdb, perf, systemd-coredump
# and debuginfod clients look it up by the binary's build id.
#
# Usage: systemd/install-binary.sh [BINARY]   (default: target/release/frictiond, built if
# missing). DESTDIR installs below another root (packaging, tests); PREFIX defaults to
# /usr/local. Needs objcopy and readelf (binutils).
set -eu

bin=${1:-target/release/frictiond}
root=${DESTDIR:-}
prefix=${PREFIX:-/usr/local}

if [ ! -x "$bin" ]; then
    cargo build --release --locked
fi
for tool in objcopy readelf; do
    command -v "$tool" >/dev/null || { echo "install-binary.sh: $tool is missing (apt install binutils)" >&2; exit 1; }
done

id=$(readelf -n "$bin" | sed -n 's/.*Build ID: *\([0-9a-f]*\).*/\1/p')
if [ -z "$id" ]; then
    echo "install-binary.sh: $bin has no GNU build id" >&2
    exit 1
fi
debug_dir="$root/usr/lib/debug/.build-id/$(printf %s "$id" | cut -c1-2)"
debug="$debug_dir/$(printf %s "$id" | cut -c3-).debug"
bin_dir="$root$prefix/bin"

install -d -m 0755 "$debug_dir" "$bin_dir"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
objcopy --only-keep-debug --compress-debug-sections=zlib "$bin" "$tmp/frictiond.debug"
# The symbol table stays, so panics and perf still name functions; only the debug sections go.
objcopy --strip-debug --add-gnu-debuglink="$tmp/frictiond.debug" "$bin" "$tmp/frictiond"
install -m 0644 "$tmp/frictiond.debug" "$debug"
install -m 0755 "$tmp/frictiond" "$bin_dir/frictiond"
echo "installed $bin_dir/frictiond ($(wc -c <"$bin_dir/frictiond") bytes)"
echo "debug info $debug ($(wc -c <"$debug") bytes)"
