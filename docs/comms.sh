#!/usr/bin/env bash
# The communication sweep of docs/communication.md: fig12 (street target, random starts, 1000 s)
# with 2 UAV + 2 UGV and 4 + 4, the auction, the independent planner and the shipped model on
# the same seeds 0-99 at every point: full communication, then comms.model "range" and "los"
# at each radio range (range 0: no link at all, the same for both), then losses at one range.
# Each point is one baselines.evaluate run into OUT/TEAM/MODEL-RANGE-LOSS (replaced on a re-run).
# Usage: bash docs/comms.sh [OUT_DIR] [MODEL_DIR]
#   (default docs/results/comms and training/models/mppo_mixed_dagger_ppo). The environment
#   variables TEAMS, RANGES, LOSSES, LOSS_RANGE and EPISODES choose the points (defaults: the
#   full sweep, "2 4", "0 50 100 150 200 300", "0.25 0.5", 150 and 100; LOSSES="" runs no lossy
#   point); WORKERS the worker processes (default 2); RESUME=1 keeps the points whose results are
#   there already. The results in the docs are TEAMS="2 4" RANGES="0 50 150 300" LOSSES="0.3"
#   LOSS_RANGE=150, with EPISODES=100 for the 2 + 2 points "full" and "range-0-0" and EPISODES=20
#   (RESUME=1) for the others; docs/communication.md says which. Then
#   python docs/comms_figure.py OUT_DIR draws the figure and prints the tables.
set -euo pipefail
out=${1:-docs/results/comms}
model=${2:-training/models/mppo_mixed_dagger_ppo}
teams=${TEAMS:-2 4}
ranges=${RANGES:-0 50 100 150 200 300}
losses=${LOSSES-0.25 0.5}
loss_range=${LOSS_RANGE:-150}
episodes=${EPISODES:-100}
workers=${WORKERS:-2}
# One worker thread per process: the worker processes share the cores.
export NUMBA_NUM_THREADS=1
run() {
  local team=$1 name=$2
  shift 2
  if [[ ${RESUME:-0} == 1 && -f "$out/$team+$team/$name/summary.json" ]]; then
    echo "kept $out/$team+$team/$name"
    return
  fi
  python -m baselines.evaluate --scenario fig12 --policy auction independent "learned:$model" \
    --episodes "$episodes" --workers "$workers" --quiet --no-gif \
    --set n_uav="$team" --set n_ugv="$team" "$@" --out "$out/$team+$team/$name"
}
for team in $teams; do
  time run "$team" full
  for range in $ranges; do
    for comms in range los; do
      if [[ $range == 0 && $comms == los ]]; then
        continue # no link at all under either model
      fi
      time run "$team" "$comms-$range-0" --set comms.model=$comms --set comms.range_m="$range"
    done
  done
  for loss in $losses; do
    time run "$team" "los-$loss_range-$loss" --set comms.model=los --set comms.range_m="$loss_range" \
      --set comms.loss="$loss"
  done
done
