#!/usr/bin/env bash
# Runs a script as root inside a qemu guest whose Debian kernel has SocketCAN, with vcan0
# (classic, MTU 16) and vcanfd0 (CAN FD, MTU 72) up, in a chroot of this machine's root.
#
#   tests/vcan/guest.sh GUEST_SCRIPT [ARGS...]
#
# This machine's own kernel refuses AF_CAN, so real SocketCAN only exists in a guest. The
# script installs what it needs (qemu-system-x86, busybox-static, can-utils), downloads the
# Debian kernel that linux-image-amd64 depends on into a cache keyed by its version, builds a
# busybox initramfs that loads the CAN and 9p modules, boots it under TCG with the host root as
# a read-only 9p share and an output folder as a read-write one, and runs GUEST_SCRIPT inside
# `chroot` of the host root.
#
# In the guest, GUEST_SCRIPT runs with bash in the repository root and sees:
#   FRICTIOND_GUEST=1        it runs in the guest (tests refuse to run guest-only checks without it)
#   FRICTIOND_REPO           the repository root (read-only there)
#   CARGO_TARGET_DIR         the cargo target folder (read-only there; the binaries are in release/)
#   GUEST_OUT                a read-write folder, the same path on the host after the run
#   VCAN_IFACE=vcan0, VCANFD_IFACE=vcanfd0
#   HOME=/tmp, TMPDIR=/tmp   /tmp, /run and /dev/shm are tmpfs; /proc, /sys and /dev are mounted
# and every FRICTIOND_* variable, RUST_LOG and RUST_BACKTRACE of the caller.
#
# Environment of this script:
#   CARGO_TARGET_DIR         default: REPO/target; the kernel and initramfs cache is under it
#   VCAN_GUEST_OUT           the output folder (default: a fresh one under the cache); its
#                            guest.log is GUEST_SCRIPT's output, rc its exit code
#   VCAN_GUEST_TIMEOUT       seconds before a hung guest is killed (default 300)
#
# Exit code: GUEST_SCRIPT's exit code; 1 with a message on "error:" when the guest did not boot,
# vcan is missing, the guest hung, or the setup failed.
set -euo pipefail

die() { echo "error: $*" >&2; exit 1; }

[ $# -ge 1 ] || die "usage: tests/vcan/guest.sh GUEST_SCRIPT [ARGS...]"
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
GUEST_SCRIPT="$1"
shift
case "$GUEST_SCRIPT" in /*) ;; *) GUEST_SCRIPT="$PWD/$GUEST_SCRIPT" ;; esac
[ -r "$GUEST_SCRIPT" ] || die "guest script $GUEST_SCRIPT is not readable"

export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$REPO/target}"
case "$CARGO_TARGET_DIR" in /*) ;; *) CARGO_TARGET_DIR="$REPO/$CARGO_TARGET_DIR" ;; esac
CACHE="$CARGO_TARGET_DIR/vcan-guest"
TIMEOUT="${VCAN_GUEST_TIMEOUT:-300}"
mkdir -p "$CACHE"

# 1. Host tools: install what is missing (as root, like CI).
need=()
command -v qemu-system-x86_64 >/dev/null || need+=(qemu-system-x86)
dpkg -s busybox-static >/dev/null 2>&1 || need+=(busybox-static)
command -v cansend >/dev/null || need+=(can-utils)
apt_updated=0
apt_update() {
    if [ "$apt_updated" = 0 ]; then
        apt-get update -q >/dev/null || die "apt-get update failed"
        apt_updated=1
    fi
}
if [ ${#need[@]} -gt 0 ]; then
    [ "$(id -u)" = 0 ] || die "missing ${need[*]}: install them (apt-get install ${need[*]}) or run as root"
    echo "vcan-guest: installing ${need[*]}" >&2
    apt_update
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${need[@]}" >/dev/null \
        || die "apt-get install ${need[*]} failed"
fi
BUSYBOX=/bin/busybox
[ -x "$BUSYBOX" ] || die "$BUSYBOX is missing (package busybox-static)"

# 2. The kernel package that linux-image-amd64 depends on, unpacked once per version.
kernel_pkg() { apt-cache depends linux-image-amd64 2>/dev/null | awk '/Depends: linux-image-[0-9]/ {print $2; exit}'; }
KPKG="$(kernel_pkg || true)"
if [ -z "$KPKG" ]; then
    apt_update
    KPKG="$(kernel_pkg || true)"
fi
[ -n "$KPKG" ] || die "apt-cache finds no kernel package that linux-image-amd64 depends on"
KVERSION="$(apt-cache show --no-all-versions "$KPKG" 2>/dev/null | awk '/^Version:/ {print $2; exit}')"
[ -n "$KVERSION" ] || die "apt-cache shows no version of $KPKG"
KDIR="$CACHE/kernel-$KPKG-$KVERSION"
if [ ! -f "$KDIR/.complete" ]; then
    echo "vcan-guest: downloading $KPKG $KVERSION" >&2
    rm -rf "$KDIR" "$KDIR.tmp"
    mkdir -p "$KDIR.tmp"
    (cd "$KDIR.tmp" && apt-get download -q "$KPKG=$KVERSION" >/dev/null 2>apt-download.log) \
        || { cat "$KDIR.tmp/apt-download.log" >&2; die "apt-get download $KPKG=$KVERSION failed"; }
    dpkg -x "$KDIR.tmp"/*.deb "$KDIR.tmp/root" || die "dpkg -x of $KPKG failed"
    # Only CAN, virtio, 9p and what they may depend on are needed: drop the other drivers
    # and sound (some 300 MB of the 400 MB tree).
    for m in "$KDIR.tmp"/root/lib/modules/*/kernel; do
        find "$m/drivers" -mindepth 1 -maxdepth 1 ! -name virtio ! -name net -exec rm -rf {} +
        find "$m/drivers/net" -mindepth 1 -maxdepth 1 ! -name can -exec rm -rf {} + 2>/dev/null || true
        rm -rf "$m/sound"
    done
    mv "$KDIR.tmp/root" "$KDIR"
    rm -rf "$KDIR.tmp"
    touch "$KDIR/.complete"
fi
VMLINUZ="$(ls "$KDIR"/boot/vmlinuz-* 2>/dev/null | head -1)"
[ -n "$VMLINUZ" ] || die "no vmlinuz in $KDIR/boot"
KREL="${VMLINUZ##*/vmlinuz-}"
MODDIR="$KDIR/lib/modules/$KREL"
[ -d "$MODDIR/kernel" ] || die "no modules in $MODDIR"

# 3. The initramfs: busybox, the modules in dependency order, and /init.
WANTED="can can-raw can-dev vcan virtio_pci 9pnet_virtio 9p"
# Keyed by the kernel and by this script and /init, so a change to either rebuilds it.
INITRD="$CACHE/initrd-$KREL-$(cat "${BASH_SOURCE[0]}" "$REPO/tests/vcan/init" | sha256sum | cut -c1-12).cpio.gz"
if [ ! -f "$INITRD" ]; then
    echo "vcan-guest: building the initramfs for $KREL" >&2
    IR="$(mktemp -d "$CACHE/initramfs.XXXXXX")"
    mkdir -p "$IR"/{bin,dev,proc,sys,mnt/host,out,modules}
    cp "$BUSYBOX" "$IR/bin/busybox"
    ln -s busybox "$IR/bin/sh"
    # Resolves each wanted module and its dependencies into a load order. The package ships no
    # modules.dep (depmod writes it at install), so the dependencies come from each module's own
    # `depends=` field in its .modinfo section.
    declare -A path_of=() seen=()
    while IFS= read -r f; do
        base="${f##*/}"
        base="${base%%.ko*}"
        path_of[${base//-/_}]="$f"
    done < <(find "$MODDIR/kernel" -name '*.ko*')
    order=()
    modinfo_depends() {
        case "$1" in
            *.ko) cat "$1" ;;
            *.ko.xz) xz -dc "$1" ;;
            *.ko.zst) zstd -qdc "$1" ;;
            *.ko.gz) gzip -dc "$1" ;;
        esac | tr '\0' '\n' | sed -n 's/^depends=//p' | head -1 | tr ',' ' '
    }
    add_module() {
        local name="${1//-/_}" f dep
        [ -n "${seen[$name]:-}" ] && return 0
        seen[$name]=1
        f="${path_of[$name]:-}"
        if [ -z "$f" ]; then
            if grep -Eq "/${1//[-_]/[-_]}\.ko$" "$MODDIR/modules.builtin" 2>/dev/null; then
                return 0
            fi
            die "kernel module $1 is neither in $MODDIR nor built in"
        fi
        for dep in $(modinfo_depends "$f"); do add_module "$dep"; done
        order+=("${f#"$MODDIR"/}")
    }
    for m in $WANTED; do add_module "$m"; done
    : >"$IR/modules/order"
    for rel in "${order[@]}"; do
        base="${rel##*/}"
        out="$IR/modules/${base%%.ko*}.ko"
        case "$rel" in
            *.ko) cp "$MODDIR/$rel" "$out" ;;
            *.ko.xz) xz -dc "$MODDIR/$rel" >"$out" ;;
            *.ko.zst) zstd -qdc "$MODDIR/$rel" >"$out" ;;
            *.ko.gz) gzip -dc "$MODDIR/$rel" >"$out" ;;
            *) die "unknown module format $rel" ;;
        esac
        echo "${base%%.ko*}.ko" >>"$IR/modules/order"
    done
    cp "$REPO/tests/vcan/init" "$IR/init"
    chmod +x "$IR/init"
    (cd "$IR" && find . | "$BUSYBOX" cpio -o -H newc 2>/dev/null | gzip -1 >"$INITRD.tmp") \
        || die "building the initramfs failed"
    mv "$INITRD.tmp" "$INITRD"
    rm -rf "$IR"
fi

# 4. The run: an output folder with the command the guest runs.
if [ -n "${VCAN_GUEST_OUT:-}" ]; then
    OUT="$VCAN_GUEST_OUT"
    mkdir -p "$OUT"
    OUT="$(cd "$OUT" && pwd)"
    rm -f "$OUT"/{host-path,qemu-started,booted,vcan-ok,setup-error,rc,guest.log,console.log,run.sh}
else
    mkdir -p "$CACHE/runs"
    # Keeps the ten latest runs' folders.
    ls -dt "$CACHE"/runs/run.* 2>/dev/null | tail -n +10 | xargs -r rm -rf
    OUT="$(mktemp -d "$CACHE/runs/run.XXXXXX")"
fi
{
    echo "#!/bin/bash"
    echo "# Written by tests/vcan/guest.sh; runs inside the guest's chroot."
    echo "export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
    echo "export HOME=/tmp TMPDIR=/tmp LANG=C.UTF-8"
    echo "export FRICTIOND_GUEST=1 VCAN_IFACE=vcan0 VCANFD_IFACE=vcanfd0"
    printf 'export FRICTIOND_REPO=%q CARGO_TARGET_DIR=%q GUEST_OUT=%q\n' "$REPO" "$CARGO_TARGET_DIR" "$OUT"
    while IFS='=' read -r name _; do
        case "$name" in
            FRICTIOND_GUEST | FRICTIOND_REPO) ;;
            FRICTIOND_* | RUST_LOG | RUST_BACKTRACE) printf 'export %s=%q\n' "$name" "${!name}" ;;
        esac
    done < <(env)
    printf 'cd %q\n' "$REPO"
    printf 'exec bash %q' "$GUEST_SCRIPT"
    for a in "$@"; do printf ' %q' "$a"; done
    echo
} >"$OUT/run.sh"
chmod +x "$OUT/run.sh"
printf '%s' "$OUT" >"$OUT/host-path"
# The guest covers /tmp and /run with tmpfs; folders of this run below them (a checkout or
# target folder in /tmp, as a CI clone may be) are bound back from the host's view.
for p in "$REPO" "$CARGO_TARGET_DIR" "$(dirname "$GUEST_SCRIPT")" "$@"; do
    case "$p" in /tmp/* | /run/*) if [ -d "$p" ]; then printf '%s\n' "$p"; fi ;; esac
done >"$OUT/keep-paths"

echo "vcan-guest: booting $KREL under qemu (TCG), output in $OUT" >&2
start=$(date +%s)
touch "$OUT/qemu-started"
set +e
timeout -k 10 "$TIMEOUT" qemu-system-x86_64 \
    -accel tcg -cpu max -smp 2 -m 1024 -nographic -no-reboot -monitor none \
    -kernel "$VMLINUZ" -initrd "$INITRD" \
    -append "console=ttyS0 panic=-1 quiet loglevel=3" \
    -nic none -virtfs local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap \
    -virtfs "local,path=$OUT,mount_tag=out,security_model=none" \
    </dev/null 2>&1 | tee "$OUT/console.log" \
    | sed -u -e 's/\x1b\[[0-9;?]*[A-Za-z]//g' -e 's/\x1bc//g'
qemu_rc=${PIPESTATUS[0]}
set -e
elapsed=$(( $(date +%s) - start ))
echo "vcan-guest: qemu exited with $qemu_rc after ${elapsed}s" >&2

if [ "$qemu_rc" = 124 ] || [ "$qemu_rc" = 137 ]; then
    [ -f "$OUT/booted" ] || die "the guest did not boot within ${TIMEOUT}s (VCAN_GUEST_TIMEOUT); console log: $OUT/console.log"
    die "the guest hung and was killed after ${TIMEOUT}s (VCAN_GUEST_TIMEOUT); console log: $OUT/console.log"
fi
[ -f "$OUT/booted" ] || die "the guest did not boot (qemu exit $qemu_rc); console log: $OUT/console.log"
[ -f "$OUT/vcan-ok" ] || die "the guest booted but vcan0/vcanfd0 could not be set up: $(cat "$OUT/setup-error" 2>/dev/null || echo unknown); console log: $OUT/console.log"
[ -f "$OUT/rc" ] || die "the guest script did not finish (qemu exit $qemu_rc); log: $OUT/guest.log"
rc="$(cat "$OUT/rc")"
if [ "$rc" != 0 ]; then
    echo "error: the guest script $GUEST_SCRIPT failed with exit code $rc; log: $OUT/guest.log" >&2
    exit "$rc"
fi
echo "vcan-guest: $GUEST_SCRIPT passed in the guest (${elapsed}s including boot)" >&2
