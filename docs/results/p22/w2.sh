#!/bin/bash
# oracle arms extended to 30 paired kicks (trials 20-29 appended; trials 0-19 are the committed ones), then 1.0 m/s
cd /work/runs/p22/code
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L="/work/main/.venv/bin/python -m pipeline.cli"
O=/work/runs/p22/oracle/eval
C=/work/runs/p22/ckpt_empty
B="--checkpoints $C --kicks 0.8 --seeds 3 --out $O"
t=$(date +%s); $L eval-push $B --trials 30 --controllers oracle --oracle-preset oracle_value --label ":H3+oracle25"; echo "H3+oracle25 $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --trials 30 --controllers oracle --oracle-preset oracle_value --objective env --label ":H3+oracle25:env"; echo "H3+oracle25 env $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --trials 30 --controllers oracle --oracle-preset long --label ":H25"; echo "H25 $(( $(date +%s)-t )) s"
O10=/work/runs/p22/kick10/eval
B10="--checkpoints $C --kicks 1.0 --seeds 3 --out $O10"
t=$(date +%s); $L eval-push $B10 --trials 30 --controllers expert; echo "1.0 expert $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B10 --trials 30 --controllers oracle --oracle-preset oracle_value --label ":H3+oracle25"; echo "1.0 H3+oracle25 $(( $(date +%s)-t )) s"
echo W2_DONE
