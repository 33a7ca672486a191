#!/bin/bash
# a second, disjoint set of 30 paired kicks (--seed 1000) for the chosen learned arm, the expert and pi_theta
cd /work/wt22
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L=.venv/bin/loco
B="--checkpoints /work/runs/p22/ckpt --kicks 0.8 --trials 30 --seeds 3 --seed 1000 --out /work/runs/p22/eval_s1000"
t=$(date +%s); $L eval-push $B --controllers expert policy; echo "expert policy $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --controllers bnn --preset learned_value --label ":H3+mr25"; echo "bnn mr25 $(( $(date +%s)-t )) s"
