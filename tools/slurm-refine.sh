#!/usr/bin/env bash
# Refine a whole KITTI tracking dataset as a Slurm job array: task I of N refines the
# deterministic shard I/N of the sequences into its own folder; a dependent job merges.
#
#   N=8 sbatch --array=0-7 tools/slurm-refine.sh /data/kitti/tracking /data/det /scratch/ttl-run
#   sbatch --dependency=afterok:<array job id> --wrap \
#     "ttl merge /scratch/ttl-run/shard-*-of-8 --out /scratch/ttl-run/merged"
#
# A failed or pre-empted task is simply resubmitted (`sbatch --array=3 …`): finished
# sequences are skipped (`ttl refine` is resumable), interrupted ones are redone.
#SBATCH --job-name=ttl-refine
#SBATCH --cpus-per-task=8
#SBATCH --mem=8G
#SBATCH --time=02:00:00
#SBATCH --output=ttl-refine-%A_%a.log
set -euo pipefail
ROOT=${1:?dataset root}
DETECTIONS=${2:?detections folder (SSSS.txt per sequence)}
OUT=${3:?output folder}
N=${N:-${SLURM_ARRAY_TASK_COUNT:?set N or run as an array job}}
I=${SLURM_ARRAY_TASK_ID:?run as an array job (sbatch --array=0-$((N - 1)))}
export RAYON_NUM_THREADS=${SLURM_CPUS_PER_TASK:-8}
# shellcheck disable=SC2086 # TTL_REFINE_ARGS holds further options, e.g. "--mode none".
ttl refine "$ROOT" --seq all --detections "$DETECTIONS" ${TTL_REFINE_ARGS:-} \
    --shard "$I/$N" --out "$OUT/shard-$I-of-$N"
