#!/usr/bin/env bash
# Every figure of the paper's Sections III and V (Figs. 3-14, SPEC §8) and the policy comparison,
# as reported on the docs pages (docs/figures.md; python docs/scripts/tables.py writes their tables).
# Figs. 4-5, the paper's diagrams of a two-step tree, are drawn as the trees the auction planner
# searched at two real decisions (3 steps, 5 roll angles, the road moves). Fig. 2 (Section II, a
# diagram of the target's motion model) is not drawn. The measurements of each reading of the paper
# (docs/readings.md) are docs/readings.sh.
# Usage: bash docs/reproduce.sh [OUT_DIR]   (default docs/results/)
# Each baselines.evaluate run owns its folder (OUT/fig6, OUT/fig9, ...: replaced on a re-run); the
# model and single-run figures of baselines.figures go to OUT/figures/.
set -euo pipefail
out=${1:-docs/results}
run() { python -m baselines.evaluate --workers 2 --quiet "$@"; }
figures() { python -m baselines.figures "$@"; }
# Fig. 3: P_D around a target at the origin, from the sensor model alone.
figures fig3 --out "$out/figures/fig3"
# Figs. 4-5: the auction planner's own look-ahead trees (every leaf's J, the chosen paths) at two
# decisions of the fig6 run: the first (searching from the prior) and the one at 12 s.
figures tree --scenario fig6 --seed 0 --step 0 --out "$out/figures/fig4-5/t0"
figures tree --scenario fig6 --seed 0 --step 6 --out "$out/figures/fig4-5/t12"
# Figs. 6-8 and 10-11: the single runs (summary, GIF), then their snapshots, trajectories and cost J.
run --scenario fig6 --policy auction --out "$out/fig6"
figures run --scenario fig6 --seed 0 --out "$out/figures/fig6"
run --scenario fig10 --policy auction --out "$out/fig10"
figures run --scenario fig10 --seed 0 --out "$out/figures/fig10"
# The fig6 run's first detection against 100 random starts (fig9's starts, 300 s).
single=$(python -c "import json, sys; t = json.load(open(sys.argv[1]))['first_detection_s']; print('' if t is None else t)" "$out/figures/fig6/cost.json")
figures starts --episodes 100 --workers 2 ${single:+--single-run "$single"} --out "$out/figures/fig6-starts"
# Figs. 9, 12, 13, 14: the Monte-Carlo experiments.
run --scenario fig9 --policy auction independent greedy random --episodes 100 --no-gif --out "$out/fig9"
run --scenario fig12 --policy auction independent greedy random --episodes 100 --no-gif --out "$out/fig12"
run --scenario fig13 --policy auction --episodes 100 --no-gif --out "$out/fig13"
run --scenario fig14 --policy auction --episodes 100 --no-gif --out "$out/fig14"
