#!/usr/bin/env bash
# The README's benchmark figures: micro-benchmarks of the UKF, MPC and model on this machine.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p docs/results
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
.venv/bin/dualctrl bench --json docs/results/bench.json
