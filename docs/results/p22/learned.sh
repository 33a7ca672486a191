#!/bin/bash
# learned MPPI arms (no MuJoCo in the planner) on the same paired kicks as the oracle table
cd /work/wt22
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L=.venv/bin/loco
O=/work/runs/p22/oracle/eval
K=/work/runs/p22/ckpt
B="--checkpoints $K --kicks 0.8 --trials 30 --seeds 3 --out $O"
t=$(date +%s); $L eval-push $B --controllers policy; echo "policy $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --controllers bnn --preset learned_value --label ":H3+mr25"; echo "bnn mr25 $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --controllers bnn --preset learned_value --terminal-value learned --label ":H3+V"; echo "bnn V $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --controllers bnn --preset realtime --label ":realtime"; echo "bnn realtime $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --controllers bnn_act --preset learned_value --label ":H3+mr25"; echo "bnn_act mr25 $(( $(date +%s)-t )) s"
