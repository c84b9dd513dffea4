#!/usr/bin/env bash
# Reproduce the paper's two sweeps (process noise; parameter lower bound: 100 trials each)
# and write the report. Resumable: run it again after an interruption and only the missing
# episodes run.
#   scripts/reproduce_paper.sh [DB] [REPORT_DIR] [WORKERS]
set -euo pipefail
cd "$(dirname "$0")/.."
db="${1:-runs/paper.sqlite}"
out="${2:-docs/results/paper}"
workers="${3:-$(nproc)}"
mkdir -p "$(dirname "$db")"
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs); workers: $workers"
start=$(date +%s)
.venv/bin/dualctrl sweep configs/paper_noise.toml --db "$db" --workers "$workers"
.venv/bin/dualctrl sweep configs/paper_lower_bound.toml --db "$db" --workers "$workers"
.venv/bin/dualctrl report --db "$db" --out "$out"
echo "reproduction took $(( $(date +%s) - start )) s"
