#!/bin/bash
# the oracle on the keep-out task (H 3 + the expert rolled out 25 steps in MuJoCo; 2 Hz here, so 3 trials)
cd /work/wt22
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L=.venv/bin/loco
B="--checkpoints /work/runs/p22/ckpt_empty --task keepout --seeds 1 --out /work/runs/p22/keepout"
t=$(date +%s); $L eval-push $B --trials 3 --controllers oracle --oracle-preset oracle_value --label ":H3+oracle25"; echo "oracle $(( $(date +%s)-t )) s"
