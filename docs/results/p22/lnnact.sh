#!/bin/bash
# the action-fed LNN (lnn_fd_act) in the learned planner, on set 1's paired kicks (lead, after issue 21 landed)
cd /work/runs/p22/code
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L="/work/main/.venv/bin/python -m pipeline.cli"
O=/work/runs/p22/oracle/eval
K=/work/runs/p22/ckpt
t=$(date +%s); $L learn /work/runs/p22/pushB --variant lnn_fd_act --steps 1500 --checkpoints $K --no-progress; echo "learn lnn_fd_act $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push --checkpoints $K --kicks 0.8 --trials 30 --seeds 3 --out $O --controllers lnn_fd_act --preset learned_value --label ":H3+mr25"; echo "lnn_fd_act mr25 $(( $(date +%s)-t )) s"
echo LNNACT_DONE
