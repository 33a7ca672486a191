#!/bin/bash
# where the robots end (forward / left of the start, m): bnn learned_value and the expert, 2 trials each
cd /work/wt22
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L=.venv/bin/loco
B="--checkpoints /work/runs/p22/ckpt --task keepout --seeds 1 --out /work/runs/p22/keepout_pos --trials 2"
$L eval-push $B --controllers expert bnn --preset learned_value --label ":H3+mr25"
