#!/usr/bin/env bash
# Every test: the Rust suite (`cargo test`), then the Python package (python/) built by maturin
# and installed with its test dependencies, and its pytest suite, which holds each Python call
# to the CLI binary that `cargo test` built (target/debug/hevsweep).
set -euo pipefail
cd "$(dirname "$0")/.."

cargo test

python3 -m pip install --quiet --disable-pip-version-check "./python[test]"
HEVSWEEP_BIN="$PWD/target/debug/hevsweep" python3 -m pytest -q python/tests
