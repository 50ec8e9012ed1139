#!/usr/bin/env bash
# Every experiment of the paper (SPEC §8) and the policy comparison, as reported in the README.
# Usage: bash docs/reproduce.sh [OUT_DIR]   (default results/)
set -euo pipefail
out=${1:-results}
run() { python -m baselines.evaluate --workers 2 --quiet "$@"; }
run --scenario fig6 --policy auction --out "$out/fig6"
run --scenario fig10 --policy auction --out "$out/fig10"
run --scenario fig9 --policy auction independent greedy random --episodes 100 --no-gif --out "$out/fig9"
run --scenario fig12 --policy auction independent greedy random --episodes 100 --no-gif --out "$out/fig12"
run --scenario fig13 --policy auction --episodes 100 --no-gif --out "$out/fig13"
run --scenario fig14 --policy auction --episodes 100 --no-gif --out "$out/fig14"
