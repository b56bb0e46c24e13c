#!/bin/bash
# Joins the 16 shards of scripts/slurm/shards.sh, once every task has finished:
#   sbatch --dependency=afterok:<array job id> scripts/slurm/merge.sh
# `merge` checks the coverage itself (every index once, every shard finished).
#SBATCH --job-name=pack_sizing_merge
#SBATCH --time=00:20:00
#SBATCH --output=logs/merge.log
set -euo pipefail
hevsweep merge runs/pack_sizing/shard_* --out runs/pack_sizing/merged
