#!/bin/bash
# issue-22 oracle table: every arm on the same paired kicks (expert drives until the kick)
cd /work/wt22
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L=.venv/bin/loco
O=/work/runs/p22/oracle/eval
C=/work/runs/p22/ckpt_empty   # no dreamer: the oracle's policy rollouts and centre are the shipped expert
B="--checkpoints $C --kicks 0.8 --seeds 3 --out $O"
t=$(date +%s); $L eval-push $B --trials 30 --controllers expert; echo "expert $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --trials 30 --controllers oracle --oracle-preset realtime --terminal-value none --label ":realtime"; echo "realtime $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --trials 20 --controllers oracle --oracle-preset oracle_value --label ":H3+oracle25"; echo "H3+oracle25 $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --trials 20 --controllers oracle --oracle-preset long --label ":H25"; echo "H25 $(( $(date +%s)-t )) s"
t=$(date +%s); $L eval-push $B --trials 20 --controllers oracle --oracle-preset oracle_value --objective env --label ":H3+oracle25:env"; echo "H3+oracle25 env $(( $(date +%s)-t )) s"
