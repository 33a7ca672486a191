#!/bin/bash
# p22 grid: data (as learn.sh), shared heads, 5 dynamics variants x 3 training seeds, k-step errors
set -e
cd /work/runs/p22/code
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L="/work/main/.venv/bin/python -m pipeline.cli"
R=/work/runs/p22
K=$R/ckpt
t=$(date +%s)
[ -d $R/pushB ] || $L launch --run-id pushB --out $R --collectors 2 --envs 8 --policy expert --noise 0.1 --transitions 60000 \
  --episode-s 10 --push kick --push-interval-s 3 --command-scale 1.25 --no-progress
echo "launch $(( $(date +%s)-t )) s"
for v in actuator estimator; do t=$(date +%s); $L learn $R/pushB --variant $v --steps 1500 --checkpoints $K --no-progress; echo "learn $v $(( $(date +%s)-t )) s"; done
t=$(date +%s); $L learn $R/pushB --variant dreamer --steps 4000 --checkpoints $K --no-progress; echo "learn dreamer $(( $(date +%s)-t )) s"
for s in 0 1 2; do
  G=$R/grid/s$s/ckpt; mkdir -p $G
  for h in actuator estimator dreamer; do ln -sfn $K/$h $G/$h; done
  for v in bnn bnn_act bnn_si_act lnn_fd lnn_fd_act; do
    t=$(date +%s); $L learn $R/pushB --variant $v --seed $s --steps 1500 --checkpoints $G --no-progress; echo "learn s$s $v $(( $(date +%s)-t )) s"
    echo "$s $v 20" >> $R/grid/queue.txt
  done
done
t=$(date +%s)
$L eval-dynamics $R/pushB --checkpoints $R/grid/s0/ckpt --budget-roots s1=$R/grid/s1/ckpt s2=$R/grid/s2/ckpt \
  --variants bnn bnn_act bnn_si_act lnn_fd lnn_fd_act --horizons 1 5 10 25 50 100 --physics-states 0 --no-exact-structure \
  --out $R/grid/kstep
echo "kstep $(( $(date +%s)-t )) s"
echo GRID_TRAINED
