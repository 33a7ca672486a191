#!/bin/bash
# multi-step training: bnn and bnn_act on 16-step open-loop rollout losses (seed 0), then their k-step error,
# candidate ranking (32 kicked states) and the learned_value planner over them on both paired sets
cd /work/runs/p22/code
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L="/work/main/.venv/bin/python -m pipeline.cli"
P=/work/main/.venv/bin/python
R=/work/runs/p22; O=$R/roll; K=$O/r16; S0=$R/grid/s0/ckpt
while ! grep -q VRET_DONE $R/vret/vret.log 2>/dev/null; do sleep 15; done
for h in actuator estimator dreamer; do ln -sfn $(readlink -f $S0/$h) $K/$h; done
for v in bnn bnn_act; do
  t=$(date +%s); $L learn $R/pushB --variant $v --seed 0 --steps 1500 --rollout-horizon 16 --batch-size 2048 --checkpoints $K --no-progress
  echo "learn $v H16 $(( $(date +%s)-t )) s"
done
t=$(date +%s); $L eval-dynamics $R/pushB --checkpoints $K --variants bnn bnn_act --horizons 1 5 10 25 50 100 --physics-states 0 \
  --no-exact-structure --out $O/kstep; echo "kstep $(( $(date +%s)-t )) s"
for v in bnn bnn_act; do
  t=$(date +%s); $P docs/results/p22/ranking.py --checkpoints $K --variant $v --states 32 --out $O/ranking_${v}16.json; echo "ranking $v H16 $(( $(date +%s)-t )) s"
done
t=$(date +%s); $P docs/results/p22/ranking.py --checkpoints $S0 --variant bnn_act --states 32 --out $O/ranking_bnn_act.json; echo "ranking bnn_act $(( $(date +%s)-t )) s"
for v in bnn bnn_act; do
  for seed in 0 1000; do
    t=$(date +%s); $L eval-push --checkpoints $K --kicks 0.8 --trials 30 --seeds 3 --seed $seed --out $O/eval_s$seed \
      --controllers $v --preset learned_value --label ":H3+mr25:r16"; echo "push $v H16 set $seed $(( $(date +%s)-t )) s"
  done
done
echo ROLL_DONE
