#!/usr/bin/env bash
# Guest scenario of tests/vcan.rs: the transport checks, run by the test binary itself.
set -euo pipefail
[ -n "${FRICTIOND_TEST_BIN:-}" ] || { echo "error: FRICTIOND_TEST_BIN is not set (tests/vcan.rs sets it)" >&2; exit 1; }
exec "$FRICTIOND_TEST_BIN" --guest
