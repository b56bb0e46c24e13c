#!/usr/bin/env bash
# The adversarial suite of issue 21, against the built binary: what an adversarial or a new user
# does to a study folder, its inputs and its counts, each case with the answer it must get (exit
# status, the words of the message, the files left). Kept to tiny studies on a 60 s cut of the
# WLTC so that the whole suite runs in well under two minutes; CI runs it after `cargo test`.
#
#   scripts/adversarial.sh [--bin PATH]     (default: target/debug/hevsweep, built if missing)
set -uo pipefail
cd "$(dirname "$0")/.."
root=$PWD

bin=""
while [ $# -gt 0 ]; do
    case "$1" in
        --bin) bin="$2"; shift 2 ;;
        *) echo "adversarial: unknown argument $1 (--bin PATH)" >&2; exit 2 ;;
    esac
done
if [ -z "$bin" ]; then
    bin="$root/target/debug/hevsweep"
    [ -x "$bin" ] || cargo build -q --bin hevsweep || exit 2
fi
case "$bin" in /*) ;; *) bin="$root/$bin" ;; esac

tmp=$(mktemp -d /tmp/hevsweep-adversarial.XXXXXX)
trap 'rm -rf "$tmp"' EXIT
cd "$tmp"
export HEVSWEEP_PROGRESS_S=3600
t0=$(date +%s)
pass=0
fail=0

# The cut cycle, a 4-variant study and a plain design on the shipped base design.
python3 - "$root" <<'EOF' || { echo "adversarial: python3 is needed to write the test inputs" >&2; exit 2; }
import csv, sys
root = sys.argv[1]
rows = list(csv.reader(open(f"{root}/cycles/wltc_class3b.csv")))
head = [i for i, r in enumerate(rows) if r and not r[0].startswith("#")][0]
cols = rows[head]
t, v = cols.index("time_s"), [i for i, c in enumerate(cols) if c.startswith("speed")][0]
unit = cols[v]
with open("cut.csv", "w") as f:
    f.write(f"time_s,{unit}\n")
    for r in rows[head + 1 : head + 62]:
        f.write(f"{r[t]},{r[v]}\n")
EOF
base="$root/designs/renegade_4xe.toml"
cat > study.toml <<EOF
base = "$base"
name = "adv"
cycle = "cut.csv"
[sweep]
[sweep.axes]
"battery.n_parallel" = [8, 12]
"ecms.s" = [2.5, 3.0]
EOF
cat > plain.toml <<EOF
base = "$base"
name = "plain"
cycle = "cut.csv"
EOF

# expect NAME STATUS WORDS -- COMMAND...: runs COMMAND (60 s at most) and checks its exit status
# ("0", "99", or "fail": 1 with no panic) and that its stderr holds each of the |-separated WORDS.
expect() {
    local name=$1 want=$2 words=$3
    shift 4
    local err rc
    err=$(timeout 60 "$@" 2>&1 >/dev/null)
    rc=$?
    local bad=""
    case "$want" in
        fail) [ "$rc" = 1 ] || bad="exit $rc, wanted 1" ;;
        *) [ "$rc" = "$want" ] || bad="exit $rc, wanted $want" ;;
    esac
    if grep -q "panicked" <<<"$err"; then bad="panic"; fi
    if [ -n "$words" ]; then
        local IFS='|'
        for w in $words; do
            grep -qF -- "$w" <<<"$err" || bad="${bad:+$bad; }stderr lacks '$w'"
        done
    fi
    if [ -z "$bad" ]; then
        pass=$((pass + 1))
    else
        fail=$((fail + 1))
        echo "FAIL $name: $bad" >&2
        echo "$err" | sed 's/^/    /' | head -20 >&2
    fi
}

# check NAME CONDITION...: a condition on the files left.
check() {
    local name=$1
    shift
    if "$@"; then pass=$((pass + 1)); else fail=$((fail + 1)); echo "FAIL $name: $*" >&2; fi
}

h=$bin
# `sweep ARGS`: the sweep on the CPU path, quiet (a script, so that `timeout` can run it).
printf '#!/bin/sh\nexec "%s" sweep "$@" --backend cpu --quiet\n' "$h" > sweep
chmod +x sweep
PATH="$tmp:$PATH"

# --- 1. mixed data ---------------------------------------------------------------------------
expect "kill before the final write" 99 "" -- env HEVSWEEP_FAULT_AT=1 "$h" sweep study.toml --backend cpu --quiet --out e --batch-size 2
expect "ECMS resumed as DP" fail "different study|controller" -- sweep study.toml --out e --resume --batch-size 2 --controller dp --soc-points 31
expect "ECMS resumed as both" fail "different study" -- sweep study.toml --out e --resume --batch-size 2 --controller both
expect "its own resume" 0 "" -- sweep study.toml --out e --resume --batch-size 2
expect "finished ECMS resumed as DP" fail "finished run" -- sweep study.toml --out e --resume --batch-size 2 --controller dp --soc-points 31
expect "DP killed" 99 "" -- env HEVSWEEP_FAULT_AT=1 "$h" sweep study.toml --backend cpu --quiet --out d --controller dp --soc-points 31
expect "DP resumed with 51 points" fail "different study" -- sweep study.toml --out d --resume --controller dp --soc-points 51
expect "DP resumed with another grid" fail "different study" -- sweep study.toml --out d --resume --controller dp --soc-points 31 --soc-grid 0.2,0.9
expect "DP resumed with another target" fail "different study" -- sweep study.toml --out d --resume --controller dp --soc-points 31 --soc-target 0.5
expect "shard 0 ECMS" 0 "" -- sweep study.toml --out s0 --shard 0/2
expect "shard 1 DP" 0 "" -- sweep study.toml --out s1 --shard 1/2 --controller dp --soc-points 31
expect "merge ECMS with DP" fail "different study" -- "$h" merge s0 s1 --out m1
check "no merge output" test ! -e m1/results.csv
expect "shard 0 DP 51" 0 "" -- sweep study.toml --out s0d --shard 0/2 --controller dp --soc-points 51
expect "merge DP 51 with DP 31" fail "different study" -- "$h" merge s0d s1 --out m2
expect "wltp killed" 99 "" -- env HEVSWEEP_FAULT_AT=1 "$h" sweep study.toml --backend cpu --quiet --out w --procedure wltp --limit 1
expect "wltp resumed with d_n 2200" fail "different study" -- sweep study.toml --out w --resume --procedure wltp --limit 1 --dn-km 2200
check "summary records the controller" grep -q '"kind": "dp"' s1/summary.json
check "summary records the version" grep -q '"version"' s1/summary.json

# --- 2. data loss ----------------------------------------------------------------------------
expect "finished study" 0 "" -- sweep study.toml --out f
cp f/results.csv f.keep
expect "run over a finished study" fail "holds a study|--force" -- "$h" run plain.toml --backend cpu --out f
expect "trace over its results" fail "finished study" -- "$h" trace plain.toml --backend cpu --out f/results.csv
expect "trace over the design" fail "design file" -- "$h" trace plain.toml --backend cpu --force --out study.toml
expect "trace over the cycle" fail "input" -- "$h" trace plain.toml --backend cpu --force --out cut.csv
check "results kept" cmp -s f/results.csv f.keep
check "design kept" grep -q 'name = "adv"' study.toml
mkfifo fifo.csv
expect "trace into a FIFO" fail "FIFO|never replaced" -- "$h" trace plain.toml --backend cpu --force --out fifo.csv
check "FIFO kept" test -p fifo.csv
expect "trace into an interrupted sweep's partial" fail "interrupted" -- "$h" trace plain.toml --backend cpu --force --out d/results.partial.csv
expect "gen-maps into a study" fail "holds a study" -- "$h" gen-maps --out f --cell-data "$root/designs/maps/measured"
expect "sweep --force over an interrupted sweep" fail "interrupted sweep|--discard-unfinished" -- sweep study.toml --out d --force
expect "merge --force over an interrupted sweep" fail "interrupted sweep" -- "$h" merge f --out d --force
check "interrupted sweep kept" test -e d/progress.json
cp -r f f2
expect "run --force replaces the study" 0 "" -- "$h" run plain.toml --backend cpu --out f2 --force
check "no summary left beside plain rows" test ! -e f2/summary.json -a -e f2/results.csv
expect "trace into a busy folder" fail "in use" -- sh -c "exec 9>e/.hevsweep.lock; flock -n 9 && '$h' trace plain.toml --backend cpu --out e/t.csv"
ln -s "$tmp/nowhere" dangling
expect "dangling --out" fail "symbolic link|does not exist" -- sweep study.toml --out dangling
# A kill at every point of the final write: resume finishes it to the same bytes.
n=1
while :; do
    env HEVSWEEP_FAULT_AT=$n "$h" sweep study.toml --backend cpu --quiet --out "k$n" >/dev/null 2>&1
    rc=$?
    [ "$rc" = 0 ] && break
    check "point $n: the hook's exit status" test "$rc" = 99
    expect "resume after a kill at point $n" 0 "" -- sweep study.toml --out "k$n" --resume
    check "point $n: same results" cmp -s "k$n/results.csv" f/results.csv
    check "point $n: same front" cmp -s "k$n/pareto.csv" f/pareto.csv
    check "point $n: no run files" test ! -e "k$n/progress.json" -a ! -e "k$n/results.partial.csv"
    expect "merge after point $n" 0 "" -- "$h" merge "k$n" --out "km$n"
    n=$((n + 1))
    [ $n -gt 30 ] && { fail=$((fail + 1)); echo "FAIL: no end to the fault points" >&2; break; }
done
check "ten fault points" test "$n" = 11

# --- 3. impossible results -------------------------------------------------------------------
cat > tiny.toml <<EOF
base = "$base"
name = "tiny"
cycle = "cut.csv"
[battery]
n_series = 1
n_parallel = 1
EOF
expect "1s1p pack" 0 "" -- "$h" run tiny.toml --backend cpu --out tiny
check "1s1p: SoC in [0,1], unmet > 0" python3 - <<'EOF'
import csv
r = next(csv.DictReader(open("tiny/results.csv")))
assert 0.0 <= float(r["soc_final"]) <= 1.0, r["soc_final"]
assert float(r["soc_lowest"]) >= 0.0
assert int(r["unmet_steps"]) > 0
EOF
expect "unreachable DP target" 0 "terminal condition" -- "$h" run plain.toml --backend cpu --controller dp --soc-points 201 --soc-target 0.9 --out dpt
expect "coarse DP grid" 0 "not converged" -- "$h" run plain.toml --backend cpu --controller dp --soc-points 3 --out dpc
printf '%s\n[ecms]\ns_price = 20.0\n' "$(cat plain.toml)" > price.toml
expect "s_price 20" fail "ecms.s_price" -- "$h" run price.toml --backend cpu --out o
printf '%s\n[vehicle]\nwheel_radius_m = 1e-300\n' "$(cat plain.toml)" > wheel.toml
expect "wheel 1e-300" fail "vehicle.wheel_radius_m" -- "$h" run wheel.toml --backend cpu --out o
printf '%s\n[battery]\nn_parallel = 1e9\n' "$(cat plain.toml)" > np.toml
expect "n_parallel 1e9" fail "at most 1000000" -- "$h" run np.toml --backend cpu --out o

# --- 4. aborts and hangs ---------------------------------------------------------------------
expect "bench 1e8 variants" fail "would need about" -- "$h" bench plain.toml --variants 100000000
expect "bench 1e11 repeats" fail "would need about" -- "$h" bench plain.toml --cycle-repeat 100000000000
expect "validate 1e8 random" fail "would need about" -- "$h" validate plain.toml --random 100000000 --repeat 1000
expect "validate 1e11 repeats" fail "would need about" -- "$h" validate plain.toml --repeat 100000000000
expect "cell 1e-9 C" fail "cap" -- "$h" cell plain.toml --c-rate 1e-9
mkfifo pipe
expect "FIFO design" fail "FIFO|regular file" -- "$h" run pipe --backend cpu --out o
expect "FIFO cycle" fail "FIFO|regular file" -- "$h" run plain.toml --cycle pipe --backend cpu --out o

# --- 5. new-user traps -----------------------------------------------------------------------
cat > limit.toml <<EOF
base = "$base"
name = "limit"
cycle = "cut.csv"
[sweep]
[sweep.axes]
"battery.n_series" = [144, 96]
"ecms.s" = [2.0, 2.5, 3.0, 3.5, 4.0, 4.5]
[sweep.constraints]
pack_voltage_max_v = 450.0
EOF
expect "--limit after the constraints" 0 "" -- sweep limit.toml --limit 4 --out l
check "--limit 4 runs 4" grep -q '"run": 4' l/summary.json
sed 's/\[144, 96\]/[144, 152]/' limit.toml > none.toml
expect "nothing passes" fail "nothing to run" -- sweep none.toml --limit 4 --out n
check "no finished folder" test ! -e n/summary.json
cat > child.toml <<EOF
base = "study.toml"
[sweep]
[sweep.axes]
"battery.n_series" = [96, 104]
EOF
expect "own sweep replaces the base's" 0 "sweeps 1 axis(es): battery.n_series (2 values); 2 variant(s)" -- sweep child.toml --out c
expect "cycles outside the repository" 0 "built into hevsweep" -- "$h" cycles

# --- 6. climate and thermal inputs -----------------------------------------------------------
printf 'month,ambient_c\n' > elevenmonths.csv
for m in 1 2 3 4 5 6 7 8 9 10 11; do echo "$m,5" >> elevenmonths.csv; done
printf 'month,ambient_c\n' > warm.csv
for m in 1 2 3 4 5 6 7 8 9 10 11 12; do echo "$m,20" >> warm.csv; done
sed '7s/,20/,hot/' warm.csv > word.csv
climate() {
    printf 'base = "%s"\nname = "clim"\ncycle = "cut.csv"\n%s\n' "$base" "$2" > "$1"
}
climate nofile.toml $'[climate]\nprofile = "missing.csv"'
expect "climate profile missing" fail "missing.csv|cannot read the climate profile" -- "$h" run nofile.toml --out cl1
check "no output for a missing profile" test ! -e cl1/results.csv
climate eleven.toml $'[climate]\nprofile = "elevenmonths.csv"'
expect "eleven months" fail "elevenmonths.csv|11 monthly rows" -- "$h" run eleven.toml --out cl2
climate word.toml $'[climate]\nprofile = "word.csv"'
expect "a word for a temperature" fail "word.csv|line 7|ambient_c" -- "$h" run word.toml --out cl3
climate num.toml $'[climate]\nprofile = 3'
expect "profile not a file name" fail "climate.profile must be a file name" -- "$h" run num.toml --out cl4
climate lumped2.toml $'[thermal]\nlumped = 2'
expect "thermal.lumped 2" fail "thermal.lumped must be 0" -- "$h" run lumped2.toml --out cl5
climate band.toml $'[thermal]\nlumped = 1\nband_low_c = 30.0\nband_high_c = 20.0'
expect "band upside down" fail "thermal.band_low_c (30) must be below thermal.band_high_c (20)" -- "$h" run band.toml --out cl6
climate unknown.toml $'[thermal]\nlumped = 1\ncapacity = 5'
expect "unknown thermal key" fail "unknown key thermal.capacity" -- "$h" run unknown.toml --out cl7
climate hot.toml $'[thermal]\nlumped = 1\n[climate]\ndrive_ambient_c = 70.0'
expect "drive ambient out of range" fail "climate.drive_ambient_c must be between -60 and 60" -- "$h" run hot.toml --out cl8
printf 'base = "study.toml"\nname = "warm"\n[thermal]\nlumped = 1\n[climate]\nprofile = "warm.csv"\n' > warmstudy.toml
expect "warm study killed" 99 "" -- env HEVSWEEP_FAULT_AT=1 "$h" sweep warmstudy.toml --backend cpu --quiet --out cw --batch-size 2
sed -i 's/,20$/,21/' warm.csv
expect "its climate changed, resumed" fail "different study" -- sweep warmstudy.toml --out cw --resume --batch-size 2

# --- 7. the cell's temperature term and a profile's temperature ----------------------------
grep -v '^#' "$root/designs/maps/cell_anr26650m1.csv" | sed '2,$s/,[0-9.]*$/,-1/' > negcell.csv
climate negcell.toml $'[battery]\ncell_table = "negcell.csv"'
expect "negative activation energy" fail "negcell.csv|line 2, column 9: r_arrhenius_k -1 is negative" -- "$h" run negcell.toml --out ce1
check "no output for a bad cell table" test ! -e ce1/results.csv
grep -v '^#' "$root/designs/maps/cell_anr26650m1.csv" | sed '1s/,r_arrhenius_k$//; 1s/^soc,ocv_v,/soc,ocv_v,r_arrhenius_k,/' > ordercell.csv
climate ordercell.toml $'[battery]\ncell_table = "ordercell.csv"'
expect "activation energy out of place" fail "ordercell.csv|optionally followed by 'r_arrhenius_k'" -- "$h" run ordercell.toml --out ce2
printf 'time_s,current_a,temp_c\n0,1,25\n1,-2,-274\n' > coldprofile.csv
expect "profile below absolute zero" fail "coldprofile.csv|line 3, column 3 (temp_c)|outside -60 to 100" -- "$h" cell plain.toml --profile coldprofile.csv

t1=$(date +%s)
echo "adversarial: $pass passed, $fail failed in $((t1 - t0)) s" >&2
[ "$fail" = 0 ]
