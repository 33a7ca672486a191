#!/bin/bash
cd /work/wt22
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L=.venv/bin/loco
O=/work/runs/p22/oracle/eval
K=/work/runs/p22/ckpt
N=${N:-2}
COMMON="--checkpoints $K --kicks 0.8 --trials $N --seeds 3 --out $O"
t=$(date +%s); $L eval-push $COMMON --controllers policy; echo "policy $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $COMMON --controllers bnn --preset learned_value --label ":H3+mr25"; echo "bnn mr25 $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $COMMON --controllers bnn --preset learned_value --terminal-value learned --label ":H3+V"; echo "bnn V $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $COMMON --controllers bnn_act --preset learned_value --label ":H3+mr25"; echo "bnn_act mr25 $(( $(date +%s)-t )) s"
