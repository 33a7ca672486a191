#!/bin/bash
# the issue's other oracle rows on set 1's 30 paired kicks (MuJoCo as the model, expert centre, fall-aware objective)
cd /work/runs/p22/code
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L="/work/main/.venv/bin/python -m pipeline.cli"
O=/work/runs/p22/oracle/eval
C=/work/runs/p22/ckpt_empty
B="--checkpoints $C --kicks 0.8 --seeds 3 --out $O --trials 30 --controllers oracle"
t=$(date +%s); $L eval-push $B --oracle-preset oracle_fast --horizon 6 --terminal-value none --label ":H6"; echo "H6 $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --oracle-preset oracle_fast --horizon 10 --terminal-value none --label ":H10"; echo "H10 $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --oracle-preset oracle_value --horizon 10 --label ":H10+oracle25"; echo "H10+oracle25 $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --oracle-preset long --std-source fixed --init-std 0.5 --knots 4 --iterations 2 --label ":H25:std0.5:k4:i2"; echo "H25 fixed $(( $(date +%s)-t )) s"
echo ORACLE2_DONE
