#!/usr/bin/env bash
# The main job on the built-in objects, on this machine. Idempotent: installs what it needs.
# Today: builds the scene catalog of the 48 built-in objects (out/scenes.parquet, OBJ files in
# out/objects/) and prints its summary, then optimizes 8 grasp attempts per contact mode with the
# Shadow hand on three built-in objects (out/grasps/<object>-<mode>.parquet) and lift-tests every
# attempt in MuJoCo (out/validated/<object>-<mode>.parquet). It grows into the full local run
# (coordinator plus two workers) as the factory lands. Extra arguments go to `hugs scenes build`.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
cargo build --release --locked --bin hugs
./target/release/hugs scenes build --objects builtin --out out/scenes.parquet "$@"
for object in cylinder_r30_h100mm box_90x60x30mm mug_r35_h80mm; do
    for spec in single-two:0.03 single-three:0.05 single-full:0.08 both-full:0.20; do
        mode=${spec%%:*}
        scale=${spec##*:}
        ./target/release/hugs optimize --objects builtin --objects-dir out/objects --object "$object" \
            --scale "$scale" --hand shadow --mode "$mode" --attempts 8 --seed 0 \
            --out "out/grasps/$object-$mode.parquet"
        ./target/release/hugs filter --in "out/grasps/$object-$mode.parquet" \
            --out "out/validated/$object-$mode.parquet"
    done
done
