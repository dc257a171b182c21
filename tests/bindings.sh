#!/usr/bin/env bash
# The Python bindings (bindings/): install the package with pip from the repository (maturin
# builds it into target/) and run its pytest suite against the release binary, including the
# campaign re-processing on a local Dask cluster. Installs the PyPI packages it needs. The
# crate is linted with the workspace by tests/all.sh.
#
#   bash tests/bindings.sh [install | test] [PYTEST ARGS]
#
# `install` only builds and installs, `test` only tests (tests/all.sh builds with the other
# builds, so that nothing compiles beside the timing-sensitive tests); neither: both.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
quiet() { grep -v "Running pip as the 'root' user" || true; }
what=${1:-both}
case $what in install | test) shift ;; *) what=both ;; esac

if [ "$what" != test ]; then
    python3 -m pip install -q pyarrow polars pandas numpy pytest mypy duckdb mcap asammdf matplotlib "dask[distributed]" 2>&1 | quiet
    for m in pyarrow polars pytest mypy duckdb mcap matplotlib dask.distributed; do
        python3 -c "import $m" || { echo "error: the Python package $m could not be installed" >&2; exit 1; }
    done
    # The wheel is built from the repository as a user would install it.
    python3 -m pip install -q --force-reinstall --no-deps ./bindings 2>&1 | quiet
    python3 -c "import frictiond; print('frictiond', frictiond.__version__, 'installed in', frictiond.__file__)"
fi
if [ "$what" != install ]; then
    [ -x target/release/frictiond ] || cargo build --release
    # From bindings/tests, so that the installed package is imported, not a source folder.
    cd bindings/tests && exec python3 -m pytest -q -p no:cacheprovider -s "$@" .
fi
