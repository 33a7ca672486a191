#!/bin/bash
cd /work/wt22
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L=.venv/bin/loco
B="--checkpoints /work/runs/p22/ckpt --kicks 0.8 --trials 30 --seeds 3 --out /work/runs/p22/oracle/eval"
t=$(date +%s); $L eval-push $B --controllers bnn --preset learned_value --reward tracking --label ":H3+mr25:tracking"; echo "bnn mr25 tracking $(( $(date +%s)-t )) s"
