#!/bin/bash
# V_θ retrained on planner-collected + pushed data with the fall-aware target (C = 5), ranking before / after
set -e
cd /work/runs/p22/code
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L="/work/main/.venv/bin/python -m pipeline.cli"
R=/work/runs/p22; V=$R/vret; S0=$R/grid/s0/ckpt
t=$(date +%s)
[ -d $R/planB ] || $L launch --run-id planB --out $R --collectors 1 --envs 4 --policy planner --checkpoints $S0 --variant bnn \
  --preset learned_value --transitions 6000 --episode-s 10 --push kick --push-interval-s 3 --no-progress
echo "planB $(( $(date +%s)-t )) s"
for d in fc5 fc5plan; do mkdir -p $V/$d; for h in bnn actuator estimator; do ln -sfn $(readlink -f $S0/$h) $V/$d/$h; done; done
t=$(date +%s); $L learn $R/pushB --variant dreamer --steps 4000 --value-fall-cost 5 --checkpoints $V/fc5 --no-progress; echo "dreamer fc5 $(( $(date +%s)-t )) s"
t=$(date +%s); $L learn $R/pushB --extra-archives $R/planB --no-clone-extra --variant dreamer --steps 4000 --value-fall-cost 5 \
  --checkpoints $V/fc5plan --no-progress; echo "dreamer fc5plan $(( $(date +%s)-t )) s"
for d in before fc5 fc5plan; do
  C=$V/$d; [ $d = before ] && C=$S0
  t=$(date +%s); /work/main/.venv/bin/python docs/results/p22/ranking.py --checkpoints $C --variant bnn --states 32 \
    --out $V/ranking_$d.json; echo "ranking $d $(( $(date +%s)-t )) s"
done
echo VRET_DONE
