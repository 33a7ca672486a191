#!/bin/bash
# after the oracle chain: which part of learned MPPI is short (ranking vs MuJoCo, open-loop error)
cd /work/wt22
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
while kill -0 $(cat /work/runs/p22/chain.pid) 2>/dev/null; do sleep 5; done
t=$(date +%s)
.venv/bin/python docs/results/p22/ranking.py --checkpoints /work/runs/p22/ckpt --variant bnn --states 16 \
  --out /work/runs/p22/ranking_bnn.json
echo "ranking $(( $(date +%s)-t )) s"
