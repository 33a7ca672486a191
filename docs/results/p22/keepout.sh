#!/bin/bash
# keep-out disc 1.5 m ahead on the walking line (0.5 m/s), radius 0.3 m, 6 s trials from the reset
cd /work/wt22
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L=.venv/bin/loco
B="--checkpoints /work/runs/p22/ckpt --task keepout --seeds 1 --out /work/runs/p22/keepout"
t=$(date +%s); $L eval-push $B --trials 10 --controllers expert policy; echo "expert policy $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --trials 6 --controllers bnn --preset learned_value --label ":H3+mr25"; echo "bnn mr25 $(( $(date +%s)-t )) s"
