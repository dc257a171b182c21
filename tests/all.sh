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

# The independent MCAP reader test uses the PyPI `mcap` package.
echo "== python packages"; python3 -m pip install -q mcap 2>&1 | grep -v "Running pip as the 'root' user" || true
python3 -c "import mcap" || { echo "error: the Python mcap package could not be installed" >&2; exit 1; }

echo "== format";  cargo fmt --all -- --check
echo "== lint";    cargo clippy --release --all-targets -- -D warnings
echo "== tests";   cargo test --release
echo "== bench builds"; cargo bench --no-run
