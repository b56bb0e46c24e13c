#!/usr/bin/env bash
# The documented Slurm job array, run for real: starts a single-node Slurm on this machine
# (Debian 12's slurmctld, slurmd, slurm-client and munge, as root, no systemd), submits
# scripts/slurm/shards.sh and scripts/slurm/merge.sh as docs/SCALING.md says, waits for them, and
# compares the merged results.csv, pareto.csv and plots byte for byte with an unsharded `sweep` of
# the same variants. Exit 0 when they are identical, 1 on any difference or failed job, 2 when
# the machine cannot run the check (not root, Slurm or munge missing, ports taken).
#
#   scripts/slurm-check.sh [--limit N] [--bin PATH] [--keep]
#
# --limit: the variants of designs/pack_sizing_cs.toml (default 240: 135 run after its
# constraints, about 8 per shard); --bin: the hevsweep binary (default: target/debug/hevsweep,
# built by `cargo build`); --keep: leave the temporary folder (configuration, logs, outputs).
# The daemons listen on HEVSWEEP_SLURM_PORT and the next port (default 6817, 6818). Everything
# this script starts is stopped by its process id when it ends, however it ends.
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
limit=240
bin=
keep=0
while [ $# -gt 0 ]; do
    case "$1" in
        --limit) limit=$2; shift 2 ;;
        --bin) bin=$2; shift 2 ;;
        --keep) keep=1; shift ;;
        *) echo "slurm-check: unknown argument $1 (--limit N, --bin PATH, --keep)" >&2; exit 2 ;;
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
    for f in "$tmp/state/slurmd.pid" "$tmp/state/slurmctld.pid"; do
        if [ -s "$f" ]; then
            kill "$(cat "$f")" 2>/dev/null || true
        fi
    done
    if [ -n "$started_munged" ]; then
        kill "$started_munged" 2>/dev/null || true
    fi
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
        rm -rf "$tmp"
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

t0=$(date +%s)
array=$(sbatch --parsable --chdir="$work" --cpus-per-task=1 \
    "$repo/scripts/slurm/shards.sh" --limit "$limit")
jobs_submitted=$array
merge=$(sbatch --parsable --chdir="$work" --dependency="afterok:$array" \
    "$repo/scripts/slurm/merge.sh")
jobs_submitted="$array $merge"
say "submitted array job $array (16 shards of --limit $limit) and merge job $merge"

deadline=$((t0 + ${HEVSWEEP_SLURM_TIMEOUT_S:-600}))
while [ -n "$(squeue -h -j "$array,$merge" -o %i 2>/dev/null)" ]; do
    if squeue -h -j "$merge" -o %r 2>/dev/null | grep -q DependencyNeverSatisfied; then
        say "the merge job's dependency can never be satisfied (a shard failed)"
        exit 1
    fi
    if [ "$(date +%s)" -gt "$deadline" ]; then
        say "the jobs did not finish in time"
        squeue >&2 || true
        exit 1
    fi
    sleep 1
done
jobs_submitted=
say "jobs done in $(($(date +%s) - t0)) s"

# Every task and the merge completed (scontrol keeps finished jobs for MinJobAge).
states=$( { scontrol -o show job "$array"; scontrol -o show job "$merge"; } |
    grep -o 'JobState=[A-Z_]*' || true)
ndone=$(grep -c 'JobState=COMPLETED' <<<"$states" || true)
if [ "$ndone" != 17 ]; then
    say "$((ndone)) of 17 jobs (16 shards and the merge) completed: $(sort <<<"$states" | uniq -c | xargs)"
    exit 1
fi

# The same variants unsharded, then byte for byte.
(cd "$work" && hevsweep sweep designs/pack_sizing_cs.toml --backend cpu --quiet \
    --limit "$limit" --out unsharded >/dev/null)
differ=0
for f in results.csv pareto.csv pareto.svg pareto.png; do
    if cmp "$work/unsharded/$f" "$work/runs/pack_sizing/merged/$f"; then
        say "$f: identical ($(wc -c <"$work/unsharded/$f") bytes)"
    else
        differ=1
        if [ "${f##*.}" = csv ]; then
            diff "$work/unsharded/$f" "$work/runs/pack_sizing/merged/$f" | head -n 10 >&2 || true
        fi
    fi
done
[ "$differ" = 0 ] || { say "the merge differs from the unsharded run"; exit 1; }
say "merge of 16 Slurm shards identical to the unsharded run ($(($(date +%s) - t0)) s)"
