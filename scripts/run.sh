#!/usr/bin/env bash
# The main job on the built-in objects, on this machine. Idempotent: installs what it needs.
# Today: builds the scene catalog of the 48 built-in objects (out/scenes.parquet, OBJ files in
# out/objects/) and prints its summary. Extra arguments go to `hugs scenes build`.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
cargo build --release --locked --bin hugs
exec ./target/release/hugs scenes build --objects builtin --out out/scenes.parquet "$@"
