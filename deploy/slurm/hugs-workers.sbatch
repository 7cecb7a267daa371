#!/usr/bin/env bash
# One HUGS worker per node of a Slurm job array, with the credentials of `hugs secrets init`.
# Submit with, e.g.:
#   sbatch --array=0-31 --export=SECRETS=/shared/runs/r1-secrets,RUN_ID=r1,HUGS=/shared/hugs deploy/slurm/hugs-workers.sbatch
#SBATCH --job-name=hugs-worker
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --exclusive
#SBATCH --time=24:00:00
set -euo pipefail
: "${SECRETS:?set SECRETS to the folder hugs secrets init wrote}"
: "${RUN_ID:=hugs}"
: "${HUGS:?set HUGS to the checkout that holds target/release/hugs-worker}"
exec "$HUGS/target/release/hugs-worker" \
    --zenoh-config "$SECRETS/worker.json5" \
    --run-id "$RUN_ID" \
    --worker-id "slurm-${SLURM_ARRAY_JOB_ID:-$SLURM_JOB_ID}-${SLURM_ARRAY_TASK_ID:-0}" \
    --optimizers "${SLURM_CPUS_ON_NODE:-$(nproc)}"
