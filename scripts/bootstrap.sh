#!/usr/bin/env bash
# The learned prior's fidelity figure: the bootstrap loop on the built-in objects, split 8:2 by
# object (every fifth built-in object, in name order, is held out):
#   1. a Heur-Multi run on the 38 training objects (every mode at every scale, equal budget);
#   2. `hugs prior train` on that run's validated grasps;
#   3. `hugs` (the learned prior), `hugs-modes` (its mode head's budget, the optimizer's own
#      convex-hull wrists) and `heur-multi` runs on the 10 held-out objects, same budget;
#   4. per scale bin: success rate per attempt and validated grasps per scene of each, and the
#      mode prediction on the held-out objects (`hugs prior eval`: KL, soft precision, soft
#      recall against the empirical mode distribution of their Heur-Multi validated grasps, with
#      scale rules fitted on the training run as the baseline).
# Idempotent: every step resumes or skips what is done. Output under $OUT (default
# out/bootstrap); BUDGET (default 8) attempts per scene; extra arguments go to every `hugs run`.
# HUGS_BIN (default ./target/release/hugs) names the hugs executable, with hugs-worker beside it:
# point it at a copy to keep rebuilding the workspace while the loop runs.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
cargo build --release --locked --workspace --bins
OUT=${OUT:-out/bootstrap}
BUDGET=${BUDGET:-8}
H=${HUGS_BIN:-./target/release/hugs}
PY=.deps/venv/bin/python
bash scripts/split_builtin.sh "$OUT" "$H"
common=(--max-poses 1 --budget "$BUDGET" --job-size 2 --workers 2 "$@")
"$H" run --objects "$OUT/objects-train" --prior heur-multi "${common[@]}" --out "$OUT/train-heur-multi"
if [ ! -f "$OUT/prior/prior.json" ]; then
    "$H" prior train --data "run:$OUT/train-heur-multi" --out "$OUT/prior"
fi
"$H" run --objects "$OUT/objects-test" --prior heur-multi "${common[@]}" --out "$OUT/test-heur-multi"
"$H" run --objects "$OUT/objects-test" --prior hugs --prior-model "$OUT/prior" "${common[@]}" --out "$OUT/test-hugs"
"$H" run --objects "$OUT/objects-test" --prior hugs-modes --prior-model "$OUT/prior" "${common[@]}" \
    --out "$OUT/test-hugs-modes"
"$H" prior eval --prior "$OUT/prior" --data "run:$OUT/train-heur-multi" --data "run:$OUT/test-heur-multi" \
    --split "$OUT/test-objects.txt"
"$PY" - "$OUT" <<'PY'
import sys, duckdb
out = sys.argv[1]
methods = ["heur-multi", "hugs", "hugs-modes"]
rows = {}
for method in methods:
    q = f"""
      select round(s.half_diagonal_m * 1000) as hd_mm, count(*) as attempts,
             count(*) filter (where g.success) as ok, count(distinct g.scene_id) as scenes
      from read_parquet('{out}/test-{method}/grasps/*.parquet') g
      join read_parquet('{out}/test-{method}/scenes.parquet') s using (scene_id)
      group by all order by 1"""
    for hd, n, ok, scenes in duckdb.sql(q).fetchall():
        rows.setdefault(hd, {})[method] = (n, ok, scenes)
print("| half-diagonal (mm) | " + " | ".join(f"{m}: success / attempt" for m in methods) + " | "
      + " | ".join(f"{m}: validated / scene" for m in methods) + " |")
print("|" + " --- |" * (1 + 2 * len(methods)))
tot = {m: [0, 0, 0] for m in methods}
def cells(t):
    n, ok, sc = t
    return f"{100 * ok / max(n, 1):.1f} % ({ok}/{n})", f"{ok / max(sc, 1):.2f}"
for hd in sorted(rows):
    c = []
    for m in methods:
        t = rows[hd].get(m, (0, 0, 0))
        for k, v in enumerate(t):
            tot[m][k] += v
        c.append(cells(t))
    print(f"| {hd:.0f} | " + " | ".join(x[0] for x in c) + " | " + " | ".join(x[1] for x in c) + " |")
c = [cells(tot[m]) for m in methods]
print("| all | " + " | ".join(x[0] for x in c) + " | " + " | ".join(x[1] for x in c) + " |")
PY
