#!/usr/bin/env bash
# A smooth-mpc campaign as a Slurm job array: one shard per array task, then one merge.
#
#   sbatch --array=1-16 python/cluster/slurm-campaign.sh          # the shards
#   sbatch --dependency=afterok:<JOBID> --wrap \
#     'SMPC_MERGE=1 python/cluster/slurm-campaign.sh'             # the merge, when all succeeded
#
# Each task runs `smpc campaign --shard $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT` on its
# CPUs into $SMPC_DIR/shards/<i>; the merge writes $SMPC_DIR/campaign (the same files as one
# unsharded campaign: campaign.json and envelope.csv byte for byte). The shards directory
# must be on a file system every node sees. What runs is set by the variables below.
#SBATCH --job-name=smpc-campaign
#SBATCH --cpus-per-task=4
#SBATCH --output=smpc-campaign-%A-%a.out
set -euo pipefail
SMPC=${SMPC:-smpc}
SMPC_DIR=${SMPC_DIR:-$PWD/smpc-campaign}
# The campaign: `smpc campaign`'s flags without --shard, --jobs and --out.
read -r -a CAMPAIGN <<< "${SMPC_CAMPAIGN:---model cart_pole --task upright --controllers smooth --runs 10000 --disturbance uniform}"

if [[ -n "${SMPC_MERGE:-}" ]]; then
  exec "$SMPC" campaign-merge "$SMPC_DIR"/shards/* --out "$SMPC_DIR/campaign"
fi
: "${SLURM_ARRAY_TASK_ID:?run as a job array: sbatch --array=1-N}"
COUNT=${SLURM_ARRAY_TASK_COUNT:?run as a job array: sbatch --array=1-N}
mkdir -p "$SMPC_DIR/shards"
exec "$SMPC" campaign "${CAMPAIGN[@]}" \
  --shard "$SLURM_ARRAY_TASK_ID/$COUNT" --jobs "${SLURM_CPUS_PER_TASK:-1}" \
  --out "$SMPC_DIR/shards/$SLURM_ARRAY_TASK_ID"
