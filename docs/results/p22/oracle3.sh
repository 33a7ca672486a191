#!/bin/bash
# the H 25, fixed std 0.5, 4 knots, 2 iterations row (after the knob-check fix), 30 paired kicks
cd /work/runs/p22/code
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L="/work/main/.venv/bin/python -m pipeline.cli"
O=/work/runs/p22/oracle/eval
C=/work/runs/p22/ckpt_empty
t=$(date +%s); $L eval-push --checkpoints $C --kicks 0.8 --seeds 3 --out $O --trials 30 --controllers oracle \
  --oracle-preset long --std-source fixed --init-std 0.5 --knots 4 --iterations 2 --label ":H25:std0.5:k4:i2"; echo "H25 fixed $(( $(date +%s)-t )) s"
echo ORACLE3_DONE
