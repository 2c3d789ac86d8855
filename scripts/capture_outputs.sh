#!/usr/bin/env bash
# Capture every cm-bnb command's output on the bundled data, and the solver's values on a
# set of windows, into a folder, so that a restructuring can be checked for behaviour
# changes: run it before and after, then `diff -r BEFORE AFTER` (timings are stripped).
#   bash scripts/capture_outputs.sh OUT_DIR
# Uses only the command line (never the library's module paths), so the same script runs
# on both sides of a move. Budgets are box counts, never time limits: the same numbers on
# any machine. Needs the venv of scripts/setup.sh; no ROS traffic (replay/record: --help).
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT="${1:?usage: capture_outputs.sh OUT_DIR}"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"
CLI="$REPO/.venv/bin/cm-bnb"
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
cd "$REPO"

# Numbers that are times (seconds, ms, rates) differ run to run: replace them by 'T'.
strip_times() {
    sed -E -e 's/("(seconds|latency_s|latency_ms|time_s|elapsed_s|wall_s|solve_s|cpu_s|[a-z_]*_seconds|[a-z_]*_time_s)": )[-0-9.e+]+/\1T/g' \
           -e 's/[0-9]+(\.[0-9]+)? ?(s|ms|us) (per|wall|elapsed|each)/T \2 \3/g' \
           -e 's/(in|took|after) [0-9]+(\.[0-9]+)? ?(s|ms)\b/\1 T \3/g' \
           -e 's/[0-9]+(\.[0-9]+)? (windows|events|Mev)\/s/T \2\/s/g' \
           -e 's/\b[0-9]+(\.[0-9]+)? s\b/T s/g' -e "s#$WORK#WORK#g"
}
run() {  # run NAME CMD...: stdout+stderr and the exit status into OUT/NAME.txt
    local name="$1"; shift
    local rc=0
    "$@" >"$WORK/out" 2>&1 || rc=$?
    { strip_times <"$WORK/out"; echo "[exit $rc]"; } >"$OUT/$name.txt"
}

run help "$CLI" --help
for c in solve simulate convert replay record estimate evaluate render; do
    run "help_$c" "$CLI" "$c" --help
done

# solve: the bundled small window, each method, with box budgets; and its JSON
SW=(bags/synthetic_window_128x96.txt --fx 100 --fy 100 --cx 63.5 --cy 47.5 --width 128 --height 96)
run solve_default "$CLI" solve "${SW[@]}" --rmax 6 --t-ref middle --max-iterations 300 --json
run solve_bnb "$CLI" solve "${SW[@]}" --rmax 6 --method bnb --max-iterations 300 --json
run solve_cont_start "$CLI" solve "${SW[@]}" --rmax 6 --method bnb-continuous --max-iterations 200 --json
run solve_gd "$CLI" solve "${SW[@]}" --rmax 6 --method gd --json
run solve_rw "$CLI" solve "${SW[@]}" --rmax 6 --method rw --json
run solve_pairs "$CLI" solve "${SW[@]}" --rmax 6 --method bnb-continuous --t-ref middle --pair-radius 1.5 --max-iterations 30 --json
run solve_summary "$CLI" solve "${SW[@]}" --rmax 6 --t-ref middle --max-iterations 50
run solve_bad_tol "$CLI" solve "${SW[@]}" --rmax 6 --tol -1
run solve_bad_rmax "$CLI" solve "${SW[@]}" --rmax 0
run solve_no_rmax "$CLI" solve "${SW[@]}"

# real windows of the paper's dataset (where ../shared is here): solver values
REAL="$REPO/../shared/data/real"
if [[ -d "$REAL" ]]; then
    for w in stppp_dynamic_rotation stppp_shapes_rotation; do
        for m in bnb bnb-continuous gd rw; do
            read -r fx fy cx cy k1 k2 p1 p2 k3 _ <"$REAL/$w/calib.txt"
            run "real_${w}_$m" "$CLI" solve "$REAL/$w/events.txt" --fx "$fx" --fy "$fy" --cx "$cx" \
                --cy "$cy" --width 240 --height 180 --dist "$k1,$k2,$p1,$p2,$k3" \
                --rmax 15 --method "$m" --max-iterations 8 --t-ref middle --json
        done
    done
fi

# simulate, convert, estimate, evaluate, render on the bundled bags
run simulate "$CLI" simulate "$WORK/sim.mcap" --duration 0.05 --seed 3
run estimate_gd "$CLI" estimate bags/sim_slow_dense.mcap --method gd --rmax 10 --out "$WORK/gd.mcap" --overwrite
run estimate_gd_json "$CLI" estimate bags/sim_slow_dense.mcap --method gd --rmax 10 --out "$WORK/gd2.mcap" --overwrite --json
run estimate_bnb "$CLI" estimate bags/sim_steps_rapid.mcap --method bnb-continuous --rmax 36 --max-iterations 5 --time-limit inf --t-ref middle --max-events 2000 --out "$WORK/bnb.mcap" --overwrite
run estimate_default "$CLI" estimate bags/sim_fast_dense.mcap --rmax 20 --max-iterations 3 --time-limit inf --max-events 1500 --out "$WORK/def.csv" --overwrite
run evaluate "$CLI" evaluate "$WORK/gd.mcap" --ground-truth bags/sim_slow_dense.mcap
run evaluate_json "$CLI" evaluate "$WORK/gd.mcap" --ground-truth bags/sim_slow_dense.mcap --json
run render "$CLI" render bags/sim_slow_dense.mcap --window-index 3 --method gd --rmax 10 --out "$WORK/w3.png"
run convert "$CLI" convert bags/sim_slow_dense.mcap "$WORK/conv.mcap" --encoding dvs
run estimate_converted "$CLI" estimate "$WORK/conv.mcap" --method gd --rmax 10 --out "$WORK/gd3.csv" --overwrite
# the written files, as their records (the CSV is text; mcap estimates through evaluate)
cp "$WORK/def.csv" "$OUT/estimate_default.csv" 2>/dev/null || true
sed -E 's/,[0-9.e+-]+(,[^,]*)?$//' "$WORK/gd3.csv" >"$OUT/estimate_converted.csv" 2>/dev/null || true
echo "captured $(ls "$OUT" | wc -l) files into $OUT"
