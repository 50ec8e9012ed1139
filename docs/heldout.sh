#!/usr/bin/env bash
# The learned-against-planners comparison on the held-out scenarios (docs/learned.md):
# every policy on the same seeds of heldout:cities (50 test cities x 2 seeds) and heldout:paper
# (15 paper scenarios x 7 seeds: 105 episodes), for 1 + 1, 2 + 2 and 4 + 4 teams, and fig12 (100 seeds).
# The planners and the model run as separate commands (the planners' rows do not depend on the
# model); the seeds are the same.
# Usage: bash docs/heldout.sh [MODEL_DIR] [OUT_DIR] [learned [SUBDIR]]
#   (default training/models/mppo_mixed_dagger_ppo and docs/results/heldout; with "learned" only
#   the model's runs, for a new model beside the planners' rows already there, into SUBDIR of each
#   set's folder, default "learned"; the clone rows of docs/learned.md are
#   bash docs/heldout.sh training/models/mppo_mixed_dagger docs/results/heldout learned clone)
set -euo pipefail
model=${1:-training/models/mppo_mixed_dagger_ppo}
out=${2:-docs/results/heldout}
only=${3:-all}
subdir=${4:-learned}
if [[ $only != all && $only != learned ]]; then
  echo "the third argument is 'learned' (only the model's runs) or absent, not '$only'" >&2
  exit 2
fi
run() { python -m baselines.evaluate --workers 2 --quiet --no-gif "$@"; }
for team in 1 2 4; do
  for set in cities paper; do
    # heldout:cities has 50 members, heldout:paper 15: 2 and 7 seeds each give 100 and 105 episodes.
    seeds=$([[ $set == cities ]] && echo 2 || echo 7)
    args=(--set n_uav=$team --set n_ugv=$team --episodes "$seeds")
    if [[ $only == all ]]; then
      run --scenario "heldout:$set" --policy auction independent greedy random "${args[@]}" --out "$out/$set-$team+$team/planners"
    fi
    run --scenario "heldout:$set" --policy "learned:$model" "${args[@]}" --out "$out/$set-$team+$team/$subdir"
  done
done
# fig12's planners are docs/results/fig12 (docs/reproduce.sh), on the same seeds 0-99.
run --scenario fig12 --policy "learned:$model" --episodes 100 --out "$out/fig12/$subdir"
