#!/bin/bash
# after roll.sh: the expert and π_θ on set 2 (pairing), bnn learned_value with the retrained V_θ (fc5) on both sets
cd /work/runs/p22/code
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L="/work/main/.venv/bin/python -m pipeline.cli"
R=/work/runs/p22
while ! grep -q ROLL_DONE $R/roll/roll.log 2>/dev/null; do sleep 15; done
t=$(date +%s); $L eval-push --checkpoints $R/ckpt --kicks 0.8 --trials 30 --seeds 3 --seed 1000 --out $R/roll/eval_s1000 \
  --controllers expert policy; echo "base set 1000 $(( $(date +%s)-t )) s"
for seed in 0 1000; do
  t=$(date +%s); $L eval-push --checkpoints $R/vret/fc5 --kicks 0.8 --trials 30 --seeds 3 --seed $seed --out $R/roll/eval_s$seed \
    --controllers bnn --preset learned_value --label ":H3+mr25:fc5"; echo "push bnn fc5 set $seed $(( $(date +%s)-t )) s"
done
echo EXTRA_DONE
