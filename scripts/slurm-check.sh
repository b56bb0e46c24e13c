#!/usr/bin/env bash
# The documented Slurm job array, run for real: starts a single-node Slurm on this machine
# (Debian 12's slurmctld, slurmd, slurm-client and munge, as root, no systemd), submits
# scripts/slurm/shards.sh and scripts/slurm/merge.sh as docs/SCALING.md says, waits for them, and
# compares the merged results.csv, pareto.csv and plots byte for byte with an unsharded `sweep` of
# the same variants. Exit 0 when they are identical, 1 on any difference or failed job, 2 when
# the machine cannot run the check (not root, Slurm or munge missing, ports taken).
#
#   scripts/slurm-check.sh [--limit N] [--bin PATH] [--keep] [--recovery]
#
# --limit: the variants of designs/pack_sizing_cs.toml (default 240: 135 run after its
# constraints, about 8 per shard); --bin: the hevsweep binary (default: target/debug/hevsweep,
# built by `cargo build`); --keep: leave the temporary folder (configuration, logs, outputs);
# --recovery: then also the requeue, scancel and resubmission advice of docs/SCALING.md (about 4
# more minutes: Slurm delays a requeued task by about 2).
# The daemons listen on HEVSWEEP_SLURM_PORT and the next port (default 6817, 6818). Everything
# this script starts is stopped by its process id when it ends, however it ends.
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
limit=240
bin=
keep=0
recovery=0
while [ $# -gt 0 ]; do
    case "$1" in
        --limit) limit=$2; shift 2 ;;
        --bin) bin=$2; shift 2 ;;
        --keep) keep=1; shift ;;
        --recovery) recovery=1; shift ;;
        *) echo "slurm-check: unknown argument $1 (--limit N, --bin PATH, --keep, --recovery)" >&2; exit 2 ;;
    esac
done

say() { echo "slurm-check: $*" >&2; }
cannot() { say "$*"; exit 2; }

[ "$(id -u)" = 0 ] || cannot "needs root (it starts munged, slurmctld and slurmd)"
for c in munged munge unmunge slurmctld slurmd sbatch squeue scontrol sinfo; do
    command -v "$c" >/dev/null || cannot "$c not found: apt-get install slurmctld slurmd slurm-client munge"
done
[ -f /etc/munge/munge.key ] || cannot "/etc/munge/munge.key missing (the munge package creates it)"

if [ -z "$bin" ]; then
    (cd "$repo" && cargo build --quiet --bin hevsweep)
    bin=$repo/target/debug/hevsweep
fi
bin=$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")
[ -x "$bin" ] || cannot "$bin is not an executable"

port=${HEVSWEEP_SLURM_PORT:-6817}
for p in "$port" $((port + 1)); do
    if (exec 3<>"/dev/tcp/127.0.0.1/$p") 2>/dev/null; then
        cannot "port $p is in use (another Slurm?): set HEVSWEEP_SLURM_PORT"
    fi
done

tmp=$(mktemp -d /tmp/hevsweep-slurm.XXXXXX)
mkdir -p "$tmp/state/ctld" "$tmp/state/d" "$tmp/log"
started_munged=
jobs_submitted=

stop() {
    local rc=$?
    trap - EXIT INT TERM
    if [ -n "$jobs_submitted" ]; then
        scancel $jobs_submitted 2>/dev/null || true
    fi
    local pids="" pid
    for f in "$tmp/state/slurmd.pid" "$tmp/state/slurmctld.pid"; do
        if [ -s "$f" ]; then
            pids="$pids $(cat "$f")"
        fi
    done
    pids="$pids $started_munged"
    for pid in $pids; do
        kill "$pid" 2>/dev/null || true
    done
    # The daemons save their state as they stop: wait for them (10 s at most) before removing it.
    for _ in $(seq 100); do
        local alive=0
        for pid in $pids; do
            kill -0 "$pid" 2>/dev/null && alive=1
        done
        [ "$alive" = 0 ] && break
        sleep 0.1
    done
    if [ "$rc" != 0 ]; then
        for l in "$tmp"/log/*.log "$tmp"/work/logs/*.log; do
            [ -f "$l" ] || continue
            say "--- tail of $l"
            tail -n 15 "$l" >&2
        done
    fi
    if [ "$keep" = 1 ] || [ "$rc" != 0 ]; then
        say "kept $tmp"
    else
        rm -rf "$tmp" || say "could not remove $tmp"
    fi
    exit "$rc"
}
trap stop EXIT
trap 'exit 130' INT TERM

# munge: the running daemon if there is one, else one started here.
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    mkdir -p /run/munge
    chown munge:munge /run/munge
    runuser -u munge -- /usr/sbin/munged
    for _ in $(seq 50); do
        [ -s /run/munge/munged.pid ] && break
        sleep 0.1
    done
    started_munged=$(cat /run/munge/munged.pid)
    munge -n | unmunge >/dev/null || cannot "munge does not work after starting munged"
fi

# One node, the whole machine; no cgroups (proctrack/linuxproc, task/none).
cpus=$(nproc)
mem_mb=$(awk '/MemTotal/ { printf "%d", $2 / 1024 * 0.8 }' /proc/meminfo)
export SLURM_CONF=$tmp/slurm.conf
cat > "$SLURM_CONF" <<EOF
ClusterName=hevsweepcheck
SlurmctldHost=localhost
SlurmctldPort=$port
SlurmdPort=$((port + 1))
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
JobRequeue=1
MinJobAge=600
StateSaveLocation=$tmp/state/ctld
SlurmdSpoolDir=$tmp/state/d
SlurmctldPidFile=$tmp/state/slurmctld.pid
SlurmdPidFile=$tmp/state/slurmd.pid
SlurmctldLogFile=$tmp/log/slurmctld.log
SlurmdLogFile=$tmp/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
NodeName=localhost NodeAddr=127.0.0.1 CPUs=$cpus Boards=1 SocketsPerBoard=1 CoresPerSocket=$cpus ThreadsPerCore=1 RealMemory=$mem_mb State=UNKNOWN
PartitionName=check Nodes=localhost Default=YES MaxTime=INFINITE State=UP
EOF

slurmctld
slurmd -N localhost
for _ in $(seq 60); do
    state=$(sinfo -h -o %t 2>/dev/null || true)
    [ "$state" = idle ] && break
    sleep 0.5
done
[ "$state" = idle ] || { say "the node is not idle after 30 s (sinfo: '$state')"; exit 1; }
say "single-node Slurm up ($cpus CPUs, $(slurmctld -V))"

# The job's folder, as a user's checkout would be: designs/ and cycles/, logs/ made before sbatch,
# hevsweep on the PATH the jobs inherit.
work=$tmp/work
mkdir -p "$work/logs"
ln -s "$repo/designs" "$work/designs"
ln -s "$repo/cycles" "$work/cycles"
export PATH=$(dirname "$bin"):$PATH

# Waits until none of the jobs (comma-separated ids) is queued any more; fails after the
# deadline, or when `never` is given and the last one's dependency can never be satisfied.
wait_gone() {
    local ids=$1 never=${2:-} last=${1##*,}
    while [ -n "$(squeue -h -j "$ids" -o %i 2>/dev/null)" ]; do
        if [ -n "$never" ] &&
            squeue -h -j "$last" -o %r 2>/dev/null | grep -q DependencyNeverSatisfied; then
            say "job $last's dependency can never be satisfied (a shard failed)"
            exit 1
        fi
        if [ "$(date +%s)" -gt "$deadline" ]; then
            say "the jobs did not finish in time"
            squeue >&2 || true
            exit 1
        fi
        sleep 1
    done
}

# The number of the jobs' tasks (job ids as arguments) that completed (scontrol keeps finished
# jobs for MinJobAge).
completed() {
    local id n=0
    for id in "$@"; do
        n=$((n + $(scontrol -o show job "$id" 2>/dev/null | grep -c 'JobState=COMPLETED' || true)))
    done
    echo "$n"
}

# Compares the merge with an unsharded sweep of the same arguments, byte for byte.
compare_with_unsharded() {
    local u=$work/unsharded differ=0 f
    rm -rf "$u"
    (cd "$work" && hevsweep sweep designs/pack_sizing_cs.toml --backend cpu --quiet "$@" \
        --out "$u" >/dev/null)
    for f in results.csv pareto.csv pareto.svg pareto.png report.html; do
        if cmp "$u/$f" "$work/runs/pack_sizing/merged/$f"; then
            say "$f: identical ($(wc -c <"$u/$f") bytes)"
        else
            differ=1
            if [ "${f##*.}" = csv ]; then
                diff "$u/$f" "$work/runs/pack_sizing/merged/$f" | head -n 10 >&2 || true
            fi
        fi
    done
    [ "$differ" = 0 ] || { say "the merge differs from the unsharded run"; exit 1; }
}

shards=$repo/scripts/slurm/shards.sh
t0=$(date +%s)
deadline=$((t0 + ${HEVSWEEP_SLURM_TIMEOUT_S:-600}))
array=$(sbatch --parsable --chdir="$work" --cpus-per-task=1 "$shards" --limit "$limit")
jobs_submitted=$array
merge=$(sbatch --parsable --chdir="$work" --dependency="afterok:$array" \
    "$repo/scripts/slurm/merge.sh")
jobs_submitted="$array $merge"
say "submitted array job $array (16 shards of --limit $limit) and merge job $merge"
wait_gone "$array,$merge" never
jobs_submitted=
say "jobs done in $(($(date +%s) - t0)) s"
n=$(completed "$array" "$merge")
[ "$n" = 17 ] || { say "$n of 17 jobs (16 shards and the merge) completed"; exit 1; }
compare_with_unsharded --limit "$limit"
say "merge of 16 Slurm shards identical to the unsharded run ($(($(date +%s) - t0)) s)"

[ "$recovery" = 1 ] || exit 0

# Recovery as docs/SCALING.md advises. Shard 0 is requeued once it has recorded a batch (SIGTERM,
# then Slurm restarts it after its requeue delay, about 2 minutes) and must resume; shard 1 is
# cancelled, which leaves the merge pending with DependencyNeverSatisfied; shard 1 resubmitted
# alone (--array=1: the ranges stay those of 16 shards) and the merge released with
# `scontrol update Dependency=` give the unsharded outputs; the whole array resubmitted then
# finds every shard finished and runs nothing.
args=(--limit 4800 --batch-size 2)
rm -rf "$work/runs" "$work/logs" "$work/unsharded"
mkdir -p "$work/logs"
t1=$(date +%s)
deadline=$((t1 + ${HEVSWEEP_SLURM_TIMEOUT_S:-600}))
array=$(sbatch --parsable --chdir="$work" --cpus-per-task=1 "$shards" "${args[@]}")
merge=$(sbatch --parsable --chdir="$work" --dependency="afterok:$array" \
    "$repo/scripts/slurm/merge.sh")
jobs_submitted="$array $merge"
say "recovery: array job $array (${args[*]}), merge job $merge"
p0=$work/runs/pack_sizing/shard_0/progress.json
until [ -f "$p0" ] && grep -Eq '"batches_done": *[1-9]' "$p0"; do
    [ "$(date +%s)" -lt "$deadline" ] || { say "shard 0 recorded no batch"; exit 1; }
    sleep 0.05
done
scontrol requeue "${array}_0"
scancel "${array}_1"
say "recovery: requeued shard 0 after its first batches, cancelled shard 1"
wait_gone "$array"
reason=$(squeue -h -j "$merge" -o %r)
[ "$reason" = DependencyNeverSatisfied ] ||
    { say "the merge job waits for '$reason', not DependencyNeverSatisfied"; exit 1; }
resumed=$(grep -o '"resumed_batches": *[0-9]*' "$work/runs/pack_sizing/shard_0/summary.json" |
    grep -o '[0-9]*$' || true)
[ "${resumed:-0}" -ge 1 ] || { say "the requeued shard 0 did not resume"; exit 1; }
say "recovery: shard 0 resumed $resumed batch(es) after its requeue; the merge is DependencyNeverSatisfied"
again=$(sbatch --parsable --chdir="$work" --cpus-per-task=1 --array=1 "$shards" "${args[@]}")
jobs_submitted="$again $merge"
wait_gone "$again"
scontrol update JobId="$merge" Dependency=
wait_gone "$merge"
n=$(completed "$again" "$merge")
[ "$n" = 2 ] || { say "the resubmitted shard 1 or the released merge did not complete"; exit 1; }
compare_with_unsharded "${args[@]}"
whole=$(sbatch --parsable --chdir="$work" --cpus-per-task=1 "$shards" "${args[@]}")
jobs_submitted=$whole
wait_gone "$whole"
jobs_submitted=
n=$(completed "$whole")
noop=$(grep -l 'already finished' "$work"/logs/shard_*.log | wc -l)
[ "$n" = 16 ] && [ "$noop" = 16 ] ||
    { say "the resubmitted array: $n of 16 completed, $noop of 16 found their shard finished"; exit 1; }
say "recovery: resubmitted array ran nothing; recovery checked in $(($(date +%s) - t1)) s"
