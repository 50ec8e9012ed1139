#!/usr/bin/env bash
# The measurements of docs/readings.md: each reading of the paper (and each parameter that is ours)
# against its alternative, with the auction planner, 100 episodes per experiment on the seeds 0-99
# of docs/results/, plus the visibility counts of the heights the paper does not give.
# Usage: bash docs/readings.sh [OUT_DIR] [WORKERS] [PART ...]
#   (defaults docs/results/readings, 2 workers, every part; parts: the names in PARTS below)
# Each run owns its folder OUT/<part>/<experiment> (replaced on a re-run); the wall time of each
# run is appended to OUT/wall_times.tsv.
set -euo pipefail
out=${1:-docs/results/readings}
workers=${2:-2}
shift $(($# < 2 ? $# : 2))
mkdir -p "$out"
timed() {
  local name=$1
  shift
  local start=$SECONDS
  "$@"
  printf '%s\t%s s\t%s\n' "$name" "$((SECONDS - start))" "${*:2}" >>"$out/wall_times.tsv"
}
run() {
  local name=$1
  shift
  timed "$name" python -m baselines.evaluate --policy auction --episodes 100 --workers "$workers" --quiet \
    --no-gif --out "$out/$name" "$@"
}
# Figs. 9 and 12 (1000 s runs) and Fig. 13 at 40 m (300 s runs) under one variant.
variant() {
  local name=$1
  shift
  run "$name/fig9-fig12" --scenario fig9 fig12 "$@"
  run "$name/fig13-40m" --scenario fig13 --sweep 40 "$@"
}
part() {
  case $1 in
    # Today's defaults on the same seeds, the reference of every comparison.
    defaults) variant defaults ;;
    # The belief update on a step without a detection: the paper's prediction alone.
    predict_only) variant predict_only --set belief.miss_update=predict_only ;;
    # The same over the whole height sweep of Fig. 13.
    predict_only_sweep) run predict_only/fig13 --scenario fig13 --set belief.miss_update=predict_only ;;
    # UAV reports with Gaussian cell noise (std in cells, per axis).
    noise1) variant noise1 --set sensor.uav_report_noise_cells=1 ;;
    noise2) variant noise2 --set sensor.uav_report_noise_cells=2 ;;
    # The UGV at the paper's 4 m/s: 8 m moves through the free space instead of one 5 m road cell a step.
    ugv_free_4mps) variant ugv_free_4mps --set ugv.motion=free ;;
    # 1 - P_c shared by the six directions that do not reverse.
    no_reverse) variant no_reverse --set belief.turn_split=no_reverse ;;
    # No floor and a pure point prior: the belief may lose the target's cell.
    no_floor) run no_floor/fig13-40m --scenario fig13 --sweep 40 --set belief.floor=0 --set belief.prior_uniform_share=0 ;;
    # The belief's motion model rounded to 2 whole cell moves a step (the target covers 2.4).
    two_moves) run two_moves/fig9-fig12 --scenario fig9 fig12 --set belief.moves_per_step=2 ;;
    # The paper's timetable of re-planning: each plan searched during the previous move.
    stale_plan)
      timed stale_plan/fig9-fig12 python docs/readings_stale_plan.py --scenario fig9 fig12 --episodes 100 \
        --workers "$workers" --out "$out/stale_plan/fig9-fig12"
      timed stale_plan/fig13-40m python docs/readings_stale_plan.py --scenario fig13 --sweep 40 --episodes 100 \
        --workers "$workers" --out "$out/stale_plan/fig13-40m" ;;
    # "Σ = 20" read in m² instead of cell²: σ = 4.47 m instead of 22.4 m.
    sigma_m2) variant sigma_m2 --set sensor.sigma2_cells=0.8 ;;
    # The single runs' fixed starts over 100 seeds (the detection draws; fig10's target start).
    fixed_starts)
      run fixed_starts/fig6 --scenario fig6
      run fixed_starts/fig10 --scenario fig10 ;;
    # Which (sensor cell, target cell) pairs the target's and the UGV camera's heights change.
    visibility) timed visibility python docs/readings_visibility.py --out "$out/visibility.json" ;;
    *) echo "unknown part $1" >&2; exit 2 ;;
  esac
}
PARTS=(defaults predict_only predict_only_sweep noise1 noise2 ugv_free_4mps no_reverse no_floor two_moves stale_plan sigma_m2
  fixed_starts visibility)
for name in "${@:-${PARTS[@]}}"; do
  part "$name"
done
