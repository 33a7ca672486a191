#!/bin/bash
# data + checkpoints for learned MPPI (p22)
cd /work/wt22
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L=.venv/bin/loco
R=/work/runs/p22
K=$R/ckpt
t=$(date +%s)
$L launch --run-id pushB --out $R --collectors 2 --envs 8 --policy expert --noise 0.1 --transitions 60000 \
  --episode-s 10 --push kick --push-interval-s 3 --command-scale 1.25 --no-progress
echo "launch $(( $(date +%s)-t )) s"
for v in bnn bnn_act actuator estimator; do
  t=$(date +%s); $L learn $R/pushB --variant $v --steps 1500 --checkpoints $K; echo "learn $v $(( $(date +%s)-t )) s"
done
t=$(date +%s); $L learn $R/pushB --variant dreamer --steps 4000 --checkpoints $K; echo "learn dreamer $(( $(date +%s)-t )) s"
