#!/usr/bin/env bash
# import_share.sh DIR [SECONDS]
#
# Imports every mesh file of DIR on its own, as `hugs scenes build --objects` would (repair on),
# with a time limit per mesh (default 300 s), and prints a Markdown table: per file the outcome
# (imported, skipped or over the time limit), the seconds it took, where its convex pieces came
# from, how many, their volume over the mesh's and their Hausdorff distance to it (% of the
# bounding-box diagonal), or why it was skipped; then the share that imported. Decompositions are
# cached (~/.cache/hugs/pieces), so a second run only re-reads them.
#
#   bash scripts/fetch_everyday.sh /tmp/everyday && bash scripts/import_share.sh /tmp/everyday
#
# HUGS names the hugs binary (default target/release/hugs, else target/debug/hugs).
set -euo pipefail

die() { echo "import_share: error: $*" >&2; exit 1; }
[ $# -ge 1 ] && [ $# -le 2 ] || die "usage: $0 DIR [SECONDS]"
DIR="$1"
LIMIT="${2:-300}"
[ -d "$DIR" ] || die "$DIR is not a directory"
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
HUGS="${HUGS:-}"
if [ -z "$HUGS" ]; then
  for b in "$ROOT/target/release/hugs" "$ROOT/target/debug/hugs"; do
    [ -x "$b" ] && { HUGS="$b"; break; }
  done
fi
[ -n "$HUGS" ] && [ -x "$HUGS" ] || die "no hugs binary; build it (cargo build --release -p hugs-cli) or set HUGS"
PY="${PYTHON:-$ROOT/.deps/venv/bin/python}"
[ -x "$PY" ] || die "$PY not found; run scripts/setup.sh"

WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
echo "| file | outcome | s | pieces from | pieces | volume ratio | Hausdorff (% of diagonal) | why skipped |"
echo "| --- | --- | --- | --- | --- | --- | --- | --- |"
total=0
imported=0
for f in "$DIR"/*; do
  case "${f,,}" in
    *.obj | *.stl | *.ply) ;;
    *) continue ;;
  esac
  name="$(basename "$f")"
  total=$((total + 1))
  one="$WORK/$total"
  mkdir -p "$one/in"
  ln -s "$(cd "$(dirname "$f")" && pwd)/$name" "$one/in/$name"
  # An OBJ's material file does not change its shape; nothing else is linked.
  start=$(date +%s)
  set +e
  timeout "$LIMIT" "$HUGS" scenes build --objects "$one/in" --out "$one/scenes.parquet" --max-poses 1 \
    >"$one/stdout" 2>"$one/stderr"
  rc=$?
  set -e
  secs=$(($(date +%s) - start))
  if [ "$rc" -eq 124 ]; then
    echo "| $name | over the time limit | $secs | | | | | |"
  elif [ -f "$one/scenes.parquet" ] && [ "$rc" -eq 0 ]; then
    row="$("$PY" - "$one/scenes.parquet" <<'EOF'
import sys, pyarrow.parquet as pq
t = pq.read_table(sys.argv[1]).slice(0, 1).to_pylist()
if not t:
    print("skipped")
else:
    r = t[0]
    ratio = "" if r["pieces_volume_ratio"] is None else f"{r['pieces_volume_ratio']:.3f}"
    haus = "" if r["pieces_hausdorff_m"] is None else f"{100 * r['pieces_hausdorff_m'] / (2 * r['half_diagonal_m']):.2f}"
    print(f"{r['pieces_source']} | {r['pieces']} | {ratio} | {haus}")
EOF
)"
    if [ "$row" = skipped ]; then
      why="$(grep -m1 -F "$name" "$one/stderr" "$one/stdout" | sed "s/^[^:]*: *//; s#$one/in/##g; s/|/\\\\|/g" || true)"
      echo "| $name | skipped | $secs | | | | | ${why} |"
    else
      imported=$((imported + 1))
      echo "| $name | imported | $secs | $row | |"
    fi
  else
    why="$(grep -m1 -F "$name" "$one/stderr" "$one/stdout" | sed "s/^[^:]*: *//; s#$one/in/##g; s/|/\\\\|/g" || true)"
    [ -n "$why" ] || why="$(tail -n 1 "$one/stderr" | sed 's/|/\\|/g')"
    echo "| $name | skipped | $secs | | | | | ${why} |"
  fi
done
echo
echo "imported $imported of $total meshes ($((100 * imported / (total > 0 ? total : 1))) %), at most $LIMIT s each"
