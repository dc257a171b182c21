#!/usr/bin/env bash
# The whole test suite, as the README gives it and CI runs it. It installs what it needs itself.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"

# Tests read the shared reference vectors and measured data beside the checkout.
for f in ../shared/reference/butterworth/scipy_butter_cases.json \
         ../shared/data/yanmar-l100v-fired-1800rpm-18nm.txt; do
    [ -r "$f" ] || { echo "error: $f is missing: the tests need ../shared beside the checkout" >&2; exit 1; }
done

# The SocketCAN tests boot a Debian kernel under qemu (tests/vcan/guest.sh, which also installs
# these when run alone); the systemd tests use systemd's own tools.
echo "== system packages (at ${SECONDS} s)"
need=()
command -v qemu-system-x86_64 >/dev/null || need+=(qemu-system-x86)
dpkg -s busybox-static >/dev/null 2>&1 || need+=(busybox-static)
command -v cansend >/dev/null || need+=(can-utils)
{ command -v systemd-analyze >/dev/null && [ -x /lib/systemd/systemd-networkd ]; } || need+=(systemd)
command -v unshare >/dev/null || need+=(util-linux)
command -v ip >/dev/null || need+=(iproute2)
command -v faketime >/dev/null || need+=(faketime)
{ command -v objcopy && command -v readelf && command -v nm && command -v addr2line; } >/dev/null || need+=(binutils)
[ -x /usr/bin/chromium ] || need+=(chromium)
# The MQTT tests start private brokers of their own (tests/mqtt.rs); the TLS test makes its
# certificates with the openssl command.
{ command -v mosquitto && command -v mosquitto_passwd; } >/dev/null || need+=(mosquitto)
command -v openssl >/dev/null || need+=(openssl)
dpkg -s fonts-dejavu-core >/dev/null 2>&1 || need+=(fonts-dejavu-core)
if [ ${#need[@]} -gt 0 ]; then
    echo "installing ${need[*]}"
    apt-get update -q >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${need[@]}" >/dev/null
fi

# The independent MCAP reader test uses the PyPI `mcap` package and `mcap-protobuf-support`
# (the raw topics are protobuf), the export and dataset tests
# `duckdb` and (MDF4) `asammdf`, the DAQ front-end test `iceoryx2` (the version of the Rust
# crate in Cargo.lock).
echo "== python packages (at ${SECONDS} s)"; python3 -m pip install -q mcap mcap-protobuf-support duckdb asammdf iceoryx2==0.10.0 2>&1 | grep -v "Running pip as the 'root' user" || true
python3 -c "import mcap" || { echo "error: the Python mcap package could not be installed" >&2; exit 1; }
python3 -c "import mcap_protobuf.decoder" || { echo "error: the Python mcap-protobuf-support package could not be installed" >&2; exit 1; }
python3 -c "import duckdb" || { echo "error: the Python duckdb package could not be installed" >&2; exit 1; }
python3 -c "import asammdf" || { echo "error: the Python asammdf package could not be installed" >&2; exit 1; }
python3 -c "import iceoryx2" || { echo "error: the Python iceoryx2 package could not be installed" >&2; exit 1; }

phase() { echo "== $1 (at ${SECONDS} s)"; }
phase "format";  cargo fmt --all -- --check && cargo fmt --manifest-path tests/fuzz/Cargo.toml -- --check
# The workspace: the library, the binary, their tests and benches, and the Python bindings.
phase "lint";    cargo clippy --release --workspace --all-targets -- -D warnings
phase "dependencies (licenses, bans, sources)"; bash tests/deny.sh
phase "test builds"; cargo test --release --no-run
phase "python bindings build"; bash tests/bindings.sh install

# The qemu guests (one core each, emulated) and the headless browser mostly wait on processes
# of their own, so they run beside the rest instead of after it. The load test compares a run
# under load with an idle one, so it runs alone after everything else. Every other test binary
# runs in the main line, found from tests/ so that a new one cannot be left out.
side=(browser vcan vcan_daemon)
alone=(load_valid)
main=(--lib --bins)
for f in tests/*.rs tests/suite/main.rs; do
    name=$(basename "$f" .rs)
    [ "$f" = tests/suite/main.rs ] && name=suite
    [[ " ${side[*]} ${alone[*]} " == *" $name "* ]] || main+=(--test "$name")
done
side_args=()
for name in "${side[@]}"; do side_args+=(--test "$name"); done
phase "tests beside: ${side[*]} and the Python bindings (their output follows the main line's)"
side_log=target/tests-beside.log
cargo test --release "${side_args[@]}" >"$side_log" 2>&1 &
side_pid=$!
# The Python bindings' tests mostly run the release binary, so they too run beside the main
# line.
bindings_log=target/tests-bindings.log
bash tests/bindings.sh test >"$bindings_log" 2>&1 &
bindings_pid=$!
phase "tests"
main_status=0
cargo test --release "${main[@]}" || main_status=$?
side_status=0
wait "$side_pid" || side_status=$?
wait "$bindings_pid" || side_status=$?
phase "tests beside, as they ran"
cat "$side_log"
phase "python bindings (tests/bindings.sh), as they ran"
cat "$bindings_log"
alone_status=0
phase "tests alone: ${alone[*]}"
for name in "${alone[@]}"; do
    cargo test --release --test "$name" -- --nocapture || alone_status=$?
done
[ "$main_status" = 0 ] && [ "$side_status" = 0 ] && [ "$alone_status" = 0 ] || {
    echo "error: tests failed (main line exit $main_status, beside exit $side_status, alone exit $alone_status)" >&2
    exit 1
}

phase "bench builds"; cargo bench --no-run
# The fuzz targets' inputs run in `cargo test` (tests/suite/fuzz_inputs.rs); the coverage-guided
# libFuzzer runs are `bash tests/fuzz/run.sh SECONDS` of their own (README "Fuzzing"). Here the
# targets are only built and linted, on the main build's artifacts.
phase "fuzz targets (lint)"; cargo clippy --release --manifest-path tests/fuzz/Cargo.toml --target-dir target -- -D warnings
phase "done"
