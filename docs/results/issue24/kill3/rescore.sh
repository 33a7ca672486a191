#!/bin/bash
# survivors-only re-score of the issue24 branch at its current commit (one core, niced)
cd /work/wt24
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 MUTATE_CAP_S=420 MUTATE_TREE=/work/wt24 MUTATE_DIR=/work/runs/mutate/after-kill3
git -C /work/wt24 rev-parse HEAD
MUTATE_SURVIVORS_OF=/work/runs/mutate/after-kill2/scores.jsonl nice -n 10 /work/venvs/mutate/bin/python tools/mutate.py lagrangian reader
MUTATE_SURVIVORS_OF=/work/runs/mutate/after/scores.jsonl nice -n 10 /work/venvs/mutate/bin/python tools/mutate.py transition
echo done > /work/runs/mutate/after-kill3.done
