#!/usr/bin/env bash
# Every test: the Rust suite (`cargo test`), the tests that need a GPU adapter or a browser
# (`#[ignore]`d in the plain suite, so that its summary counts them as ignored, not passed) where
# this machine has one, then the Python package (python/) built by maturin and installed with its
# test dependencies, and its pytest suite, which holds each Python call to the CLI binary that
# `cargo test` built (target/debug/hevsweep).
#
# HEVSWEEP_REQUIRE_GPU=1 and HEVSWEEP_REQUIRE_BROWSER=1 (set by .ci/run) run those tests whatever
# is found, so that a missing adapter or browser fails them instead of leaving them out.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo test

if [ "${HEVSWEEP_REQUIRE_GPU:-}" = 1 ] || target/debug/hevsweep devices 2>/dev/null | grep -q '^opened '; then
    echo "== the tests that need a GPU adapter"
    cargo test --test gpu --test procedure --test cli -- --ignored
else
    echo "== the tests that need a GPU adapter: NOT RUN (no adapter found; install mesa-vulkan-drivers for lavapipe)"
fi
if [ "${HEVSWEEP_REQUIRE_BROWSER:-}" = 1 ] || command -v chromium >/dev/null || command -v chromium-browser >/dev/null; then
    echo "== the browser test"
    cargo test --test report -- --ignored
else
    echo "== the browser test: NOT RUN (no chromium on the PATH)"
fi

python3 -m pip install --quiet --disable-pip-version-check "./python[test]"
HEVSWEEP_BIN="$PWD/target/debug/hevsweep" python3 -m pytest -q python/tests
