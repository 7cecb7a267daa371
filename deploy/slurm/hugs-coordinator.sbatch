#!/usr/bin/env bash
# The coordinator of a HUGS run as one Slurm job. It serves the run's jobs to the workers of
# hugs-workers.sbatch and writes where it listens (e.g. `tls/node17:7447`) into
# $RUN_DIR/coordinator.endpoint, where they find it; once the run is finished it writes `finished`
# there instead and exits 0.
#
# Submit with, e.g.:
#   sbatch --export=ALL,RUN_DIR=/shared/runs/r1,RUN_ID=r1,SECRETS=/shared/runs/r1-secrets,HUGS_BIN=/shared/hugs/target/release \
#       deploy/slurm/hugs-coordinator.sbatch
# (or set the variables in the environment and run plain `sbatch`, whose default is --export=ALL;
# that is the way for a value with a comma, which --export cannot carry).
#
# Variables:
#   RUN_DIR     run directory on a file system every node sees (required): ledger, shards, statistics
#   SCENES      scene catalog (`hugs scenes build`)                  [default: $RUN_DIR/scenes.parquet]
#   RUN_ID      run id; the workers' RUN_ID must be the same          [default: hugs]
#   JOB_SIZE    scenes per job                                        [default: 8]
#   BUDGET      attempts per scene                                    [default: 40]
#   SEED        run seed                                              [default: 0]
#   MAX_SCENES  at most this many scenes of the catalog               [default: all]
#   HUGS_ARGS   further `hugs coordinator` flags, split on spaces, e.g. "--hand leap --lease-s 120"
#   PORT        Zenoh port to listen on (on every interface)          [default: 7447]
#   SECRETS     folder written by `hugs secrets init`: the coordinator listens on mutual TLS with
#               its coordinator.json5. Without it the control plane is plain TCP and anyone who
#               reaches PORT can claim and commit jobs (the coordinator warns).
#   COORDINATOR_HOST  name or address the workers reach this node by [default: `hostname`]; with
#               SECRETS it must be one of the `--host` names given to `hugs secrets init` (pin the
#               job with `sbatch --nodelist=…` or name every candidate node there)
#   HUGS_BIN    folder holding the `hugs` binary                      [default: the one on PATH]
#   RESTARTS    restarts of a coordinator that fails inside this job  [default: 3]
#
# Requeue-safe: the ledger makes a restart, a requeue (`scontrol requeue`, preemption) or a
# resubmission a resume. A requeued job writes its new endpoint; the workers pick it up when they
# next start (see hugs-workers.sbatch, GIVE_UP_S).
#SBATCH --job-name=hugs-coordinator
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=2
#SBATCH --time=24:00:00
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=hugs-coordinator-%j.out
set -euo pipefail
: "${RUN_DIR:?set RUN_DIR to the run directory (a file system every node sees)}"
SCENES=${SCENES:-$RUN_DIR/scenes.parquet}
RUN_ID=${RUN_ID:-hugs}
PORT=${PORT:-7447}
RESTARTS=${RESTARTS:-3}
# The output file is no terminal: logs without colour codes.
export NO_COLOR=${NO_COLOR-1}
if [ -z "${HUGS_BIN:-}" ]; then
    hugs=$(command -v hugs) || { echo "error: no hugs on PATH: set HUGS_BIN to the folder of the binaries" >&2; exit 2; }
    HUGS_BIN=$(dirname "$hugs")
fi
host=${COORDINATOR_HOST:-$(hostname)}

args=(coordinator --scenes "$SCENES" --out "$RUN_DIR" --run-id "$RUN_ID"
    --job-size "${JOB_SIZE:-8}" --budget "${BUDGET:-40}" --seed "${SEED:-0}")
if [ -n "${MAX_SCENES:-}" ]; then
    args+=(--max-scenes "$MAX_SCENES")
fi
if [ -n "${SECRETS:-}" ]; then
    [ -f "$SECRETS/coordinator.json5" ] || { echo "error: no $SECRETS/coordinator.json5 (hugs secrets init writes it)" >&2; exit 2; }
    endpoint=tls/$host:$PORT
    args+=(--zenoh-config "$SECRETS/coordinator.json5" --listen "tls/0.0.0.0:$PORT")
else
    echo "note: no SECRETS: the control plane is plain TCP" >&2
    endpoint=tcp/$host:$PORT
    args+=(--listen "tcp/0.0.0.0:$PORT")
fi
read -r -a extra <<<"${HUGS_ARGS:-}"
args+=("${extra[@]}")

# Written under a temporary name and renamed, so a worker reads a whole line or nothing.
publish() {
    local tmp
    tmp=$(mktemp "$RUN_DIR/.coordinator.endpoint.XXXXXX")
    printf '%s\n' "$1" >"$tmp"
    chmod 0644 "$tmp"
    mv -f "$tmp" "$RUN_DIR/coordinator.endpoint"
}

mkdir -p "$RUN_DIR"
# The workers retry until the coordinator listens, so the endpoint goes out first.
publish "$endpoint"
echo "coordinator of run $RUN_ID, Slurm job ${SLURM_JOB_ID:-?} (restart ${SLURM_RESTART_COUNT:-0}) on $host: $endpoint, in $RUN_DIR/coordinator.endpoint" >&2
attempt=0
while :; do
    rc=0
    "$HUGS_BIN/hugs" "${args[@]}" || rc=$?
    if [ "$rc" -eq 0 ]; then
        publish finished
        exit 0
    fi
    attempt=$((attempt + 1))
    if [ "$attempt" -gt "$RESTARTS" ]; then
        echo "error: the coordinator failed $attempt times (last exit status $rc); giving up" >&2
        exit "$rc"
    fi
    echo "the coordinator exited with status $rc; restarting it ($attempt of $RESTARTS): it resumes from the ledger" >&2
    sleep 5
done
