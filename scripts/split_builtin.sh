#!/usr/bin/env bash
# The built-in objects split 8:2 by object, for the experiments that hold objects out
# (bootstrap.sh, distill.sh): every fifth built-in object in name order goes to $1/objects-test,
# the rest to $1/objects-train; $1/test-objects.txt lists the held-out ids. Idempotent.
# Usage: split_builtin.sh OUT HUGS_BIN
set -euo pipefail
OUT=$1
H=$2
mkdir -p "$OUT"
if [ ! -d "$OUT/objects-test" ]; then
    "$H" scenes build --objects builtin --max-poses 1 --out "$OUT/all/scenes.parquet"
    rm -rf "$OUT/objects-train" "$OUT/objects-test.tmp"
    mkdir -p "$OUT/objects-train" "$OUT/objects-test.tmp"
    i=0
    for f in $(find "$OUT/all/objects" -maxdepth 1 -name '*.obj' | sort); do
        if (( i % 5 == 0 )); then cp "$f" "$OUT/objects-test.tmp/"; else cp "$f" "$OUT/objects-train/"; fi
        i=$((i + 1))
    done
    mv "$OUT/objects-test.tmp" "$OUT/objects-test"
fi
find "$OUT/objects-test" -maxdepth 1 -name '*.obj' -printf '%f\n' | sed 's/\.obj$//' | sort > "$OUT/test-objects.txt"
