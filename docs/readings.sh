#!/usr/bin/env bash
# The measurements of docs/readings.md: each reading of the paper (and each parameter that is ours)
# against its alternative, with the auction planner, 100 episodes per scenario, the same seeds
# (0-99) as docs/results/.
# Usage: bash docs/readings.sh [OUT_DIR] [WORKERS]   (defaults docs/results/readings, 2)
# Each run owns its folder OUT/<variant>/<experiment> (replaced on a re-run); the wall time of
# each run is appended to OUT/wall_times.tsv.
set -euo pipefail
out=${1:-docs/results/readings}
workers=${2:-2}
mkdir -p "$out"
run() {
  local name=$1
  shift
  local start=$SECONDS
  python -m baselines.evaluate --policy auction --episodes 100 --workers "$workers" --quiet --no-gif \
    --out "$out/$name" "$@"
  printf '%s\t%s s\t%s\n' "$name" "$((SECONDS - start))" "$*" >>"$out/wall_times.tsv"
}
# Figs. 9 and 12 (1000 s runs) and Fig. 13 at 40 m (300 s runs) under each variant.
variant() {
  local name=$1
  shift
  run "$name/fig9-fig12" --scenario fig9 fig12 "$@"
  run "$name/fig13-40m" --scenario fig13 --sweep 40 "$@"
}
variant defaults
# The belief update on a step without a detection: the paper's prediction alone.
variant predict_only --set belief.miss_update=predict_only
# UAV reports with Gaussian cell noise (std in cells, per axis).
variant noise1 --set sensor.uav_report_noise_cells=1
variant noise2 --set sensor.uav_report_noise_cells=2
# The UGV at the paper's 4 m/s: 8 m moves through the free space instead of one 5 m road cell a step.
variant ugv_free_4mps --set ugv.motion=free
# 1 - P_c shared by the six directions that do not reverse.
variant no_reverse --set belief.turn_split=no_reverse
# No floor and a pure point prior: the belief may lose the target's cell.
run no_floor/fig13-40m --scenario fig13 --sweep 40 --set belief.floor=0 --set belief.prior_uniform_share=0
# The belief's motion model rounded to 2 whole cell moves a step (the target covers 2.4).
run two_moves/fig9-fig12 --scenario fig9 fig12 --set belief.moves_per_step=2
