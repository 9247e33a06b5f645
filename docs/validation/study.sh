#!/bin/sh
# The validation study of docs/validation.md (issue 13), resumable:
#
#   sh docs/validation/study.sh [CACHE] [planning options of bimodal solve, e.g. --latency-model FILE]
#
# Plans Sioux Falls at gamma = 0, 1/2, 1 with and without drones once (bimodal solve --out
# PLANS, default CACHE/plans; kept: a rerun validates the same plans), then the stages
# (STAGES, default all, in this order):
#   one-plan  the gamma = 1/2 drones plan, SEEDS seeds (default 5), links mode (the time of 5 seeds of one plan)
#   pair      the gamma = 1/2 plans with and without drones, SEEDS seeds, links mode
#   signals   the gamma = 1/2 drones plan with traffic signals (JUNCTION_SEEDS seeds, default 2)
#   priority  the same with priority junctions
#   links     all six plans, SEEDS seeds, links mode
# Every latency model the plans' model carries (and COMPARE, a further model file) is
# compared on the same simulations. Every finished seed is a record in CACHE (default
# /tmp/validation_cache), shared by the stages: after an interruption run the script again
# and only the missing seeds are simulated. Reports: REPORTS/<stage>/ (default
# docs/validation), logs REPORTS/<stage>.log (appended: every run). Low priority (nice 10), 2 SUMO workers.
set -eu
cd "$(dirname "$0")/../.."
CACHE=${1:-/tmp/validation_cache}
[ $# -gt 0 ] && shift
BIMODAL=${BIMODAL:-.venv/bin/bimodal}
JUNCTION_SEEDS=${JUNCTION_SEEDS:-2}
SEEDS=${SEEDS:-5}
STAGES=${STAGES:-one-plan pair signals priority links}
REPORTS=${REPORTS:-docs/validation}
PLANS=${PLANS:-$CACHE/plans}
# a 10-minute warm-up, a 20-minute measured window, at most 20 minutes for its trucks to
# arrive (SPEC's 15 and 60 minutes take about three times the SUMO time); WINDOWS="" for SPEC's
WINDOWS=${WINDOWS---warmup-min 10 --measure-min 20 --drain-max-min 20}
COMPARE=${COMPARE:+--compare-latency-model $COMPARE}
if [ ! -d "$PLANS" ]; then
    mkdir -p "$(dirname "$PLANS")"
    for d in --drones --no-drones; do
        "$BIMODAL" solve sioux-falls --gamma 0 --gamma 0.5 --gamma 1 $d --out "$PLANS.$d" "$@" > /dev/null
    done
    mkdir "$PLANS.tmp" && mv "$PLANS.--drones"/*.json "$PLANS.--no-drones"/*.json "$PLANS.tmp"/ \
        && rm -rf "$PLANS.--drones" "$PLANS.--no-drones" && mv "$PLANS.tmp" "$PLANS"
fi
P=$PLANS/sioux-falls
mkdir -p "$REPORTS"
stage() {
    name=$1; shift
    case " $STAGES " in *" $name "*) ;; *) return 0 ;; esac
    echo "== $name: start $(date -u +%H:%M:%S), load $(cut -d' ' -f1-3 /proc/loadavg)"
    start=$(date +%s)
    echo "== $(date -u +%Y-%m-%dT%H:%M:%SZ) load $(cut -d" " -f1-3 /proc/loadavg): validate $*" >> "$REPORTS/$name.log"
    nice -n 10 "$BIMODAL" validate "$@" --cache "$CACHE" --out "$REPORTS/$name" --workers 2 \
        --no-progress $WINDOWS $COMPARE >> "$REPORTS/$name.log" 2>&1 \
        || { echo "$name failed: $REPORTS/$name.log"; exit 1; }
    echo "== $name: done $(date -u +%H:%M:%S), $(( $(date +%s) - start )) s wall, load $(cut -d' ' -f1-3 /proc/loadavg)"
    tail -n 1 "$REPORTS/$name.log"
}
stage one-plan "${P}_g0.5_drones.json" --seeds "$SEEDS" --junctions links
stage pair "${P}_g0.5_drones.json" "${P}_g0.5_nodrones.json" --seeds "$SEEDS" --junctions links
stage signals "${P}_g0.5_drones.json" --seeds "$JUNCTION_SEEDS" --junctions signals
stage priority "${P}_g0.5_drones.json" --seeds "$JUNCTION_SEEDS" --junctions priority
stage links "${P}_g0_drones.json" "${P}_g0_nodrones.json" "${P}_g0.5_drones.json" "${P}_g0.5_nodrones.json" \
    "${P}_g1_drones.json" "${P}_g1_nodrones.json" --seeds "$SEEDS" --junctions links
