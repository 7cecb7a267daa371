#!/usr/bin/env bash
# HUGS workers as a Slurm job array, one worker per node (`--exclusive`; it starts one optimizer
# per CPU of its allocation). Each task finds the coordinator of hugs-coordinator.sbatch through
# $RUN_DIR/coordinator.endpoint (waiting for it, bounded), or takes COORDINATOR. A task ends with
# status 0 when the run is finished.
#
# Submit with, e.g.:
#   sbatch --array=0-31 --export=ALL,RUN_DIR=/shared/runs/r1,RUN_ID=r1,SECRETS=/shared/runs/r1-secrets,HUGS_BIN=/shared/hugs/target/release \
#       deploy/slurm/hugs-workers.sbatch
# (or set the variables in the environment and run plain `sbatch`, whose default is --export=ALL).
#
# Variables:
#   RUN_DIR     the run directory as these nodes mount it: coordinator.endpoint is read there and
#               it is the worker's --out (required unless COORDINATOR is given)
#   COORDINATOR the coordinator's endpoint, e.g. tls/node17:7447 [default: read from
#               $RUN_DIR/coordinator.endpoint]
#   WAIT_S      how long to wait for $RUN_DIR/coordinator.endpoint to appear  [default: 600]
#   RUN_ID      run id, as the coordinator's                          [default: hugs]
#   SECRETS     folder written by `hugs secrets init`: the worker joins with its worker.json5
#               (mutual TLS). Without it the worker speaks plain TCP, which only a coordinator
#               without SECRETS accepts.
#   OPTIMIZERS  optimizer processes per worker           [default: the CPUs Slurm gave the task]
#   GIVE_UP_S   a worker that hears nothing from the coordinator this long exits and is started
#               again on the endpoint then published (a requeued coordinator may have moved)
#                                                                      [default: 600]
#   RESTARTS    restarts of a failed worker inside this task           [default: 3]
#   HUGS_BIN    folder holding the `hugs-worker` binary                [default: the one on PATH]
#
# Requeue-safe (`--requeue`): the coordinator releases every job of a worker id when that id's
# Zenoh liveliness token disappears, so no two incarnations share an id. The id is
# slurm-<array job>-<task>-r<SLURM_RESTART_COUNT>-a<restart inside the task>, e.g.
# slurm-81234-7-r0-a0; a requeued or preempted task comes back as ...-r1-a0.
#SBATCH --job-name=hugs-worker
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --exclusive
#SBATCH --time=24:00:00
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=hugs-worker-%A_%a.out
set -euo pipefail
RUN_ID=${RUN_ID:-hugs}
WAIT_S=${WAIT_S:-600}
GIVE_UP_S=${GIVE_UP_S:-600}
RESTARTS=${RESTARTS:-3}
# The output file is no terminal: logs without colour codes.
export NO_COLOR=${NO_COLOR-1}
OPTIMIZERS=${OPTIMIZERS:-${SLURM_CPUS_ON_NODE:-$(nproc)}}
if [ -z "${HUGS_BIN:-}" ]; then
    worker=$(command -v hugs-worker) || { echo "error: no hugs-worker on PATH: set HUGS_BIN to the folder of the binaries" >&2; exit 2; }
    HUGS_BIN=$(dirname "$worker")
fi
if [ -z "${COORDINATOR:-}" ] && [ -z "${RUN_DIR:-}" ]; then
    echo "error: set RUN_DIR (where the coordinator job writes coordinator.endpoint) or COORDINATOR" >&2
    exit 2
fi
if [ -n "${SECRETS:-}" ] && [ ! -f "$SECRETS/worker.json5" ]; then
    echo "error: no $SECRETS/worker.json5 (hugs secrets init writes it)" >&2
    exit 2
fi
job=${SLURM_ARRAY_JOB_ID:-${SLURM_JOB_ID:-local}}
task=${SLURM_ARRAY_TASK_ID:-0}
restart=${SLURM_RESTART_COUNT:-0}

# The coordinator's endpoint: COORDINATOR, else the first line of $RUN_DIR/coordinator.endpoint
# once it exists (`finished` once the run is).
endpoint() {
    if [ -n "${COORDINATOR:-}" ]; then
        echo "$COORDINATOR"
        return
    fi
    local file=$RUN_DIR/coordinator.endpoint deadline=$((SECONDS + WAIT_S)) line=""
    [ -f "$file" ] || echo "waiting (at most ${WAIT_S} s) for the coordinator job to write $file" >&2
    while :; do
        if [ -f "$file" ]; then
            read -r line <"$file" || true
            if [ -n "$line" ]; then
                echo "$line"
                return
            fi
        fi
        if [ "$SECONDS" -ge "$deadline" ]; then
            echo "error: no coordinator endpoint in $file after ${WAIT_S} s: is the coordinator job (hugs-coordinator.sbatch) running with RUN_DIR=$RUN_DIR?" >&2
            return 1
        fi
        sleep 2
    done
}

attempt=0
while :; do
    to=$(endpoint) || exit 1
    if [ "$to" = finished ]; then
        echo "the run in $RUN_DIR is finished" >&2
        exit 0
    fi
    case "$to" in
    tls/*) [ -n "${SECRETS:-}" ] || { echo "error: the coordinator is on TLS ($to): set SECRETS to the folder of hugs secrets init" >&2; exit 2; } ;;
    esac
    id=slurm-$job-$task-r$restart-a$attempt
    args=(--connect "$to" --run-id "$RUN_ID" --worker-id "$id" --optimizers "$OPTIMIZERS" --give-up-s "$GIVE_UP_S")
    if [ -n "${SECRETS:-}" ]; then
        args+=(--zenoh-config "$SECRETS/worker.json5")
    fi
    if [ -n "${RUN_DIR:-}" ]; then
        args+=(--out "$RUN_DIR")
    fi
    echo "worker $id of run $RUN_ID on $(hostname), coordinator $to" >&2
    rc=0
    "$HUGS_BIN/hugs-worker" "${args[@]}" || rc=$?
    if [ "$rc" -eq 0 ]; then
        exit 0
    fi
    attempt=$((attempt + 1))
    if [ "$attempt" -gt "$RESTARTS" ]; then
        echo "error: worker $id exited with status $rc, the $attempt. failure in this task; giving up" >&2
        exit "$rc"
    fi
    echo "worker $id exited with status $rc; starting it again ($attempt of $RESTARTS)" >&2
    sleep 5
done
