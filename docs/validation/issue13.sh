#!/bin/sh
# Issue 13's validation study in one command (docs/validation.md), resumable:
#
#   BIMODAL_DATA=../shared/networks sh docs/validation/issue13.sh [CACHE]
#
# 1. the paper's model (the shipped model of commit 707a6ab, one all-vehicle plane per class,
#    the planner's default before issue 13): the six Sioux Falls plans (gamma 0, 1/2, 1 with
#    and without drones), every stage of study.sh (links mode 5 seeds, signals, priority),
#    with the per-type default of commit 562c91a compared on the same simulations;
# 2. the per-type default (commit 562c91a): its gamma = 1/2 drones plan, then its six plans,
#    5 seeds, links mode, with the paper's model compared; reports in docs/validation/per-type/;
# 3. the default since (per-type-edge-stop: the same planes as 562c91a, the trucks' stop once per
#    edge): its six plans, 5 seeds, links mode, every model compared (docs/validation/edge-stop/links),
#    and its gamma = 1/2 plans at SPEC's windows (15-min warm-up, 60-min window, 30-min drain;
#    docs/validation/edge-stop/spec-windows);
# 4. the default since (per-type-edge-stop, plans that keep every edge's truck flow within the
#    fit domain's trucks per km times its length: --fit-domain auto): its six plans, 5 seeds,
#    links mode, 20-min windows (docs/validation/in-domain/links) and SPEC's windows
#    (docs/validation/in-domain/spec-windows/links);
# 5. --latency per-type-edge-stop-flow (the truck-flow terms once per edge too), in the fit
#    domain: its six plans, 20-min windows (docs/validation/stop-flow/links), and its gamma = 1/2
#    plans at SPEC's windows (docs/validation/stop-flow/spec-windows/pair);
# 6. the tables of docs/validation.md (summarise.py).
set -eu
cd "$(dirname "$0")/../.."
CACHE=${1:-/tmp/validation_cache}
mkdir -p "$CACHE/models"
PAPER=$CACHE/models/paper-707a6ab.json
TYPED=$CACHE/models/default-562c91a.json
[ -f "$PAPER" ] || git show 707a6ab:src/bimodal/data/latency-model.json > "$PAPER"
[ -f "$TYPED" ] || git show 562c91a:src/bimodal/data/latency-model.json > "$TYPED"
COMPARE=$TYPED sh docs/validation/study.sh "$CACHE" --latency-model "$PAPER"
COMPARE=$PAPER STAGES="one-plan links" PLANS=$CACHE/plans-per-type REPORTS=docs/validation/per-type \
    sh docs/validation/study.sh "$CACHE" --latency-model "$TYPED"
COMPARE=$PAPER STAGES="links" PLANS=$CACHE/plans-edge-stop REPORTS=docs/validation/edge-stop \
    sh docs/validation/study.sh "$CACHE" --latency-model "$TYPED" --latency per-type-edge-stop
COMPARE=$PAPER STAGES="pair" WINDOWS="" PLANS=$CACHE/plans-edge-stop REPORTS=docs/validation/edge-stop/spec-windows \
    sh docs/validation/study.sh "$CACHE" --latency-model "$TYPED" --latency per-type-edge-stop
COMPARE=$PAPER STAGES="links" PLANS=$CACHE/plans-in-domain REPORTS=docs/validation/in-domain \
    sh docs/validation/study.sh "$CACHE" --latency-model "$TYPED" --latency per-type-edge-stop --fit-domain auto
COMPARE=$PAPER STAGES="links" WINDOWS="" PLANS=$CACHE/plans-in-domain REPORTS=docs/validation/in-domain/spec-windows \
    sh docs/validation/study.sh "$CACHE" --latency-model "$TYPED" --latency per-type-edge-stop --fit-domain auto
COMPARE=$PAPER STAGES="links" PLANS=$CACHE/plans-stop-flow REPORTS=docs/validation/stop-flow \
    sh docs/validation/study.sh "$CACHE" --latency-model "$TYPED" --latency per-type-edge-stop-flow --fit-domain auto
COMPARE=$PAPER STAGES="pair" WINDOWS="" PLANS=$CACHE/plans-stop-flow REPORTS=docs/validation/stop-flow/spec-windows \
    sh docs/validation/study.sh "$CACHE" --latency-model "$TYPED" --latency per-type-edge-stop-flow --fit-domain auto
.venv/bin/python docs/validation/summarise.py docs/validation links signals priority
.venv/bin/python docs/validation/summarise.py docs/validation/per-type one-plan links
.venv/bin/python docs/validation/summarise.py docs/validation/edge-stop links
.venv/bin/python docs/validation/summarise.py docs/validation/in-domain links
.venv/bin/python docs/validation/summarise.py docs/validation/in-domain/spec-windows links
.venv/bin/python docs/validation/summarise.py docs/validation/stop-flow links
