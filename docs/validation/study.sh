#!/bin/sh
# The validation study of docs/validation.md (issue 13), resumable:
#
#   sh docs/validation/study.sh [CACHE] [planning options of bimodal solve, e.g. --latency-model FILE]
#
# 1. plans Sioux Falls at gamma = 0, 1/2, 1 with and without drones (bimodal solve --out
#    CACHE/plans; kept: a rerun validates the same plans), 2. simulates the gamma = 1/2 drones
#    plan with 5 seeds alone (the time of 5 seeds of one plan), 3. all six plans with 5 seeds
#    in links mode (those 5 seeds from the cache), 4. the gamma = 1/2 drones plan with traffic
#    signals and 5. with priority junctions (JUNCTION_SEEDS seeds, default 2). Every latency
#    model the plans' model carries (and COMPARE, a further model file) is compared on the
#    same simulations. Every finished seed is a record in CACHE (default
#    /tmp/validation_cache): after an interruption run the script again and only the missing
#    seeds are simulated. Reports: docs/validation/<stage>/, logs docs/validation/<stage>.log.
#    Low priority (nice 10), 2 SUMO workers.
set -eu
cd "$(dirname "$0")/../.."
CACHE=${1:-/tmp/validation_cache}
[ $# -gt 0 ] && shift
BIMODAL=${BIMODAL:-.venv/bin/bimodal}
JUNCTION_SEEDS=${JUNCTION_SEEDS:-2}
# a 10-minute warm-up, a 20-minute measured window, at most 20 minutes for its trucks to
# arrive (SPEC's 15 and 60 minutes take about three times the SUMO time); WINDOWS="" for SPEC's
WINDOWS=${WINDOWS---warmup-min 10 --measure-min 20 --drain-max-min 20}
COMPARE=${COMPARE:+--compare-latency-model $COMPARE}
PLANS=$CACHE/plans
if [ ! -d "$PLANS" ]; then
    mkdir -p "$CACHE"
    for d in --drones --no-drones; do
        "$BIMODAL" solve sioux-falls --gamma 0 --gamma 0.5 --gamma 1 $d --out "$PLANS.$d" "$@" > /dev/null
    done
    mkdir "$PLANS.tmp" && mv "$PLANS.--drones"/*.json "$PLANS.--no-drones"/*.json "$PLANS.tmp"/ \
        && rm -rf "$PLANS.--drones" "$PLANS.--no-drones" && mv "$PLANS.tmp" "$PLANS"
fi
ALL="$PLANS/sioux-falls_g0_drones.json $PLANS/sioux-falls_g0_nodrones.json $PLANS/sioux-falls_g0.5_drones.json
     $PLANS/sioux-falls_g0.5_nodrones.json $PLANS/sioux-falls_g1_drones.json $PLANS/sioux-falls_g1_nodrones.json"
ONE=$PLANS/sioux-falls_g0.5_drones.json
stage() {
    name=$1; shift
    echo "== $name: start $(date -u +%H:%M:%S), load $(cut -d' ' -f1-3 /proc/loadavg)"
    start=$(date +%s)
    nice -n 10 "$BIMODAL" validate "$@" --cache "$CACHE" --out "docs/validation/$name" --workers 2 \
        --no-progress $WINDOWS $COMPARE > "docs/validation/$name.log" 2>&1 \
        || { echo "$name failed: docs/validation/$name.log"; exit 1; }
    echo "== $name: done $(date -u +%H:%M:%S), $(( $(date +%s) - start )) s wall, load $(cut -d' ' -f1-3 /proc/loadavg)"
    tail -n 1 "docs/validation/$name.log"
}
stage one-plan $ONE --seeds 5 --junctions links
# shellcheck disable=SC2086
stage links $ALL --seeds 5 --junctions links
stage signals $ONE --seeds "$JUNCTION_SEEDS" --junctions signals
stage priority $ONE --seeds "$JUNCTION_SEEDS" --junctions priority
