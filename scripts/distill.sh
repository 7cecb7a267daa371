#!/usr/bin/env bash
# The paper's comparison of §4.3 on the built-in objects: distilled generators trained on a HUGS-prior
# run and on a Heur-Multi run of the same 38 training objects and budget, evaluated on the same 10
# held-out objects (the split of bootstrap.sh, whose runs and prior it shares):
#   1. a Heur-Multi run on the training objects, `hugs prior train` on it (as bootstrap.sh);
#   2. a `hugs` run (that prior) on the training objects, same budget;
#   3. a Heur-Multi run on the held-out objects: their scenes and availability labels;
#   4. `hugs distill train` on each training run, `hugs distill eval` of each on the held-out run.
# Idempotent: every step resumes or skips what is done. Output under $OUT (default out/bootstrap);
# BUDGET (default 8) attempts per scene; PRIOR_ARGS and DISTILL_ARGS go to `hugs prior train` and
# `hugs distill train`; extra arguments go to every `hugs run`. HUGS_BIN as in bootstrap.sh.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
H=${HUGS_BIN:-./target/release/hugs}
if [ -z "${HUGS_BIN:-}" ]; then cargo build --release --locked --workspace --bins; fi
OUT=${OUT:-out/bootstrap}
BUDGET=${BUDGET:-8}
bash scripts/split_builtin.sh "$OUT" "$H"
common=(--max-poses 1 --budget "$BUDGET" --job-size 2 --workers 2 "$@")
"$H" run --objects "$OUT/objects-train" --prior heur-multi "${common[@]}" --out "$OUT/train-heur-multi"
if [ ! -f "$OUT/prior/prior.json" ]; then
    # shellcheck disable=SC2086
    "$H" prior train --data "run:$OUT/train-heur-multi" --out "$OUT/prior" ${PRIOR_ARGS:-}
fi
"$H" run --objects "$OUT/objects-train" --prior hugs --prior-model "$OUT/prior" "${common[@]}" \
    --out "$OUT/train-hugs"
"$H" run --objects "$OUT/objects-test" --prior heur-multi "${common[@]}" --out "$OUT/test-heur-multi"
for data in heur-multi hugs; do
    if [ ! -f "$OUT/distill-$data/distill.json" ]; then
        # shellcheck disable=SC2086
        "$H" distill train --data "run:$OUT/train-$data" --split "$OUT/test-objects.txt" \
            --out "$OUT/distill-$data" ${DISTILL_ARGS:-}
    fi
    "$H" distill eval --model "$OUT/distill-$data" --data "run:$OUT/test-heur-multi" \
        --split "$OUT/test-objects.txt" --out "$OUT/eval-$data"
done
for data in heur-multi hugs; do
    echo "## generator trained on the $data run"
    cat "$OUT/eval-$data/eval.md"
done
