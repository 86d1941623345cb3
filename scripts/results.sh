#!/usr/bin/env bash
# Regenerate every committed figure of the README's Results section (docs/results/) with the commands the README
# names, in one go, at the checked-out commit. Run it on a quiet machine: most figures are times. Each step writes
# its own JSON (and tables); the README's figures are then updated by hand and `python -m pytest
# tests/test_results_files.py` checks that they equal the files.
#   bash scripts/results.sh            # the quick figures: about 40 minutes on 2 cores
#   bash scripts/results.sh --paper    # ... plus the paper protocol, 20 trials x 10 s (80 minutes), the OMPL
#                                      #     peers on its problems (95 minutes) and their evidence
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
out=docs/results
runs=$(mktemp -d)  # the benches' resumable trial files: fresh, so nothing of an earlier commit is reused
echo "scripts/results.sh at $(git rev-parse --short HEAD), load average $(cut -d' ' -f1-3 /proc/loadavg)" >&2

workbench check equivalence --json "$out/equivalence.json"
workbench bench kernels --json "$out/kernels.json"
workbench bench first-solutions --seeds 30 --json "$out/first_solutions.json"
workbench bench postprocess --json "$out/postprocess.json" --label after
workbench bench planning --trials 2 --budget 2 --no-peers --results "$runs/planning-2x2s.jsonl" \
    --json "$out/bench_planning_head_2x2s.json"
workbench bench scaling --json "$out/scaling.json"
python -m workbench.app.measure --budget 3 --json "$out/browser_measure.json"

if [ "${1:-}" = "--paper" ]; then  # into a folder named by the commit (the sweep resumes from its results.jsonl)
    paper="$out/bench-paper-20x10s-$(git rev-parse --short HEAD)"
    workbench bench paper --trials 20 --budget 10 --workers 2 --out "$paper"
    workbench bench planning --trials 20 --budget 10 --workers 2 --planners-from "$paper" \
        --results "$paper/peers.jsonl" --json "$paper/bench_planning.json"
    workbench bench peers-evidence --from "$paper/bench_planning.json" --trials 3 --budget 5 --samples 200 \
        --workers 2 --results "$paper/evidence.jsonl" --json "$paper/bench_peers_evidence.json"
    workbench bench smoothing --trials 20 --out "$paper" --json "$paper/bench_smoothing.json"
fi
