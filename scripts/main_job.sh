#!/usr/bin/env bash
# The project's main job on a bundled recording (the README's first command runs it after
# scripts/setup.sh): the certified solver over every 10 ms window of
# bags/sim_steps_rapid.mcap, then the paper's Table 1 against the bag's ground truth.
#   bash scripts/main_job.sh
# Writes out/bnb.mcap (the estimates), out/omega.png and out/eps.png (the plots), and prints
# estimate's summary (with its certificate line) and evaluate's table.
# Budget: 20 boxes per window (--max-iterations: the same numbers on any machine); the 5 s
# time limit only guards a very slow machine. test/tools/test_estimate_certificate.py
# checks the estimate line's settings.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
[[ -x .venv/bin/cm-bnb ]] || { echo "[main_job] no .venv/bin/cm-bnb: run 'bash scripts/setup.sh' first" >&2; exit 1; }
mkdir -p out
.venv/bin/cm-bnb estimate bags/sim_steps_rapid.mcap --method bnb-continuous --rmax 36 --max-iterations 20 --time-limit 5 --t-ref middle --max-events 5000 --out out/bnb.mcap --overwrite
.venv/bin/cm-bnb evaluate out/bnb.mcap --ground-truth bags/sim_steps_rapid.mcap --plots out
