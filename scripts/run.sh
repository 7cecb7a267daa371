#!/usr/bin/env bash
# The main job on the built-in objects, on this machine: the whole factory in local mode — the
# coordinator and two workers (each with its prior, optimizer, MuJoCo filter and sink processes)
# over Zenoh on loopback — on a default subset of the built-in catalog (4 objects, their most
# stable pose, 12 half-diagonals = 48 scenes, 8 attempts per scene over the four contact modes).
# Output in out/run/: grasps/part-*.parquet, stats/*.parquet, run.toml, report.md. Idempotent:
# installs what it needs; a second run resumes an interrupted one or says the run is finished.
# Extra arguments go to `hugs run`: flags this script does not set (e.g. --prior, --hand leap, --seed);
# for the whole built-in catalog run `target/release/hugs run --objects builtin --max-poses 6
# --budget 40 --out out/full` after it.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
cargo build --release --locked --workspace --bins
./target/release/hugs run --objects builtin:4 --max-poses 1 --budget 8 --job-size 2 --workers 2 \
    --out out/run "$@"
