#!/bin/bash
# Submits a campaign as N shards (a Slurm job array) and the merge that waits for them:
#   deploy/slurm/submit.sh CAMPAIGN OUT [N]      (N defaults to 8)
# The merged folder is OUT/merged; each shard's is OUT/shard-<k>-of-<N>.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
campaign=${1:?usage: submit.sh CAMPAIGN OUT [N]}
out=${2:?usage: submit.sh CAMPAIGN OUT [N]}
n=${3:-8}
jid=$(sbatch --parsable --array="0-$((n - 1))" "$here/campaign.sbatch" "$campaign" "$out")
mid=$(sbatch --parsable --job-name=platoon-merge --dependency="afterok:$jid" \
    "$here/campaign.sbatch" "$campaign" "$out" merge)
echo "shards: job $jid (array of $n), merge: job $mid -> $out/merged"
