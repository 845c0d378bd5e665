#!/bin/bash
# A platoon campaign as a Slurm job array: array task i runs shard i+1 of N (N = the array's
# size) into OUT/shard-<k>-of-<N>; a job that depends on the array merges the shards into
# OUT/merged. Submit both with deploy/slurm/submit.sh, or by hand:
#
#   jid=$(sbatch --parsable --array=0-7 deploy/slurm/campaign.sbatch CAMPAIGN OUT)
#   sbatch --dependency=afterok:$jid deploy/slurm/campaign.sbatch CAMPAIGN OUT merge
#
# CAMPAIGN and OUT must be on a file system every node sees. A requeued or resubmitted task
# resumes its shard (--resume keeps the rows already written). PLATOON names the binary
# (default: platoon on PATH). docs/deploy.md has the details.
#
#SBATCH --job-name=platoon-campaign
#SBATCH --cpus-per-task=4
#SBATCH --time=04:00:00
#SBATCH --output=platoon-campaign-%A_%a.out
set -euo pipefail

usage="usage: campaign.sbatch CAMPAIGN OUT [merge] (as a job array for the shards)"
campaign=${1:?$usage}
out=${2:?$usage}
mode=${3:-shard}
platoon=${PLATOON:-platoon}

if [ "$mode" = merge ]; then
    shopt -s nullglob
    shards=("$out"/shard-*-of-*)
    if [ ${#shards[@]} -eq 0 ]; then
        echo "no shard folders in $out" >&2
        exit 2
    fi
    exec "$platoon" campaign merge "${shards[@]}" --out "$out/merged"
fi

n=${SLURM_ARRAY_TASK_COUNT:?not a job array task: submit with sbatch --array=0-<N-1>}
k=$((SLURM_ARRAY_TASK_ID - ${SLURM_ARRAY_TASK_MIN:-0} + 1))
mkdir -p "$out"
exec "$platoon" campaign "$campaign" --shard "$k/$n" --resume \
    --jobs "${SLURM_CPUS_PER_TASK:-1}" --out "$out/shard-$k-of-$n"
