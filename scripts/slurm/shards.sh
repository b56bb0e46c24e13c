#!/bin/bash
# The pack-sizing study as a Slurm job array of 16 shards (docs/SCALING.md "Slurm job array").
# Submit from the repository root, after `mkdir -p logs`, with `hevsweep` on the PATH:
#   sbatch scripts/slurm/shards.sh              # arguments after the script go to `hevsweep sweep`,
#   sbatch scripts/slurm/shards.sh --limit 500  # e.g. a trial on the first 500 variants
#SBATCH --job-name=pack_sizing
#SBATCH --array=0-15              # 16 shards, numbered from 0
#SBATCH --cpus-per-task=16
#SBATCH --time=02:00:00
#SBATCH --output=logs/shard_%a.log
set -euo pipefail
# The shard count is fixed here, not read from SLURM_ARRAY_TASK_COUNT: resubmitting one task with
# --array=K must not change the ranges. --resume continues a shard that an earlier attempt
# (preemption, requeue) left unfinished, and leaves a finished one as it is.
srun hevsweep sweep designs/pack_sizing_cs.toml --backend cpu --quiet --resume \
     --shard "${SLURM_ARRAY_TASK_ID}/16" \
     --out "runs/pack_sizing/shard_${SLURM_ARRAY_TASK_ID}" "$@"
