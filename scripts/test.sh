#!/usr/bin/env bash
# The whole test suite, as CI runs it (.ci/run calls exactly this). Idempotent: installs what it needs.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
cargo fmt --all -- --check
# Clippy is the compiler of the workspace's own crates (as `cargo clippy` runs it), so one build
# lints every target with -D warnings and yields the binaries and tests: the dependencies are
# compiled once, not once to check and once to build.
RUSTC_WORKSPACE_WRAPPER="$(command -v clippy-driver)"
export RUSTC_WORKSPACE_WRAPPER
export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"
# End-to-end tests run the real binaries: they are built here too.
cargo build --workspace --all-targets --locked
cargo test --workspace --locked
